"""A run's parts from its config: data module, estimator (models.build), module, callbacks and loggers, made one way
for training (run) and the benchmarks; and what is tuned on validation before and after training."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from omegaconf import DictConfig

from ..config.files import load_checkpoint, save_checkpoint
from ..data.datamodule import AkitDataModule
from ..models.base import Estimator, Tuned
from ..models.build import build_estimator, instantiate_checked
from ..scoring.testing import predict
from ..scoring.uncertainty import fit_calibration, held_out_coverage

if TYPE_CHECKING:  # Lightning takes a second to import: a run that fits nothing needs none of it
    from lightning.pytorch.callbacks import Callback
    from lightning.pytorch.loggers import Logger

    from .module import VelocityModule

log = logging.getLogger(__name__)


def tune_on_validation(estimator: Estimator, datamodule) -> None:
    """Model-based parts choose their few settings on the validation trajectories (Estimator.tune, before
    training); the estimator keeps the choice as fitted state (its checkpoint), the config stays the input."""
    chosen = estimator.tune(list(datamodule.val_dataloader()), datamodule.train_dataloader())
    if chosen:
        log.info("tuned on validation: %s", chosen)


def tune_trained(estimator: Estimator, datamodule, checkpoint: str | None) -> Tuned | None:
    """What is chosen with the trained weights (Estimator.tune_trained: the filter gate's k and input guard) on the
    validation trajectories with the kept checkpoint's weights (the guard's statistics from the training inputs);
    the checkpoint is rewritten with the choice, so testing and loading it use it. None when nothing is tuned
    after training."""
    if not estimator.tuned_after_training:
        return None
    state = load_checkpoint(Path(checkpoint), "callbacks.best") if checkpoint else None
    if state is not None:
        estimator.load_state_dict(estimator_state(state["state_dict"]))
    # An estimator that scores drift on validation gets the drift score's K redraws, one batch each (navigation.py).
    validation = ([datamodule.draw_samples("val", d) for d in range(max(datamodule.drift_draws, 1))]
                  if estimator.tunes_on_draws else list(datamodule.val_dataloader()))
    tuned = estimator.tune_trained(validation, datamodule.train_dataloader())
    if state is not None:
        save_estimator_state(estimator, state, checkpoint)
    return tuned


def recalibrate(estimator: Estimator, datamodule, checkpoint: str | None) -> dict[str, float] | None:
    """Fit the covariance's recalibration (scoring.uncertainty.fit_calibration: scale c and Gauss-Markov rho) on the
    validation trajectories with the kept estimator, into its fitted state; the checkpoint is rewritten with it, so
    testing and loading it use it. Returns c, rho and the held-out validation coverage (uncertainty.held_out_coverage,
    which select=calibrated reads); None when the estimator has no covariance to recalibrate."""
    if not estimator.calibrated:
        return None
    estimator.covariance_scale.fill_(1.0)
    records = predict(estimator, datamodule.val_dataloader())
    v_hat, P, v, traj, t = (torch.cat([r[k] for r in records]) for k in ("v_hat", "cov", "v", "traj", "t"))
    defined = torch.isfinite(v_hat).all(-1)
    c, rho = fit_calibration(*(x[defined] for x in (v_hat, P, v, traj, t)))
    held_out = held_out_coverage(*(x[defined] for x in (v_hat, P, v, traj)))
    estimator.covariance_scale.fill_(c)
    estimator.error_correlation.fill_(rho)
    log.info("recalibrated on validation: covariance x %.3g, error correlation %.4g per epoch", c, rho)
    if checkpoint:
        save_estimator_state(estimator, load_checkpoint(Path(checkpoint), "callbacks.best"), checkpoint)
    return {"covariance_scale": c, "error_correlation": rho} | held_out


def save_estimator_state(estimator: Estimator, state: dict, checkpoint: str) -> None:
    """Rewrite the kept checkpoint (`state`, as loaded) with the estimator's weights and fitted state as they are now:
    what was chosen on validation after training is what testing and loading it use."""
    weights = state["state_dict"] | {f"{ESTIMATOR}{k}": v for k, v in estimator.state_dict().items()}
    save_checkpoint(state | {"state_dict": weights}, checkpoint)


ESTIMATOR = "estimator."  # the prefix of the estimator's weights in a checkpoint (VelocityModule.estimator)


def estimator_state(weights: dict) -> dict:
    """The estimator's own weights in a checkpoint's state_dict (the module's other buffers left out)."""
    return {k.removeprefix(ESTIMATOR): v for k, v in weights.items() if k.startswith(ESTIMATOR)}


def build_parts(cfg: DictConfig) -> tuple[AkitDataModule, Estimator]:
    """Data module (set up) and estimator (tuned on validation) of a run; every config and data error surfaces
    here, before MLflow. Without Lightning: an estimator that is not trained needs no module."""
    start = time.perf_counter()
    datamodule = instantiate_checked(cfg.data, "data", seed=cfg.seed, _convert_="all")  # the seed orders the batches
    estimator = build_estimator(cfg)
    estimator.check_variant(cfg.variant.name)  # before the data is read: a wrong variant fails at once
    built = time.perf_counter() - start
    start = time.perf_counter()
    datamodule.setup()
    log.info("data: %s (%.1f s)", datamodule.describe(), time.perf_counter() - start)
    start = time.perf_counter()
    tune_on_validation(estimator, datamodule)
    log.info("build: %s, %s (%.1f s)", type(estimator).__name__, parameters(estimator),
             built + time.perf_counter() - start)
    return datamodule, estimator


def parameters(estimator: Estimator) -> str:
    """How many weights `estimator` trains, in words ("model-based" when none)."""
    count = sum(p.numel() for p in estimator.parameters() if p.requires_grad)
    return f"{count:,} trainable parameters" if count else "model-based (nothing to train)"


def build(cfg: DictConfig) -> tuple[AkitDataModule, VelocityModule]:
    """Data module (set up) and module of a run (build_parts, and the module that trains its estimator)."""
    datamodule, estimator = build_parts(cfg)
    return datamodule, build_module(cfg, estimator)


def build_module(cfg: DictConfig, estimator: Estimator) -> VelocityModule:
    """The LightningModule of conf/module/ that trains, selects and tests `estimator`."""
    return instantiate_checked(cfg.module, "module", estimator=estimator, _convert_="all")


def checkpoint_dir(cfg: DictConfig) -> Path:
    """Where a run's checkpoints go: outputs/.../checkpoints (checkpoints/seed=S for each seed of a job of several
    members: trained one after another, their best and last checkpoints would replace each other's), or beside
    the checkpoint it resumes (Lightning restores the best score so far only when the folder is the same)."""
    if cfg.ckpt_path:
        return Path(cfg.ckpt_path).parent
    from hydra.core.hydra_config import HydraConfig  # only a running job has an output folder

    folder = Path(HydraConfig.get().runtime.output_dir) / "checkpoints"
    return folder / f"seed={cfg.seed}" if cfg.get("members", 1) > 1 else folder


def build_callbacks(cfg: DictConfig) -> dict[str, Callback]:
    """conf/callbacks/ by name, in config order (callbacks.best is the checkpoint a run keeps and tests); a
    `dirpath: null` is the run's checkpoint_dir, which the config leaves out: it is not what a run computes."""
    folder = None
    callbacks = {}
    for name, node in cfg.callbacks.items():
        where = {}
        if "dirpath" in node and node.dirpath is None:
            folder = folder or str(checkpoint_dir(cfg))
            where = {"dirpath": folder}
        callbacks[name] = instantiate_checked(node, f"callbacks.{name}", **where)
    return callbacks


def build_loggers(cfg: DictConfig) -> list[Logger]:
    """The Lightning loggers of conf/logger/ beside the MLflow run (logger.mlflow, opened by tracking.open_run)."""
    return [instantiate_checked(node, f"logger.{name}") for name, node in cfg.logger.items() if name != "mlflow"]


def resume_point(cfg: DictConfig) -> Path | None:
    """The checkpoint a stopped training resumes from: the file callbacks.last writes (last.ckpt in the run's
    checkpoints folder), whether or not it exists yet; None when the run has no such callback or fixed file name."""
    node = cfg.get("callbacks", {}).get("last")
    if node is None or "{" in str(node.get("filename") or "{"):
        return None
    try:
        folder = Path(node.dirpath) if node.get("dirpath") else checkpoint_dir(cfg)
    except ValueError:  # outside a Hydra job: no output folder
        return None
    return folder / f"{node.filename}.ckpt"
