"""What one job of `python -m dvl_deeponet.run` does: build, train where there is something to fit (training.fit,
the only part that imports Lightning), select on validation, test and log its seeds' runs (each through its run's
record, tracking.runs.RunRecord)."""

from __future__ import annotations

import logging
import time

import torch
from omegaconf import DictConfig

from ..cli.noise import silence_dependency_warnings
from ..config.checks import check_config
from ..config.files import save_checkpoint
from ..data.datamodule import AkitDataModule
from ..data.inputs import checkpoint_inputs
from ..errors import VariantError
from ..inference.loading import CHECKPOINT_PREFIX
from ..mlflow_model import run_model
from ..models.base import Estimator, Tuned
from ..physics import seed_everything
from ..scoring.drift import drift_metrics, drift_table
from ..scoring.navigation import draw_predictions, navigation_metrics, navigation_table
from ..scoring.testing import covariance_scores, evaluating, predict, predictions_table, test_pass, validation_vrmse
from ..tracking.runs import RunRecord, RunResult, open_run
from ..tracking.store import check_tracking_server, configure_mlflow, tracking_uri, warm_store
from .build import build_module, build_parts, checkpoint_dir, recalibrate, tune_trained
from .epochs import BestScore, EpochSums

log = logging.getLogger(__name__)


def check_run(cfg: DictConfig) -> None:
    """Stop on a bad config value, checkpoint, store or tracking server before any data is read."""
    check_config(cfg)
    check_tracking_server(tracking_uri(cfg))


def train_and_test(cfg: DictConfig, started: float | None = None) -> list[dict[str, float]]:
    """Train, select and test the seeds this job trains (`members`, seed_block); one MLflow run and scores each.
    `started`: when the job began (time.time()), the start of its runs in MLflow; by default now."""
    started = time.time() if started is None else started
    silence_dependency_warnings()
    configure_mlflow()
    check_run(cfg)
    warm_store(tracking_uri(cfg))  # an existing store opens while the data loads; the run waits on it where it logs
    log.info("start: libraries loaded, config checked (%.1f s)", time.time() - started)
    set_cpu(cfg)
    seed_everything(cfg.seed)
    try:
        datamodule, estimator = build_parts(cfg)
    except VariantError as err:
        if cfg.study == "single":
            raise
        log.info("%s: skipped, %s", cfg.logger.mlflow.run_name, err)  # a study sweeping scenarios x estimators
        return []
    if not trains(cfg, estimator):
        if not estimator.learnable and cfg.study != "single" and cfg.seed != 0:
            # A model-based estimator has no training seed and the noise seed is the study's: one run is enough.
            log.info("%s: model-based, identical for every seed; its run is seed 0", cfg.logger.mlflow.run_name)
            return []
        return [score_as_built(cfg, datamodule, estimator, started)]
    from .fit import train_seeds  # Lightning (a second to import): only a job with something to fit needs it

    return train_seeds(cfg, datamodule, build_module(cfg, estimator), started)


def trains(cfg: DictConfig, estimator: Estimator) -> bool:
    """Whether the run trains its estimator: it has parameters to train and trainer.max_epochs > 0 (else the
    estimator as built, e.g. released weights or a model-based one, is what is scored)."""
    return estimator.learnable and cfg.trainer.max_epochs > 0


def set_cpu(cfg: DictConfig) -> None:
    """This process's torch CPU settings for training: threads, and denormal floats computed as zero."""
    torch.set_num_threads(cfg.threads)
    if not torch.set_flush_denormal(cfg.flush_denormal) and cfg.flush_denormal:
        log.info("flush_denormal=true: not supported by this CPU, denormal floats are computed as they are")


def seed_block(cfg: DictConfig) -> list[int]:
    """The seeds a job trains: seed .. seed+members-1; in a study, whose sweep steps the seed by members
    (conf/experiment/*: seed 0, members, 2 members, ... below seeds), no further than its last seed, seeds-1."""
    end = cfg.seed + cfg.members
    if cfg.study != "single":
        end = max(min(end, cfg.seeds), cfg.seed + 1)  # the job's own seed at least
    return list(range(cfg.seed, end))


def member_config(cfg: DictConfig, seed: int) -> DictConfig:
    """The config of seed `seed`'s run: the job's, another seed."""
    member = cfg.copy()
    member.seed = seed
    return member


def score_as_built(cfg: DictConfig, datamodule: AkitDataModule, estimator: Estimator,
                   started: float) -> dict[str, float]:
    """Score the estimator as built (model-based, or trainer.max_epochs=0: e.g. released weights): one validation
    pass, logged as a trained run's epoch 0 is, then the test; no Trainer. `started`: when its job began."""
    # An estimator with weights is validated on its loss terms too, which its module (Lightning's) computes: built
    # before the run opens, so that a config error surfaces before MLflow
    module = build_module(cfg, estimator) if estimator.learnable else None
    with open_run(cfg, False, started=started) as record:
        record.log_inputs(datamodule)
        best = BestScore()
        best_epoch = torch.tensor(0)
        terms = validation_terms(estimator, datamodule, module)
        best.keep(torch.tensor(terms["val/vrmse"]), 0, best_epoch)
        record.logger.log_metrics(terms | {"val/vrmse_best": float(best.min_value), "val/best_epoch": 0.0}, step=0)
        checkpoint = None
        if estimator.learnable:  # the weights scored, as a checkpoint a trained run would keep
            checkpoint = checkpoint_dir(cfg) / "best-epoch=0-untrained.ckpt"
        elif estimator.fitted_state() or datamodule.state_dict()["alignment"]:  # e.g. the filter's q
            checkpoint = checkpoint_dir(cfg) / "best-epoch=0-model-based.ckpt"
        if checkpoint:
            save_as_built(estimator, datamodule, best, best_epoch, checkpoint)
        return test_and_log(cfg, estimator, datamodule, record, str(checkpoint) if checkpoint else None,
                            kept_epoch=0, validation_best=float(best.min_value))


