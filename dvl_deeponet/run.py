"""Entry point: `python -m dvl_deeponet.run variant=III split=S2` trains, selects, tests and logs one run."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import lightning as L
import mlflow
import pandas as pd
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from omegaconf import DictConfig, open_dict

from .errors import ConfigError, UserError, VariantError
from .models.base import Estimator
from .models.residual import Residual
from .module import VelocityModule
from .physics import epoch_seed
from .tracking import check_tracking_server, log_test_artifacts, open_run, tracking_uri


def instantiate_checked(node, **kwargs):
    """hydra.utils.instantiate, with a UserError raised by a constructor passed on unwrapped."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        if isinstance(err.__cause__, UserError):
            raise err.__cause__ from None
        raise


def check_run(cfg: DictConfig) -> None:
    """Stop on a bad seed, checkpoint or tracking server before any data is read."""
    if not isinstance(cfg.seed, int) or isinstance(cfg.seed, bool) or not 0 <= cfg.seed < 2**32:
        raise ConfigError(f"seed={cfg.seed}: expected a whole number from 0 to {2**32 - 1}")
    if cfg.ckpt_path is not None and not Path(cfg.ckpt_path).is_file():
        raise ConfigError(f"ckpt_path={cfg.ckpt_path}: no such checkpoint file")
    check_tracking_server(tracking_uri(cfg))


def build_estimator(cfg: DictConfig, **overrides) -> Estimator:
    """The estimator of `cfg.model`; with `model.physics`, in residual form around that physics estimate."""
    estimator = instantiate_checked(cfg.model.estimator, **overrides, _convert_="all")
    if "physics" in cfg.model:
        estimator = Residual(estimator, instantiate_checked(cfg.model.physics, _convert_="all"))
    return estimator


def tune_on_validation(cfg: DictConfig, estimator: Estimator, datamodule) -> None:
    """Model-based parts choose their few settings on the validation trajectories; `cfg` records the choice."""
    key, part = ("physics", estimator.physics) if "physics" in cfg.model else ("estimator", estimator)
    if hasattr(part, "tune"):
        chosen = part.tune(list(datamodule.val_dataloader()))
        print(f"tuned on validation: {chosen}")
        with open_dict(cfg):
            cfg.model[key].update(chosen)  # the logged config.yaml rebuilds the tuned estimator


def build(cfg: DictConfig) -> tuple[L.LightningDataModule, VelocityModule]:
    """Data module and module of a run; every config and data error surfaces here, before MLflow."""
    datamodule = instantiate_checked(cfg.data, seed=cfg.seed, _convert_="all")  # the seed orders the batches
    estimator = build_estimator(cfg)
    estimator.check_variant(cfg.variant.name)
    datamodule.setup()
    tune_on_validation(cfg, estimator, datamodule)
    optimizer = instantiate(cfg.model.optimizer) if "optimizer" in cfg.model else None
    module = VelocityModule(
        estimator,
        **cfg.model.get("loss", {}),
        optimizer=optimizer,
        beam_angle_deg=cfg.data.beam_angle_deg,
        azimuths_deg=list(cfg.data.azimuths_deg),
        test_trajectories=list(cfg.split.test),
    )
    return datamodule, module


def train_and_test(cfg: DictConfig) -> dict[str, float] | None:
    """Fit on the training trajectories, keep the best validation epoch, test it once; log it all."""
    check_run(cfg)
    torch.set_num_threads(cfg.threads)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    try:
        datamodule, module = build(cfg)
    except VariantError as err:
        if cfg.study == "single":
            raise
        print(f"{cfg.logger.run_name}: skipped, {err}")  # a study sweeping scenarios x estimators
        return None
    if not module.estimator.learnable and cfg.study != "single" and cfg.seed != 0:
        # A model-based estimator has no training seed and the noise seed is the study's: one run is enough.
        print(f"{cfg.logger.run_name}: model-based, identical for every seed; its run is seed 0")
        return None
    start = time.perf_counter()
    with open_run(cfg) as logger:
        # A resumed run writes beside the checkpoint it resumes: Lightning restores the best score so far
        # only when the folder is the same.
        dirpath = Path(cfg.ckpt_path).parent if cfg.ckpt_path else f"{hydra_output_dir()}/checkpoints"
        best = ModelCheckpoint(monitor="val/vrmse", mode="min", save_top_k=1, filename="best-{epoch}",
                               dirpath=dirpath)
        # last.ckpt of every epoch, to resume from: since Lightning 2.6 `save_last=True` beside a monitor
        # writes it only in epochs that improve the monitored score. After `best`, so it holds the best so far.
        last = ModelCheckpoint(filename="last", dirpath=dirpath)
        trainer = instantiate(cfg.trainer, logger=logger, callbacks=[best, last, SeedEachEpoch(cfg.seed)])
        if module.estimator.learnable:
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
            val_best = float(best.best_model_score)
            results = trainer.test(module, datamodule=datamodule, ckpt_path=best.best_model_path, verbose=False)
        else:  # model-based: nothing to fit; the validation score is logged for the same comparison
            [validated] = trainer.validate(module, datamodule=datamodule, verbose=False)
            val_best = validated["val/vrmse"]
            results = trainer.test(module, datamodule=datamodule, verbose=False)
        # The kept checkpoint's validation predictions: what a seed ensemble is selected on (report).
        validation = trainer.predict(module, dataloaders=datamodule.val_dataloader())
        logger.log_metrics({"time/run_s": time.perf_counter() - start, "val/vrmse_best": val_best})
        log_test_artifacts(module.predictions_frame(), module.predictions_frame(validation),
                           best.best_model_path or None)
        print_summary(results[0], logger)
    return results[0] | {"val/vrmse_best": val_best}


class SeedEachEpoch(Callback):
    """Reseed the global RNG from (seed, epoch): dropout of a resumed epoch draws what it drew uninterrupted."""

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        torch.manual_seed(epoch_seed(self.seed, trainer.current_epoch))


def hydra_output_dir() -> str:
    return hydra.core.hydra_config.HydraConfig.get().runtime.output_dir


def print_summary(metrics: dict[str, float], logger) -> None:
    """The test metrics overall and per trajectory, and where the run was logged."""
    rows = {}
    for key, value in metrics.items():
        scope, _, name = key.removeprefix("test/").rpartition("/")
        rows.setdefault(scope or "all", {})[name] = value
    table = pd.DataFrame(rows).T[["vrmse", "vmae", "rmse_x", "rmse_y", "rmse_z", "r2", "vaf"]]
    print("\nTest metrics (m/s; R2 mean over axes; VAF % mean over axes)")
    print(table.to_string(float_format=lambda x: f"{x:.4f}"))
    print(f"\nMLflow run {logger.run_id} ({mlflow.active_run().info.run_name}) in {logger._tracking_uri}")
    print(f"  open the UI with: mlflow ui --backend-store-uri {logger._tracking_uri}")


# An absolute path: Hydra resolves a relative one against the caller, which differs under `-m` and in tests.
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "conf")


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    """The Hydra task; its value, what a sweeper minimizes, is the kept checkpoint's validation VRMSE, never a test score."""
    try:
        metrics = train_and_test(cfg)
        return metrics and metrics["val/vrmse_best"]
    except UserError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
