"""What a run may start with and end with: config values checked before any data is read, finite metrics after."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from omegaconf import DictConfig

from ..errors import ConfigError, DivergedError
from .files import check_checkpoint, check_tracking_uri
from .runspec import learnable
from .schema import check_keys
from .targets import check_targets

if TYPE_CHECKING:  # torch is imported where a check needs it: tracking.store (the report's) imports this module
    pass

# A velocity error above this is no estimate (an AUV moves at a few m/s): the run fails, it is not a result.
MAX_VELOCITY_ERROR = 100.0  # m/s
VELOCITY_METRICS = ("vrmse", "vmae", "rmse_x", "rmse_y", "rmse_z")
MAX_EXPERIMENT_NAME = 256  # the width of MLflow's experiments.name column


def whole(value, name: str, minimum: int = 0, maximum: int | None = None, what: str = "a whole number",
          note: str = "") -> int:
    """`value` as an int within [minimum, maximum].

    Args:
        value: the option's value as composed (a bool is not taken for an int).
        name: the option, as the message names it (e.g. `trainer.max_epochs`).
        minimum: the smallest value allowed.
        maximum: the largest value allowed; None: no upper bound.
        what: what the value counts, for the message (e.g. "a number of seeds").
        note: text appended to the message, e.g. what the value 0 means.

    Returns:
        `value` itself.

    Raises:
        ConfigError: `value` is not an int, or lies outside [minimum, maximum].
    """
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= minimum
    if not ok or (maximum is not None and value > maximum):
        bound = f"from {minimum} to {maximum}" if maximum is not None else f">= {minimum}"
        raise ConfigError(f"{name}={value}: expected {what} {bound}{note}")
    return value


def finite(value, name: str, minimum: float | None = None, what: str = "number") -> float:
    """`value` as a finite float (>= minimum).

    Args:
        value: the option's value as composed (a bool is not taken for a number).
        name: the option, as the message names it (e.g. `model.loss.vel`).
        minimum: the smallest value allowed; None: no lower bound.
        what: what the value is, for the message (e.g. "weight").

    Returns:
        `value` as a float.

    Raises:
        ConfigError: `value` is not a finite number, or lies below `minimum`.
    """
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (minimum is not None and value < minimum):
        bound = f" >= {minimum:g}" if minimum is not None else ""
        raise ConfigError(f"{name}={value}: expected a finite {what}{bound}")
    return float(value)


def check_config(cfg: DictConfig) -> None:
    """Check every run-level value a run reads, before any data is read.

    The data module checks data.*; the values' types (and flush_denormal's, a bool) Hydra checked while composing
    (schema.RunConfig).

    Args:
        cfg: the run's composed config.

    Raises:
        ConfigError: a value the run cannot serve (the message names the option), e.g. members > 1 with a
            ckpt_path, a negative loss weight (eq. 34), or module.lambda_drift with data.chunk below 2.
    """
    whole(cfg.seed, "seed", 0, 2**32 - 1)
    whole(cfg.threads, "threads", 1, what="a number of CPU threads")
    whole(cfg.seeds, "seeds", 1, what="a number of seeds")
    whole(cfg.members, "members", 1, what="a number of seeds trained together")
    if cfg.members > 1 and cfg.ckpt_path is not None:
        raise ConfigError(f"members={cfg.members} with ckpt_path: a training resumes one seed at a time "
                          "(a vectorized run writes no last.ckpt); resume it with members=1")
    whole(cfg.trainer.max_epochs, "trainer.max_epochs", 0, what="a whole number of epochs",
          note=" (0 scores the estimator as built, e.g. released weights, without training)")
    for key, allowed in (("gradient_clip_val", (None, 0)), ("accumulate_grad_batches", (1,))):
        if cfg.trainer.get(key, allowed[0]) not in allowed:  # Lightning's, for automatic optimization only
            raise ConfigError(f"trainer.{key}={cfg.trainer[key]}: not supported, a training step here is a whole "
                              "epoch that steps the optimizer per mini-batch itself (module.EpochSteps)")
    for name, weight in cfg.model.get("loss", {}).items():
        finite(weight, f"model.loss.{name}", 0.0, what="weight")  # eq. 34
    drift = finite(cfg.module.get("lambda_drift", 0.0), "module.lambda_drift", 0.0, what="weight")
    if drift and cfg.data.chunk < 2:
        raise ConfigError(f"module.lambda_drift={drift} with data.chunk={cfg.data.chunk}: the displacement loss "
                          "sums runs of consecutive epochs, expected data.chunk of at least 2 (e.g. 32)")
    check_keys(cfg)  # a `+key=value` Hydra added to a schema's node (data.*, split, variant)
    check_targets(cfg, "config")  # before anything of model.* is instantiated: check_optimizer builds one
    if learnable(cfg):  # a model-based estimator has no optimizer to check
        check_optimizer(cfg.model.optimizer)
    if cfg.ckpt_path is not None:
        check_checkpoint(Path(cfg.ckpt_path))
    check_parts(cfg)
    check_experiment_name(cfg.logger.mlflow.experiment_name)
    check_tracking_uri(cfg.logger.mlflow.tracking_uri)


def check_parts(cfg: DictConfig) -> None:
    """Check the config groups a run is built from: its MLflow record, the checkpoint it keeps, a _target_ each.

    Args:
        cfg: the run's composed config.

    Raises:
        ConfigError: a logger or callback without a _target_, or no logger.mlflow or callbacks.best.
    """
    for group in ("logger", "callbacks"):
        for name, node in cfg.get(group, {}).items():
            if not isinstance(node, DictConfig) or "_target_" not in node:
                raise ConfigError(f"{group}.{name}: expected a config with a _target_ (see conf/{group}/)")
    if "mlflow" not in cfg.get("logger", {}):
        raise ConfigError("logger: the MLflow logger (logger.mlflow) is every run's record; keep it and add "
                          "others beside it, e.g. logger=[mlflow,csv]")
    if "best" not in cfg.get("callbacks", {}):
        raise ConfigError("callbacks: callbacks.best (the checkpoint of the lowest val/vrmse) is the one a run "
                          "keeps and tests; keep it and add others beside it, e.g. callbacks=early_stopping")


def check_optimizer(node: DictConfig) -> None:
    """Check model.optimizer: finite numbers, and what torch's own argument checks accept (on one dummy parameter).

    Args:
        node: the model.optimizer config node (a partial _target_ and its keyword arguments).

    Raises:
        ConfigError: a number that is not finite, or an argument the optimizer refuses (torch's own reason,
            e.g. "Invalid learning rate: -1.0").
    """
    for key, value in node.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            finite(value, f"model.optimizer.{key}")
    import torch
    from hydra.utils import instantiate

    try:
        instantiate(node)([torch.nn.Parameter(torch.zeros(1))])
    except Exception as err:  # torch says which argument, e.g. "Invalid learning rate: -1.0"
        cause = err.__cause__ or err
        raise ConfigError(f"model.optimizer ({node.get('_target_')}): {one_line(cause)}") from None


def one_line(err: BaseException) -> str:
    """An exception's whole message on one line (a message cut at its first line may stop mid-sentence).

    Args:
        err: the exception.

    Returns:
        Its message with every run of whitespace one space; its type's name when the message is empty.
    """
    return " ".join(str(err).split()) or type(err).__name__


def check_monitors(cfg: DictConfig, logged: set[str]) -> None:
    """Check that every callback's `monitor` is a metric the validation logs.

    Lightning would otherwise stop at the first epoch's end.

    Args:
        cfg: the run's composed config (its callbacks group).
        logged: the names of the metrics the validation logs.

    Raises:
        ConfigError: a callback monitors a metric not in `logged`.
    """
    for name, node in cfg.get("callbacks", {}).items():
        monitor = node.get("monitor") if isinstance(node, DictConfig) else None
        if monitor is not None and monitor not in logged:
            raise ConfigError(f"callbacks.{name}.monitor={monitor}: no such validation metric (one of "
                              f"{', '.join(sorted(logged))})")


def check_experiment_name(name) -> None:
    """Check logger.mlflow.experiment_name: a name MLflow can store (not empty, 256 characters at most).

    Args:
        name: the experiment name as composed.

    Raises:
        ConfigError: not text, blank, or longer than MAX_EXPERIMENT_NAME characters.
    """
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_EXPERIMENT_NAME:
        shown = f"{name[:40]!r}... ({len(name)} characters)" if isinstance(name, str) and len(name) > 40 else repr(name)
        raise ConfigError(f"logger.mlflow.experiment_name={shown}: expected a name of 1 to {MAX_EXPERIMENT_NAME} "
                          "characters, e.g. dvl-deeponet")


def check_metrics(metrics: Mapping[str, float], step: int | None = None) -> None:
    """Check that logged metrics are finite and velocity errors plausible: a run never ends FINISHED otherwise.

    Args:
        metrics: {metric name: value}; a name whose last part is in VELOCITY_METRICS is a velocity error (m/s).
        step: the epoch the metrics were logged at, for the message; None: not named.

    Raises:
        DivergedError: a value that is not finite, or a velocity error above MAX_VELOCITY_ERROR (m/s).
    """
    at = f" at epoch {step}" if step is not None else ""
    for name, value in metrics.items():
        value = float(value)
        if not math.isfinite(value):
            raise DivergedError(f"{name}={value}{at}: not a finite number (diverged training? try a smaller "
                                "model.optimizer.lr); the run fails")
        if name.rsplit("/", 1)[-1] in VELOCITY_METRICS and value > MAX_VELOCITY_ERROR:
            raise DivergedError(f"{name}={value:.3g} m/s{at}: not a plausible velocity error (> "
                                f"{MAX_VELOCITY_ERROR:g} m/s); the run fails")
