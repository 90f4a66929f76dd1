"""What a run is, from its composed config alone: the overrides its name shows, its tags and description, whether
it trains, and its model config's metadata (display, order), which the report reads back from the tags."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

# Overrides that do not change what a run computes, or that its name already says: left out of the name.
UNNAMED = ("variant", "split", "model", "seed", "members", "data.window", "experiment", "hparams_search", "seeds",
           "study", "search", "data.root", "data.cache_dir", "data.download", "ckpt_path", "threads", "logger",
           "logger.", "hydra.", "trainer.enable_progress_bar", "split.fold")  # split.fold: the split name says it (L9)
SHOWN = {"data.attitude.source": "attitude"}  # a name shows an override by its last key, or by this
# The tags that tell two estimators apart: these four, then the model config's own `model.tags`, then those other
# groups set: the data's attitude (gravity-compensated IMU), the safeguard group's `model.tags.safeguard` and the
# protocol group's protocol (protocol=authors).
RUN_KEYS = ("model", "variant", "split", "window")
OUTSIDE_KEYS = ("attitude", "safeguard", "protocol")
KEYS_TAG = "estimator_keys"  # the tag listing them, comma-separated
DISPLAY_TAG = "display"  # model.display: the report's name of the estimator (default: model.name)
ORDER_TAG = "order/{}"  # model.order.<table>: its rank among the rows of the report's tables of that kind
TRAINED_TAG = "trained"  # whether the run trained its estimator (train.trains), which the report asks


def learnable(cfg: DictConfig) -> bool:
    """Whether the run's estimator trains: its model config has an optimizer (a model-based one has none)."""
    return "optimizer" in cfg.model


def name_parts(cfg: DictConfig, overrides: list[str]) -> list[str]:
    """logger.mlflow.run_name, then every override that changes the result (e.g. max_epochs=10)."""
    said = [o.lstrip("+~").split("=", 1) for o in overrides if "=" in o]
    unnamed = UNNAMED if learnable(cfg) else (*UNNAMED, "trainer.")  # model-based: nothing trains
    base = str(cfg.logger.mlflow.run_name)
    extra = [f"{SHOWN.get(key, key.rsplit('.', 1)[-1])}={short(value)}" for key, value in said
             if not any(key == u or (u.endswith(".") and key.startswith(u)) for u in unnamed)
             and value not in base.split("-")]  # e.g. elc.assumption=last_velocity: the name says it already
    return [base, *extra]


def short(value: str) -> str:
    """An override's value as a name shows it: real numbers to 3 significant digits (lr=0.00136)."""
    try:
        return value if float(value).is_integer() else f"{float(value):.3g}"
    except ValueError:
        return value


def description(cfg: DictConfig) -> str:
    """One line: what was trained on what, scored on what (the run's note in the UI)."""
    split, epochs = cfg.split, cfg.trainer.max_epochs
    training = f"{epochs} epochs, window {cfg.data.window}, seed {cfg.seed}" if learnable(cfg) else \
        "model-based (no training)"
    return (f"{cfg.model.name} in scenario {cfg.variant.name} on split {split.name}: train T{list(split.train)}, "
            f"select on validation T{list(split.val)}, test T{list(split.test)}; {training}; "
            f"noise seed {cfg.data.noise.seed}")


def estimator_keys(cfg: DictConfig) -> list[str]:
    """The names of the tags (beyond RUN_KEYS) that tell this run's estimator from another run of its model."""
    return [*(k for k in cfg.model.get("tags", {}) if k not in OUTSIDE_KEYS), *OUTSIDE_KEYS]


def tags(cfg: DictConfig, trained: bool) -> dict[str, str]:
    """The tags a study is filtered and reported by: the model config's `model.tags` (null ones left out), the
    attitude, the run keys, the model config's metadata (display, order) with the keys, and whether it `trained`."""
    found = {k: str(v) for k, v in cfg.model.get("tags", {}).items() if v is not None}
    attitude = OmegaConf.select(cfg, "data.attitude.source", default="none")
    if attitude != "none":  # gravity-compensated inputs: a scenario of its own, never one of the paper's rows
        found["attitude"] = str(attitude)
    if cfg.get("protocol", "ours") != "ours":  # another training and scoring protocol: rows of its own
        found["protocol"] = str(cfg.protocol)
    return found | {
        "variant": cfg.variant.name,
        "model": cfg.model.name,
        "split": cfg.split.name,
        "window": str(cfg.data.window),
        "seed": str(cfg.seed),
        "study": str(cfg.study),
        **({"search": str(cfg.search)} if cfg.get("search") else {}),
        DISPLAY_TAG: str(cfg.model.get("display") or cfg.model.name),
        **{ORDER_TAG.format(table): str(rank) for table, rank in cfg.model.get("order", {}).items()},
        KEYS_TAG: ",".join(estimator_keys(cfg)),
        TRAINED_TAG: str(trained),
    }
