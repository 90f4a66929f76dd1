"""A run's MLflow record: opened named, described and tagged, ended FINISHED, KILLED or FAILED (what to do next
said), whatever ends it."""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NOTE
from omegaconf import DictConfig, OmegaConf

from ..cli import signals
from ..config import runspec
from . import store, ui
from .logger import RunLogger
from .store import git_commit, prepare_store, tracking_uri
from .sweep import sweep_id, sweep_parent

log = logging.getLogger(__name__)


MAX_NAME = 120


def run_name(cfg: DictConfig, client: MlflowClient, experiment_id: str) -> str:
    """The run spec's name (runspec.name_parts of the command's overrides), cut to MAX_NAME; -r2, -r3 on a rerun."""
    overrides = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    name = "-".join(runspec.name_parts(cfg, list(overrides)))[:MAX_NAME]
    taken = {r.info.run_name for r in client.search_runs(
        [experiment_id], filter_string=f"attributes.run_name LIKE '{name.replace(chr(39), '_')}%'", max_results=5000)}
    return next(n for n in (name, *(f"{name}-r{i}" for i in range(2, len(taken) + 3))) if n not in taken)


def run_tags(cfg: DictConfig, trained: bool) -> dict[str, str]:
    """The run spec's tags (runspec.tags), the checkpoint resumed from, and where and from what code the run ran."""
    extra = {"resumed_from": str(Path(cfg.ckpt_path).resolve())} if cfg.get("ckpt_path") else {}
    return runspec.tags(cfg, trained) | extra | {
        "sweep_id": sweep_id(),
        MLFLOW_GIT_COMMIT: git_commit(),
        **store.process_tags(),  # a run left RUNNING by a dead process is recognised by them
    }


@contextmanager
def open_run(cfg: DictConfig, trained: bool, members: list[int] | None = None,
             started: float | None = None, resume: Path | None = None) -> Iterator[RunLogger]:
    """Start the MLflow run of `cfg` (FINISHED on success, KILLED when a stop signal ends it, FAILED on any other
    error) and yield its logger; the tracking server was probed by the caller (train.check_run), before any data
    was read. Runs of this host left RUNNING by a dead process are marked KILLED first. `trained`: whether it trains
    its estimator (train.trains). `members`: the seeds it
    was trained with as one vectorized model (tag `members`, in the description). `started` (time.time()): the run's
    start, when its job began (default: now), so that MLflow's duration is the job's and not only its logging. A
    fault of the store (a server gone, a locked or full SQLite file) ends in store.StoreError, one line."""
    uri = tracking_uri(cfg)
    with store.faults(uri):
        mlflow.set_tracking_uri(uri)
        experiment_id = prepare_store(uri, cfg.logger.mlflow.experiment_name, ui.training_tags())
        client = MlflowClient(uri)
        store.end_dead_runs(client)
        tags, note = run_tags(cfg, trained), runspec.description(cfg)
        if members:
            tags["members"] = ",".join(map(str, members))
            note += f"; trained as one vectorized model with seeds {members[0]}-{members[-1]} (members={len(members)})"
        parent = sweep_parent(client, experiment_id, sweep_id())
        tags |= {MLFLOW_RUN_NOTE: note, **({MLFLOW_PARENT_RUN_ID: parent} if parent else {})}
        run = store.start_run(experiment_id, started or time.time(), run_name(cfg, client, experiment_id), tags)
        try:
            logger = instantiate(cfg.logger.mlflow, tracking_uri=uri, run_id=run.info.run_id,  # conf/logger/mlflow
                                 run_name=run.info.run_name)
            logger.log_hyperparams(ui.compare_params(cfg) | OmegaConf.to_container(cfg, resolve=True))
            mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")
            try:
                yield logger  # ending the run (FINISHED, KILLED or FAILED) first writes every queued metric
            finally:
                logger.write_unwritten()
            mlflow.end_run("FINISHED")  # inside the try: a stop signal while it writes ends the run KILLED
        except BaseException:
            end_broken(client, run.info.run_id, resume)
            raise


def end_broken(client: MlflowClient, run_id: str, resume: Path | None = None) -> None:
    """End the active run an exception broke off: KILLED after a stop signal, else FAILED. One short try (a store
    that failed may fail again): a run it cannot end stays RUNNING until the next run marks it (end_dead_runs).
    `resume`: the checkpoint a stopped training resumes from (resume_point), None for a run that trains nothing."""
    with store.ending():
        try:
            if signals.received():
                end_stopped(client, run_id, resume)
            else:
                mlflow.end_run("FAILED")
        except Exception as failed:  # MLflow took the run off its active stack before its call failed
            log.warning("MLflow run %s could not be ended (%s); the next run on this host marks it KILLED",
                        run_id, store.reason(failed))


def resume_advice(resume: Path | None) -> str:
    """How to go on after a stop: resume from `resume` if it exists, else run again (only what exists is named)."""
    if resume is None:
        return "it trains nothing, so there is nothing to resume: run it again with the same overrides"
    if not resume.is_file():
        return (f"no checkpoint to resume from ({resume} was not written: no whole epoch yet, or the seeds trained "
                "as one model): run it again with the same overrides")
    return f"its last whole epoch is in {resume}: resume with the same overrides and ckpt_path={resume}"


def end_stopped(client: MlflowClient, run_id: str, resume: Path | None = None) -> None:
    """End the active run KILLED by the stop signal received, saying how to go on (resume_advice)."""
    name = signal.Signals(signals.received()).name
    log.info("Stopped by %s: MLflow run %s ends KILLED; %s", name, run_id, resume_advice(resume))
    with signals.bounded_ending(f"Ending MLflow run {run_id}"):
        try:
            client.set_tag(run_id, store.KILLED_REASON, name)
        finally:
            if mlflow.active_run() is None:  # stopped while MLflow ended it FINISHED: off its stack, not yet ended
                client.set_terminated(run_id, "KILLED")
            else:
                mlflow.end_run("KILLED")  # writes the queued metrics first
