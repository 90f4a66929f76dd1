"""What one job of `python -m dvl_deeponet.run` does: train, select on validation, test and log its seeds' runs
(each through its run's record, tracking.runs.RunRecord)."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from ..config.checks import check_config, check_monitors
from ..config.files import check_resumes
from ..errors import VariantError
from ..mlflow_model import run_model
from ..models.base import Tuned
from ..models.build import build_estimator
from ..scoring.drift import drift_metrics, drift_table
from ..scoring.navigation import draw_predictions, navigation_metrics, navigation_table
from ..tracking.runs import RunRecord, RunResult, open_run
from ..tracking.store import check_tracking_server, configure_mlflow, tracking_uri
from .build import build, build_callbacks, build_loggers, build_module, checkpoint_dir, resume_point, tune_trained
from .callbacks import StopAtBatchEnd
from .console import silence_dependency_warnings
from .members import MemberBatches, MemberStack, not_vectorizable, save_member_checkpoint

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
    set_cpu(cfg)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    try:
        datamodule, module = build(cfg)
    except VariantError as err:
        if cfg.study == "single":
            raise
        log.info("%s: skipped, %s", cfg.logger.mlflow.run_name, err)  # a study sweeping scenarios x estimators
        return []
    check_built(cfg, datamodule, module)
    if not trains(cfg, module):
        if not module.estimator.learnable and cfg.study != "single" and cfg.seed != 0:
            # A model-based estimator has no training seed and the noise seed is the study's: one run is enough.
            log.info("%s: model-based, identical for every seed; its run is seed 0", cfg.logger.mlflow.run_name)
            return []
        return [run_one(cfg, datamodule, module, started)]
    seeds, why_not = seed_block(cfg), not_vectorizable(module.estimator, module)
    if len(seeds) == 1:
        return [run_one(cfg, datamodule, module, started)]
    if why_not:  # the fallback: one seed after another, each exactly the run it is alone
        log.info("members=%d: %s, so its seeds %s train one after another", cfg.members, why_not, seeds)
        return [run_one(cfg, datamodule, module, started)] + [train_alone(member_config(cfg, s)) for s in seeds[1:]]
    return train_members(cfg, datamodule, module, seeds, started)


def trains(cfg: DictConfig, module) -> bool:
    """Whether the run trains its estimator: it has parameters to train and trainer.max_epochs > 0 (else the
    estimator as built, e.g. released weights or a model-based one, is what is scored)."""
    return module.estimator.learnable and cfg.trainer.max_epochs > 0


def check_built(cfg: DictConfig, datamodule, module) -> None:
    """What only the built module tells, checked before the MLflow run opens: each callback monitors a metric
    the validation logs, and ckpt_path is a checkpoint of this model and optimizer."""
    if not trains(cfg, module):
        return  # nothing is fitted: no checkpoint is monitored or resumed
    check_monitors(cfg, validation_metrics(module, datamodule))
    if cfg.ckpt_path is not None:
        check_resumes(Path(cfg.ckpt_path), module)


def validation_metrics(module, datamodule) -> set[str]:
    """The metrics a validation epoch logs (VelocityModule.validation_step and on_validation_epoch_end), from
    one validation batch; in eval mode and a forked RNG, so that the training draws what it draws unchecked."""
    batch = next(iter(datamodule.val_dataloader()))
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        module.eval()
        try:
            terms = module.losses(batch)
        finally:
            module.train()
    return {f"val/{k}" for k in terms} | {"val/vrmse", "val/vrmse_best", "val/best_epoch"}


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


def train_alone(cfg: DictConfig) -> dict[str, float]:
    """One seed's run from scratch, as a job of its own would train it."""
    started = time.time()
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    datamodule, module = build(cfg)
    return run_one(cfg, datamodule, module, started)


def run_one(cfg: DictConfig, datamodule, module, started: float) -> dict[str, float]:
    """Fit on the training trajectories, keep the best validation epoch, test it once; log it all. `started`:
    when its job began (time.time()), the run's start in MLflow, so that its duration is the job's."""
    trained = trains(cfg, module)
    with open_run(cfg, trained, started=started, resume=resume_point(cfg) if trained else None) as record:
        record.log_inputs(datamodule)
        callbacks = build_callbacks(cfg)
        trainer = run_trainer(cfg, record, callbacks.values())
        if trained:
            trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.ckpt_path)
            checkpoint = callbacks["best"].best_model_path
        else:  # model-based, or max_epochs=0: the estimator as built (e.g. released weights) is what is scored
            trainer.validate(module, datamodule=datamodule, verbose=False)
            checkpoint = None
            if module.estimator.learnable:  # the weights scored, as a checkpoint a trained run would keep
                checkpoint = str(checkpoint_dir(cfg) / "best-epoch=0-untrained.ckpt")
            elif module.estimator.fitted_state() or datamodule.state_dict()["alignment"]:  # e.g. the filter's q
                checkpoint = str(checkpoint_dir(cfg) / "best-epoch=0-model-based.ckpt")
            if checkpoint:
                trainer.save_checkpoint(checkpoint)
        return test_and_log(cfg, trainer, module, datamodule, record, checkpoint)


def run_trainer(cfg: DictConfig, record: RunRecord, callbacks) -> L.Trainer:
    """The Lightning Trainer of one run: conf/trainer, the run's loggers and callbacks."""
    return instantiate(cfg.trainer, logger=[record.logger, *build_loggers(cfg)],
                       callbacks=[*callbacks, *record.callbacks(), StopAtBatchEnd()],
                       enable_progress_bar=show_progress(cfg))


