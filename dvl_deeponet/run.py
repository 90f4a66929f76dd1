"""Entry point: `python -m dvl_deeponet.run variant=III split=S2` trains, selects, tests and logs one run."""

from __future__ import annotations

import logging
import sys
import time

import hydra
import lightning as L
import mlflow
import pandas as pd
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig

from .build import build, build_callbacks, build_loggers, checkpoint_dir, tune_safeguard
from .checks import check_config
from .conf import CONFIG_DIR  # pkg://dvl_deeponet.conf: the top-level conf/, packaged
from .console import silence_dependency_warnings
from .drift import COLUMNS as DRIFT_COLUMNS
from .drift import drift_metrics, drift_table
from .errors import UserError, VariantError
from .lifecycle import stop_signals
from .mlflow_model import log_estimator_model
from .tracking import check_tracking_server, log_inputs, log_safeguard, log_test_artifacts, open_run, tracking_uri

log = logging.getLogger(__name__)
silence_dependency_warnings()


def check_run(cfg: DictConfig) -> None:
    """Stop on a bad config value, checkpoint, store or tracking server before any data is read."""
    check_config(cfg)
    check_tracking_server(tracking_uri(cfg))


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
        log.info("%s: skipped, %s", cfg.logger.mlflow.run_name, err)  # a study sweeping scenarios x estimators
        return None
    if not module.estimator.learnable and cfg.study != "single" and cfg.seed != 0:
        # A model-based estimator has no training seed and the noise seed is the study's: one run is enough.
        log.info("%s: model-based, identical for every seed; its run is seed 0", cfg.logger.mlflow.run_name)
        return None
    start = time.perf_counter()
    with open_run(cfg) as logger:
        log_inputs(datamodule, cfg)
        callbacks = build_callbacks(cfg)
        trainer = instantiate(cfg.trainer, logger=[logger, *build_loggers(cfg)], callbacks=[
            *callbacks.values(), *logger.callbacks()], enable_progress_bar=show_progress(cfg))
        if module.estimator.learnable and cfg.trainer.max_epochs > 0:
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
            checkpoint = callbacks["best"].best_model_path
            gated = tune_safeguard(cfg, module, datamodule, checkpoint)  # with safeguard=gate, else None
            results = trainer.test(module, datamodule=datamodule, ckpt_path=checkpoint, verbose=False)
        else:  # model-based, or max_epochs=0: the estimator as built (e.g. released weights) is what is scored
            trainer.validate(module, datamodule=datamodule, verbose=False)
            gated = tune_safeguard(cfg, module, datamodule, None)
            results = trainer.test(module, datamodule=datamodule, verbose=False)
            checkpoint = None
            if module.estimator.learnable:  # the weights scored, as a checkpoint a trained run would keep
                checkpoint = str(checkpoint_dir(cfg) / "best-epoch=0-untrained.ckpt")
                trainer.save_checkpoint(checkpoint)
        # The kept checkpoint's validation predictions: what a seed ensemble is selected on (report).
        validation = trainer.predict(module, dataloaders=datamodule.val_dataloader())
        predictions = module.predictions_frame()
        # The dead-reckoning drift of the test velocity errors, in metres (drift.py; checked like every metric).
        drift = drift_metrics(drift_table(predictions, {i: t.gt for i, t in datamodule.trajectories.items()}))
        logger.log_metrics(drift)
        scores = results[0] | drift | {"val/vrmse_best": float(module.val_vrmse_best.compute()),
                                       "best_epoch": int(module.best_epoch)}
        if gated is not None:  # the run's estimator is the gated one: so is its validation score
            scores |= log_safeguard(cfg, logger, gated, scores["val/vrmse_best"])
        logger.log_metrics({"time/run_s": time.perf_counter() - start})
        log_test_artifacts(predictions, module.predictions_frame(validation), checkpoint)
        log_estimator_model(cfg, checkpoint, datamodule.trajectories[cfg.split.test[0]])
        log_summary(scores, tracking_uri(cfg))
    return scores


def show_progress(cfg: DictConfig) -> bool:
    """trainer.enable_progress_bar, or by default a (rich) bar only when the output is a terminal."""
    shown = cfg.trainer.get("enable_progress_bar")
    return sys.stdout.isatty() if shown is None else bool(shown)


def log_summary(scores: dict[str, float], uri: str) -> None:
    """The test metrics overall and per trajectory, the kept epoch's validation score, where the run was logged."""
    rows = {}
    for key, value in scores.items():
        if key.startswith("test/"):
            scope, _, name = key.removeprefix("test/").rpartition("/")
            rows.setdefault(scope or "all", {})[name] = value
    # Overall there is no one distance (drift_pct is sum of finals / sum of distances): '-' in that cell.
    table = pd.DataFrame(rows).T.reindex(columns=["vrmse", "vmae", "rmse_x", "rmse_y", "rmse_z", "r2", "vaf",
                                                  *DRIFT_COLUMNS])
    run = mlflow.active_run()
    log.info("\nTest metrics (m/s; R2 mean over axes; VAF %% mean over axes; drift: dead-reckoning, horizontal, m; "
             "distance travelled m; drift_pct: final drift %% of distance; all: mean final, largest max)\n%s\n\n"
             "Validation VRMSE of the kept epoch %d: %.4f\nMLflow run %s (%s) in %s\n  open the UI with: mlflow ui "
             "--backend-store-uri %s",
             table.to_string(float_format=lambda x: f"{x:.4f}", na_rep="-"), scores["best_epoch"],
             scores["val/vrmse_best"],
             run.info.run_id, run.info.run_name, uri, uri)


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    """The Hydra task; its value (what a sweeper minimizes) is the kept checkpoint's validation VRMSE, never a test.

    SIGTERM and SIGINT end it with lifecycle.Stopped: exit status 143 or 130, the MLflow run KILLED."""
    try:
        with stop_signals():
            metrics = train_and_test(cfg)
        return metrics and metrics["val/vrmse_best"]
    except UserError as err:
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # the launcher reports it as the job's failure (an exit would kill a Ray worker unexplained)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
