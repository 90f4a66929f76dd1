"""Fitting, with Lightning: a trained run's Trainer on the data module's batches, its best epoch kept, and seeds
trained as one vectorized model (members). Only a job with something to fit imports it (training.job)."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig

from ..config.checks import check_monitors
from ..config.files import check_resumes, load_checkpoint
from ..data.datamodule import AkitDataModule
from ..models.build import build_estimator
from ..physics import seed_everything
from ..tracking.runs import RunRecord, open_run
from ..tracking.store import tracking_uri
from .build import build, build_callbacks, build_loggers, build_module, resume_point
from .callbacks import StopAtBatchEnd
from .job import member_config, seed_block, test_and_log
from .members import MemberBatches, MemberStack, not_vectorizable, save_member_checkpoint
from .module import VelocityModule
from .record import MetricsStored, TrainerLogger

log = logging.getLogger(__name__)


def train_seeds(cfg: DictConfig, datamodule: AkitDataModule, module: VelocityModule,
                started: float) -> list[dict[str, float]]:
    """Train, select and test the seeds of the job (job.seed_block): alone, one after another where they cannot be
    vectorized, else as one vectorized model; one MLflow run and its scores each. `started`: when the job began."""
    check_built(cfg, datamodule, module)
    seeds, why_not = seed_block(cfg), not_vectorizable(module.estimator, module)
    if len(seeds) == 1:
        return [run_trained(cfg, datamodule, module, started)]
    if why_not:  # the fallback: one seed after another, each exactly the run it is alone
        log.info("members=%d: %s, so its seeds %s train one after another", cfg.members, why_not, seeds)
        return [run_trained(cfg, datamodule, module, started)] + [train_alone(member_config(cfg, s))
                                                                 for s in seeds[1:]]
    return train_members(cfg, datamodule, module, seeds, started)


def check_built(cfg: DictConfig, datamodule: AkitDataModule, module: VelocityModule) -> None:
    """What only the built module tells, checked before the MLflow run opens: each callback monitors a metric
    the validation logs, and ckpt_path is a checkpoint of this model and optimizer."""
    check_monitors(cfg, validation_metrics(module, datamodule))
    if cfg.ckpt_path is not None:
        check_resumes(Path(cfg.ckpt_path), module)


def validation_metrics(module: VelocityModule, datamodule: AkitDataModule) -> set[str]:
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


def fit(trainer: L.Trainer, module: VelocityModule, datamodule: AkitDataModule, ckpt_path: str | None = None) -> None:
    """trainer.fit on the data module's training and validation batches. The data module follows the trainer's
    epoch (its training noise and order), and the module's checkpoints hold the data module's input state."""
    datamodule.trainer, module.datamodule = trainer, datamodule
    trainer.fit(module, train_dataloaders=datamodule.train_dataloader(), val_dataloaders=datamodule.val_dataloader(),
                ckpt_path=ckpt_path)


def train_alone(cfg: DictConfig) -> dict[str, float]:
    """One seed's run from scratch, as a job of its own would train it."""
    started = time.time()
    seed_everything(cfg.seed)
    datamodule, module = build(cfg)
    return run_trained(cfg, datamodule, module, started)


def run_trained(cfg: DictConfig, datamodule: AkitDataModule, module: VelocityModule,
                started: float) -> dict[str, float]:
    """Fit on the training trajectories, keep the best validation epoch, test it once; log it all. `started`:
    when its job began (time.time()), the run's start in MLflow, so that its duration is the job's."""
    with open_run(cfg, True, started=started, resume=resume_point(cfg)) as record:
        record.log_inputs(datamodule)
        callbacks = build_callbacks(cfg)
        fit(run_trainer(cfg, record, callbacks.values()), module, datamodule, cfg.ckpt_path)
        checkpoint = callbacks["best"].best_model_path or None
        if checkpoint:  # the kept epoch's weights, kept score and epoch
            module.load_state_dict(load_checkpoint(Path(checkpoint), "callbacks.best")["state_dict"])
        return test_and_log(cfg, module.estimator, datamodule, record, checkpoint, int(module.best_epoch),
                            float(module.val_vrmse_best.min_value))


def run_trainer(cfg: DictConfig, record: RunRecord, callbacks) -> L.Trainer:
    """The Lightning Trainer of one run: conf/trainer, the run's loggers and callbacks."""
    return instantiate(cfg.trainer, logger=[TrainerLogger(record.logger), *build_loggers(cfg)],
                       callbacks=[*callbacks, MetricsStored(record.logger), StopAtBatchEnd()],
                       enable_progress_bar=show_progress(cfg))


def member_modules(cfg: DictConfig, first: VelocityModule, seeds: list[int]) -> tuple[list[DictConfig], list]:
    """The configs and VelocityModules of `seeds`, each initialized as that seed's run alone; `first` is seeds[0]'s."""
    configs, modules = [cfg], [first]
    for seed in seeds[1:]:
        configs.append(member_config(cfg, seed))
        seed_everything(seed)  # the initialization of that seed's run alone
        modules.append(build_module(configs[-1], build_estimator(configs[-1])))
        modules[-1].estimator.load_fitted(first.estimator.fitted_state())  # what the job tuned on validation
    return configs, modules


def train_members(cfg: DictConfig, datamodule: AkitDataModule, first: VelocityModule, seeds: list[int],
                  started: float) -> list[dict[str, float]]:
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
            scores.append(test_and_log(member, module.estimator, datamodule, record, checkpoint,
                                       int(module.best_epoch), float(module.val_vrmse_best.min_value)))
            runs.append(record.run_id)
    log.info("Their seed ensemble: python -m dvl_deeponet.predict run_id=%s tracking_uri=%s input=<trajectory "
             "folder> output=<csv>", ",".join(runs), tracking_uri(cfg))
    return scores


def show_progress(cfg: DictConfig) -> bool:
    """trainer.enable_progress_bar, or by default a (rich) bar only when the output is a terminal."""
    shown = cfg.trainer.get("enable_progress_bar")
    return sys.stdout.isatty() if shown is None else bool(shown)
