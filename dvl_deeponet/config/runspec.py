"""What a run is, from its composed config alone: the overrides its name shows, its tags and description, whether
it trains, and its model config's metadata (display, order), which the report reads back from the tags."""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

# Overrides that do not change what a run computes, or that its name already says: left out of the name.
UNNAMED = ("variant", "split", "model", "seed", "members", "data.window", "experiment", "hparams_search", "seeds",
           "study", "search", "data.root", "data.cache_dir", "data.download", "ckpt_path", "threads", "logger",
           "logger.", "hydra.", "trainer.enable_progress_bar", "split.fold",  # split.fold: the split name says it
           "measurement")  # the fused filter's: its model name says it
SHOWN = {"data.attitude.source": "attitude"}  # a name shows an override by its last key, or by this
# The tags that tell two estimators apart: these four, then the model config's own `model.tags`, then those other
# groups set: the data's attitude (gravity-compensated IMU), the safeguard group's `model.tags.safeguard` and the
# protocol group's protocol (protocol=authors).
RUN_KEYS = ("model", "variant", "split", "window")
OUTSIDE_KEYS = ("attitude", "safeguard", "protocol")
KEYS_TAG = "estimator_keys"  # the tag listing them, comma-separated
DISPLAY_TAG = "display"  # model.display: the report's name of the estimator (default: model.name)
ORDER_TAG = "order/{}"  # model.order.<table>: its rank among the rows of the report's tables of that kind
TRAINED_TAG = "trained"  # whether the run trained its estimator (training.job.trains), which the report asks


def learnable(cfg: DictConfig) -> bool:
    """Whether the run's estimator trains: its model config has an optimizer (a model-based one has none).

    Args:
        cfg: the run's composed config.

    Returns:
        True when `model.optimizer` is set.
    """
    return "optimizer" in cfg.model


def name_parts(cfg: DictConfig, overrides: list[str]) -> list[str]:
    """The parts of a run's name: logger.mlflow.run_name, then every override that changes the result.

    Overrides in UNNAMED (and trainer.* for a model-based run, which trains nothing) are left out, and so is one
    whose value the run name already holds (e.g. elc.assumption=last_velocity).

    Args:
        cfg: the run's composed config.
        overrides: the command line's overrides (key=value, with or without a leading + or ~).

    Returns:
        [run_name, "key=value", ...], each key shown by its last part or by SHOWN (e.g. max_epochs=10).
    """
    said = [o.lstrip("+~").split("=", 1) for o in overrides if "=" in o]
    unnamed = UNNAMED if learnable(cfg) else (*UNNAMED, "trainer.")  # model-based: nothing trains
    base = str(cfg.logger.mlflow.run_name)
    extra = [f"{SHOWN.get(key, key.rsplit('.', 1)[-1])}={short(value)}" for key, value in said
             if not any(key == u or (u.endswith(".") and key.startswith(u)) for u in unnamed)
             and value not in base.split("-")]  # e.g. elc.assumption=last_velocity: the name says it already
    return [base, *extra]


def short(value: str) -> str:
    """An override's value as a name shows it: real numbers to 3 significant digits (lr=0.00136).

    Args:
        value: the override's value as given.

    Returns:
        The value itself for a whole number or text, else the number to 3 significant digits.
    """
    try:
        return value if float(value).is_integer() else f"{float(value):.3g}"
    except ValueError:
        return value


def description(cfg: DictConfig) -> str:
    """One line: what was trained on what, scored on what (the run's note in the UI).

    Args:
        cfg: the run's composed config.

    Returns:
        The model, scenario, split's training, validation and test trajectories, the training (epochs, window,
        seed) or "model-based", and the noise seed.
    """
    split, epochs = cfg.split, cfg.trainer.max_epochs
    training = f"{epochs} epochs, window {cfg.data.window}, seed {cfg.seed}" if learnable(cfg) else \
        "model-based (no training)"
    return (f"{cfg.model.name} in scenario {cfg.variant.name} on split {split.name}: train T{list(split.train)}, "
            f"select on validation T{list(split.val)}, test T{list(split.test)}; {training}; "
            f"noise seed {cfg.data.noise.seed}")


def estimator_keys(cfg: DictConfig) -> list[str]:
    """The names of the tags (beyond RUN_KEYS) that tell this run's estimator from another run of its model.

    Args:
        cfg: the run's composed config.

    Returns:
        The keys of `model.tags` not in OUTSIDE_KEYS, then OUTSIDE_KEYS.
    """
    return [*(k for k in cfg.model.get("tags", {}) if k not in OUTSIDE_KEYS), *OUTSIDE_KEYS]


def tags(cfg: DictConfig, trained: bool) -> dict[str, str]:
    """The tags a study is filtered and reported by.

    Args:
        cfg: the run's composed config.
        trained: whether the run trained its estimator (TRAINED_TAG).

    Returns:
        The model config's `model.tags` (null ones left out), the attitude and protocol where not the default, the
        run keys, seed, study and search, the model config's metadata (display, order) with the estimator keys,
        and whether it trained; every value as text.
    """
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