def validation_terms(estimator: Estimator, datamodule: AkitDataModule, module=None) -> dict[str, float]:
    """val/vrmse of the estimator as built and, with its VelocityModule (one with weights), its validation loss
    terms: the epoch means VelocityModule.validation_step logs."""
    records = predict(estimator, datamodule.val_dataloader())
    terms = {"val/vrmse": validation_vrmse(records)}
    if module is not None:
        sums = EpochSums()
        with evaluating(module):
            for batch, record in zip(datamodule.val_dataloader(), records, strict=True):
                sums.add(module.losses(batch, record["v_hat"]), len(batch["v"]))
        terms = {f"val/{k}": float(v) for k, v in sums.means().items()} | terms
    return terms


def save_as_built(estimator: Estimator, datamodule: AkitDataModule, best: BestScore, best_epoch: torch.Tensor,
                  path) -> None:
    """The checkpoint a run of the estimator as built keeps: its weights or fitted state under the module's keys,
    the kept score and epoch, and the data module's input state, as a trained run's best checkpoint holds them."""
    weights = ({f"{CHECKPOINT_PREFIX}{k}": v for k, v in estimator.state_dict().items()}
               | {"best_epoch": best_epoch} | {f"val_vrmse_best.{k}": v for k, v in best.state_dict().items()})
    save_checkpoint({"epoch": 0, "global_step": 0, "state_dict": weights} | checkpoint_inputs(datamodule), path)


def test_and_log(cfg: DictConfig, estimator: Estimator, datamodule: AkitDataModule, record: RunRecord,
                 checkpoint: str | None, kept_epoch: int, validation_best: float) -> dict[str, float]:
    """Test the kept estimator (evaluate) and log its result and model through the run's record; its scores."""
    result = evaluate(estimator, datamodule, checkpoint, kept_epoch, validation_best)
    record.log_result(result, run_model(cfg, estimator, datamodule, checkpoint))
    return result.scores


def evaluate(estimator: Estimator, datamodule: AkitDataModule, checkpoint: str | None, kept_epoch: int,
             validation_best: float) -> RunResult:
    """Test the kept estimator (behind its gate, if any, tuned on validation first): its scores, test and validation
    predictions, drift draws, the choice tuned and the fitted state, as the RunResult the run's record logs.

    Args:
        estimator: the kept estimator (a trained one holds its kept checkpoint's weights).
        datamodule: the run's data.
        checkpoint: the kept checkpoint (None: nothing to keep); rewritten with what is tuned after training.
        kept_epoch: its epoch (0 for an estimator as built).
        validation_best: its validation VRMSE, the run's val/vrmse_best.
    """
    tuned = tune_trained(estimator, datamodule, checkpoint)  # with safeguard=gate, else None
    estimator.eval()  # from here on it only predicts, and its model is logged as it predicts
    recalibrated = recalibrate(estimator, datamodule, checkpoint) or {}  # a covariance's scale and correlation
    tested = test_pass(estimator, datamodule.test_dataloader(), datamodule.split["test"])
    predictions = predictions_table(tested.records)
    # The kept estimator's validation predictions: what a seed ensemble is selected on (report).
    validation_records = predict(estimator, datamodule.val_dataloader())
    validation = predictions_table(validation_records)
    # The dead-reckoning drift of the test velocity errors, in metres (drift.py; checked like every metric).
    drift = drift_metrics(drift_table(predictions, {i: t.gt for i, t in datamodule.trajectories.items()}))
    # The drift score over K redraws of the validation and test noise, beside LS on the same draws (navigation.py).
    draws, navigation = navigation_score(estimator, datamodule)
    if draws is not None:
        drift |= navigation_metrics(navigation, draws)
    held_out = {f"val/{k}": x for k, x in recalibrated.items() if k.endswith("_held_out")}
    scores = (tested.scores | tested.trajectories | drift | covariance_scores(validation_records, "val/") | held_out
              | {"val/vrmse_best": validation_best, "best_epoch": kept_epoch})
    if tuned is not None:  # the run's estimator is the tuned (gated) one: so is its validation score
        scores |= tuned_scores(tuned, scores["val/vrmse_best"])
    return RunResult(scores, predictions, validation, kept_epoch, checkpoint, estimator.fitted_state(), tuned, draws,
                     navigation)


def tuned_scores(tuned: Tuned, network: float) -> dict[str, float]:
    """What was chosen after training (build.tune_trained, e.g. the gate's k and guard quantile) scores on
    validation: the run's val/vrmse_best, beside the network's own, val/vrmse_network."""
    return {"val/vrmse_best": tuned.validation_vrmse, "val/vrmse_network": network}


def navigation_score(estimator: Estimator, datamodule: AkitDataModule):
    """The drift score of the kept estimator over data.drift_draws redraws of the validation and test noise
    (navigation.py): its draws and per-trajectory table; (None, None) with data.drift_draws=0."""
    if not datamodule.drift_draws:
        return None, None
    with evaluating(estimator):
        draws = draw_predictions(estimator, datamodule)
    return draws, navigation_table(draws)