def member_modules(cfg: DictConfig, first, seeds: list[int]) -> tuple[list[DictConfig], list]:
    """The configs and VelocityModules of `seeds`, each initialized as that seed's run alone; `first` is seeds[0]'s."""
    configs, modules = [cfg], [first]
    for seed in seeds[1:]:
        configs.append(member_config(cfg, seed))
        L.seed_everything(seed, workers=True, verbose=False)  # the initialization of that seed's run alone
        modules.append(build_module(configs[-1], build_estimator(configs[-1])))
        modules[-1].estimator.load_fitted(first.estimator.fitted_state())  # what the job tuned on validation
    return configs, modules


def train_members(cfg: DictConfig, datamodule, first, seeds: list[int], started: float) -> list[dict[str, float]]:
    """The seeds trained as one vectorized model (members.MemberStack), then each member's run: its epoch history,
    its best checkpoint, test, predictions and artifacts, as a run of that seed alone would log them. Every
    member's run starts when the job did (`started`): each was trained from then on."""
    start = time.perf_counter()
    configs, modules = member_modules(cfg, first, seeds)
    stack = MemberStack(modules)
    fitting = instantiate(cfg.trainer, logger=False, enable_checkpointing=False, callbacks=[StopAtBatchEnd()],
                          enable_progress_bar=show_progress(cfg))
    batches = MemberBatches([datamodule.train_batches(s) for s in seeds], epoch=lambda: fitting.current_epoch)
    fitting.fit(stack, train_dataloaders=batches, val_dataloaders=datamodule.val_dataloader())
    fitted = time.perf_counter() - start
    log.info("members=%d: seeds %s trained as one vectorized model in %.1f s", len(seeds), seeds, fitted)
    scores, runs = [], []
    for k, (member, module) in enumerate(zip(configs, modules, strict=True)):
        with open_run(member, True, members=seeds, started=started, resume=resume_point(member)) as record:
            record.log_inputs(datamodule)
            record.log_epochs(stack.history[k])
            stack.unstack(k, module)
            checkpoint = save_member_checkpoint(member, module, datamodule)
            trainer = run_trainer(member, record, [])
            scores.append(test_and_log(member, trainer, module, datamodule, record, checkpoint))
            runs.append(record.run_id)
    log.info("Their seed ensemble: python -m dvl_deeponet.predict run_id=%s tracking_uri=%s input=<trajectory "
             "folder> output=<csv>", ",".join(runs), tracking_uri(cfg))
    return scores


def test_and_log(cfg: DictConfig, trainer: L.Trainer, module, datamodule, record: RunRecord,
                 checkpoint: str | None) -> dict[str, float]:
    """Test the kept checkpoint (evaluate) and log its result and model through the run's record; its scores."""
    result = evaluate(trainer, module, datamodule, checkpoint)
    record.log_result(result, run_model(cfg, module.estimator, datamodule, checkpoint))
    return result.scores


def evaluate(trainer: L.Trainer, module, datamodule, checkpoint: str | None) -> RunResult:
    """Test the kept checkpoint (behind its gate, if any, tuned on validation first): its scores, test and validation
    predictions, drift draws, the choice tuned and the fitted state, as the RunResult the run's record logs. The
    module holds the kept weights after it."""
    tuned = tune_trained(module, datamodule, checkpoint)  # with safeguard=gate, else None
    results = trainer.test(module, datamodule=datamodule, ckpt_path=checkpoint, verbose=False)
    # The kept checkpoint's validation predictions: what a seed ensemble is selected on (report).
    validation = trainer.predict(module, dataloaders=datamodule.val_dataloader())
    predictions = module.predictions_frame()
    # The dead-reckoning drift of the test velocity errors, in metres (drift.py; checked like every metric).
    drift = drift_metrics(drift_table(predictions, {i: t.gt for i, t in datamodule.trajectories.items()}))
    # The drift score over K redraws of the validation and test noise, beside LS on the same draws (navigation.py).
    draws, navigation = navigation_score(module, datamodule)
    if draws is not None:
        drift |= navigation_metrics(navigation, draws)
    kept = int(module.best_epoch)
    scores = (results[0] | module.trajectory_scores | drift
              | {"val/vrmse_best": float(module.val_vrmse_best.min_value), "best_epoch": kept})
    if tuned is not None:  # the run's estimator is the tuned (gated) one: so is its validation score
        scores |= tuned_scores(tuned, scores["val/vrmse_best"])
    return RunResult(scores, predictions, module.predictions_frame(validation), kept, checkpoint,
                     module.estimator.fitted_state(), tuned, draws, navigation)


def tuned_scores(tuned: Tuned, network: float) -> dict[str, float]:
    """What was chosen after training (build.tune_trained, e.g. the gate's k and guard quantile) scores on
    validation: the run's val/vrmse_best, beside the network's own, val/vrmse_network."""
    return {"val/vrmse_best": tuned.validation_vrmse, "val/vrmse_network": network}


def navigation_score(module, datamodule):
    """The drift score of the kept estimator over data.drift_draws redraws of the validation and test noise
    (navigation.py): its draws and per-trajectory table; (None, None) with data.drift_draws=0."""
    if not datamodule.drift_draws:
        return None, None
    module.eval()
    draws = draw_predictions(module, datamodule)
    return draws, navigation_table(draws)


def show_progress(cfg: DictConfig) -> bool:
    """trainer.enable_progress_bar, or by default a (rich) bar only when the output is a terminal."""
    shown = cfg.trainer.get("enable_progress_bar")
    return sys.stdout.isatty() if shown is None else bool(shown)
