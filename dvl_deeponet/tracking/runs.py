"""A run's MLflow record: opened named, described and tagged, ended FINISHED, KILLED or FAILED (what to do next
said), whatever ends it; while open, one object (RunRecord) through which the run logs its inputs, its epochs,
its tested result and its model."""

from __future__ import annotations

import logging
import signal
import textwrap
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import mlflow
import pandas as pd
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NOTE
from omegaconf import DictConfig, OmegaConf

from .. import compat
from ..cli import signals
from ..config import runspec
from ..scoring.drift import COLUMNS as DRIFT_COLUMNS
from ..scoring.metrics import NAMES as METRIC_NAMES
from . import store, ui
from .artifacts import log_fitted, log_inputs, log_test_artifacts, log_trajectories
from .logger import RunLogger
from .store import git_commit, prepare_store, tracking_uri
from .sweep import sweep_id, sweep_parent
from .versions import SCHEMA_TAG, SCHEMA_VERSION

if TYPE_CHECKING:
    import torch
    from mlflow.entities import Run

    from ..models.base import Tuned

log = logging.getLogger(__name__)


MAX_NAME = 120


def name_parts(cfg: DictConfig) -> list[str]:
    """The run spec's name parts (runspec.name_parts) of the command's overrides."""
    overrides = HydraConfig.get().overrides.task if HydraConfig.initialized() else []
    return runspec.name_parts(cfg, list(overrides))


def run_name(parts: list[str], client: MlflowClient, experiment_id: str) -> str:
    """The run spec's name (its name_parts joined), cut to MAX_NAME; -r2, -r3 on a rerun."""
    name = "-".join(parts)[:MAX_NAME]
    taken = {r.info.run_name for r in client.search_runs(
        [experiment_id], filter_string=f"attributes.run_name LIKE '{name.replace(chr(39), '_')}%'", max_results=5000)}
    return next(n for n in (name, *(f"{name}-r{i}" for i in range(2, len(taken) + 3))) if n not in taken)


def logged_config(cfg: DictConfig) -> dict:
    """The config as the run's params: resolved, without `seeds` where the run is not one of several (a single
    run's `seeds: 5` would say it has siblings)."""
    config = OmegaConf.to_container(cfg, resolve=True)
    if cfg.study == "single" and cfg.members == 1:
        config.pop("seeds", None)
    return config


def run_tags(cfg: DictConfig, trained: bool) -> dict[str, str]:
    """The run spec's tags (runspec.tags), the checkpoint resumed from, the schema version, and where and from what
    code the run ran."""
    extra = {"resumed_from": str(Path(cfg.ckpt_path).resolve())} if cfg.get("ckpt_path") else {}
    return runspec.tags(cfg, trained) | extra | {
        SCHEMA_TAG: SCHEMA_VERSION,  # what tracking.versions upgrades a run logged before it from
        "sweep_id": sweep_id(),
        MLFLOW_GIT_COMMIT: git_commit(),
        **store.process_tags(),  # a run left RUNNING by a dead process is recognised by them
    }


@contextmanager
def open_run(cfg: DictConfig, trained: bool, members: list[int] | None = None,
             started: float | None = None, resume: Path | None = None) -> Iterator[RunRecord]:
    """Start the MLflow run of `cfg` (FINISHED on success, KILLED when a stop signal ends it, FAILED on any other
    error) and yield its RunRecord; the tracking server was probed by the caller (job.check_run), before any data
    was read. Runs of this host left RUNNING by a dead process are marked KILLED first. A fault of the store (a
    server gone, a locked or full SQLite file) ends in store.StoreError, one line.

    Args:
        cfg: the run's config (logged as its params and config.yaml).
        trained: whether it trains its estimator (job.trains).
        members: the seeds it was trained with as one vectorized model (tag `members`, in the description).
        started: the run's start (time.time()), when its job began (default: now), so that MLflow's duration is the
            job's and not only its logging; time/run_s is measured from it.
        resume: the checkpoint a stopped training resumes from (job.resume_point), named when a stop ends the run.

    Returns:
        (yields) the run's RunRecord, the one way the run logs while it is open.
    """
    started = started or time.time()
    opening = time.perf_counter()
    uri = tracking_uri(cfg)
    with store.faults(uri):
        mlflow.set_tracking_uri(uri)
        store.warmed(uri)  # opened while the data loaded (store.warm_store), if it existed
        experiment_id = prepare_store(uri, cfg.logger.mlflow.experiment_name, ui.training_tags())
        client = MlflowClient(uri)
        store.end_dead_runs(client)
        tags, note = run_tags(cfg, trained), runspec.description(cfg)
        if members:
            tags["members"] = ",".join(map(str, members))
            note += f"; trained as one vectorized model with seeds {members[0]}-{members[-1]} (members={len(members)})"
        parent = sweep_parent(client, experiment_id, sweep_id())
        tags |= {MLFLOW_RUN_NOTE: note, **({MLFLOW_PARENT_RUN_ID: parent} if parent else {})}
        parts = name_parts(cfg)
        run = store.start_run(experiment_id, started, run_name(parts, client, experiment_id), tags)
        try:
            logger = instantiate(cfg.logger.mlflow, tracking_uri=uri, run_id=run.info.run_id,  # conf/logger/mlflow
                                 run_name=run.info.run_name)
            logger.log_hyperparams(ui.compare_params(cfg, parts) | logged_config(cfg))
            mlflow.log_text(OmegaConf.to_yaml(cfg, resolve=True), "config.yaml")
            log.info("store: MLflow run %s in %s (%.1f s)", run.info.run_name, uri, time.perf_counter() - opening)
            try:  # ending the run (FINISHED, KILLED or FAILED) first writes every queued metric
                yield RunRecord(cfg, logger, run, trained, started, uri)
            finally:
                logger.write_unwritten()
            compat.end_async_logging_now(uri, run.info.run_id)  # MLflow's own stop waits up to 1 s for its thread
            mlflow.end_run("FINISHED")  # inside the try: a stop signal while it writes ends the run KILLED
        except BaseException:
            end_broken(client, run.info.run_id, resume)
            raise


@dataclass
class RunResult:
    """What testing a run's kept estimator gave (job.evaluate), logged by RunRecord.log_result in one place.

    Args:
        scores: test, per-test-trajectory and drift scores, the kept validation score (the tuned one where a
            choice was tuned after training, beside val/vrmse_network) and best_epoch: what the run returns.
        predictions: the test predictions table (test_predictions.csv).
        validation: the kept estimator's validation predictions (val_predictions.csv).
        kept_epoch: the epoch of the kept checkpoint (0 for an estimator scored as built).
        checkpoint: the kept checkpoint's path (None: nothing to keep, a model-based estimator without fitted state).
        fitted: the kept estimator's fitted state (Estimator.fitted_state), its scalars logged as params fitted/*.
        tuned: what was chosen after training (build.tune_trained), None if nothing was; its tags are the run's.
        draws: the drift score's redraws of the validation and test noise (None with data.drift_draws=0).
        navigation: their per-trajectory drift table (None with data.drift_draws=0).
    """

    scores: dict[str, float]
    predictions: pd.DataFrame
    validation: pd.DataFrame
    kept_epoch: int
    checkpoint: str | None
    fitted: dict[str, torch.Tensor]
    tuned: Tuned | None = None
    draws: pd.DataFrame | None = None
    navigation: pd.DataFrame | None = None


class LoggableModel(Protocol):
    """A run's model as the record logs it (mlflow_model.RunModel): logged at a step, its model id returned."""

    def log(self, step: int, name: str, description: str) -> str | None:
        """Log the model in the active run as `name` with `description`, linking the run's metrics of `step` to
        it; its model id (None: not logged, a tag of the run says why)."""


class RunRecord:
    """The MLflow record of one open run (open_run yields it): what its Trainer logs through (`logger`), and the one
    way the run logs its inputs, the epochs it trained elsewhere (members), its tested result and its model.

    Args:
        cfg: the run's config.
        logger: the run's logger (every metric passes through it, checked; training.record.TrainerLogger is it for
            a Trainer).
        run: the active MLflow run.
        trained: whether the run trains its estimator (its summary names the kept epoch).
        started: the run's start (time.time()), from which time/run_s is measured.
        uri: the tracking store's URI.
    """

    def __init__(self, cfg: DictConfig, logger: RunLogger, run: Run, trained: bool, started: float, uri: str):
        self.cfg, self.logger, self.run, self.trained, self.started, self.uri = cfg, logger, run, trained, started, uri

    @property
    def run_id(self) -> str:
        """The MLflow run's id."""
        return self.run.info.run_id

    @property
    def summary_step(self) -> int:
        """The step after the last epoch: the kept value of what every validation epoch logs (val/vrmse_best) goes
        there, so that the value MLflow shows of it, its latest, is the kept one."""
        return max(int(self.cfg.trainer.max_epochs), 1)

    def log_inputs(self, datamodule) -> None:
        """The data each subset read, as MLflow datasets (artifacts.log_inputs); the model's metrics name them."""
        log_inputs(datamodule, self.cfg, self.logger)

    def log_epochs(self, history: list[dict[str, float]]) -> None:
        """The metrics of epochs trained outside the run's Trainer (members.MemberStack), one dict an epoch."""
        for epoch, row in enumerate(history):
            self.logger.log_metrics(row, step=epoch)

    def log_model(self, model: LoggableModel | None, result: RunResult) -> str | None:
        """Log `model` at the kept epoch (MLflow links that epoch's metrics to it), named after the run and
        described by model_description.

        Returns:
            its model id; None when no model is logged.
        """
        if model is None:
            return None
        return model.log(result.kept_epoch, ui.model_name(self.run.info.run_name), model_description(self.cfg, result))

    def log_result(self, result: RunResult, model: LoggableModel | None) -> None:
        """Log what testing gave and the model, in the order the store and UI show them: the tuned choice's tags, the
        fitted params, the predictions, draws, figures and checkpoint, the model, the per-trajectory table, the kept
        scores linked to the model (val/vrmse_best first), the kept epoch if no validation logged it, the run's
        duration last; then the run's summary on the console.

        Args:
            result: what job.evaluate returned.
            model: the run's model (mlflow_model.RunModel), logged after the artifacts, before the kept scores.
        """
        if result.tuned is not None:
            mlflow.set_tags(result.tuned.tags)
        log_fitted(result.fitted)
        log_test_artifacts(result.predictions, result.validation, result.checkpoint, result.draws, result.navigation)
        model_id = self.log_model(model, result)
        trajectories = log_trajectories(result.scores)  # the per-trajectory scores: a table of the run, not metrics
        kept = {k: v for k, v in result.scores.items() if "/" in k and k not in trajectories}
        # Each score once: the test and drift scores at the kept epoch, linked to the model logged there (which MLflow
        # links that epoch's own metrics to); the kept value of a running one that every validation epoch logs
        # (val/vrmse_best) at the summary step, the last, so that the value MLflow shows of it is the kept one.
        running = {k: v for k, v in kept.items() if k in self.logger.logged}
        self.logger.log_kept({k: v for k, v in kept.items() if k not in running}, result.kept_epoch, model_id)
        self.logger.log_metrics(running, self.summary_step)
        # The kept epoch is logged by every validation epoch; a run that validated none (resumed from the last.ckpt
        # of its final epoch: nothing left to train) logs it here, so that it holds every summary metric a run that
        # trained does. Not one of the model's scores (log_kept): the epoch it was kept at.
        if "val/best_epoch" not in self.logger.logged:
            self.logger.log_metrics({"val/best_epoch": float(result.kept_epoch)}, self.summary_step)
        self.logger.log_metrics({"time/run_s": time.time() - self.started})  # last: the run's duration to its end
        log_summary(result.scores, self.uri, self.run, self.trained, model_id)


def model_description(cfg: DictConfig, result: RunResult) -> str:
    """What the UI shows of a run's model: estimator, scenario, split, kept epoch, and its validation and test
    scores (VRMSE; the drift's ratio to least squares where the drift score was drawn)."""
    scores = result.scores
    drift = (f", final drift {scores['test/nav/drift_ratio']:.2f} × least squares'"
             if "test/nav/drift_ratio" in scores else "")
    return (f"{cfg.model.name} (scenario {cfg.variant.name}, split {cfg.split.name}), kept epoch {result.kept_epoch}:"
            f" validation VRMSE {scores['val/vrmse_best']:.4f} m/s; test VRMSE {scores['test/vrmse']:.4f} m/s{drift}"
            f" on trajectories {', '.join(map(str, cfg.split.test))}")


# The run's summary: each column of its two tables in words, the velocity error first.
LEGEND = {
    "vrmse": "root-mean-square of the velocity error vector, m/s (eq. 47)",
    "vmae": "mean length of the velocity error vector, m/s (eq. 46)",
    "rmse_x": "root-mean-square error of the x velocity, m/s (and y, z beside it)",
    "r2": "coefficient of determination, mean over the axes",
    "vaf": "variance accounted for, %, mean over the axes",
    "drift_final_m": "horizontal position error at the end, dead-reckoning with these velocities, m",
    "drift_max_m": "its largest value along the trajectory, m",
    "distance_m": "distance travelled, m",
    "drift_pct": "final drift, % of the distance travelled",
    "×LS": "final drift as a multiple of least squares' on the same noise draws (1: as LS; below 1: less drift)",
    "rows": "T<i>: a test trajectory; all: every test epoch (drift: the mean final, the largest max); all, K draws: "
            "means over the data.drift_draws redraws of the test noise",
}
# The third table's, where the estimator reports a covariance (scoring.uncertainty)
UNCERTAINTY_LEGEND = {
    "nll": "Gaussian negative log-likelihood of the true velocity under the estimate and its covariance, nats",
    "coverage_68": "% of epochs inside the 68.3 % ellipsoid (95: the 95.4 % one); calibrated: 68.3 and 95.4",
    "sharpness": "mean predicted standard deviation, sqrt(trace P / 3), m/s",
    "consistency": "% of (trajectory, draw) pairs whose final drift lies inside the predicted 95 % position ellipse",
}
UNCERTAINTY_COLUMNS = ["nll", "coverage_68", "coverage_95", "sharpness", "consistency"]
WIDTH = 120  # the longest line of the summary's tables and legend


def summary_tables(scores: dict[str, float]) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The test scores overall and per trajectory (RunResult.scores) as three tables: velocity error, drift, and
    uncertainty (empty without a covariance). Overall there is no one distance (drift_pct is sum of finals / sum of
    distances): NaN, shown '-'."""
    rows = {}
    for key, value in scores.items():
        if key.startswith("test/"):
            scope, _, name = key.removeprefix("test/").rpartition("/")
            rows.setdefault({"": "all", "nav": "all, K draws"}.get(scope, scope), {})[name] = value
    table = pd.DataFrame(rows).T.rename(columns={"drift_ratio": "×LS"})
    uncertainty = table.reindex(columns=UNCERTAINTY_COLUMNS).dropna(how="all")
    return (table.reindex(columns=list(METRIC_NAMES)).dropna(how="all"),
            table.reindex(columns=[*DRIFT_COLUMNS, "×LS"]).dropna(how="all"), uncertainty)


def log_summary(scores: dict[str, float], uri: str, run: Run, trained: bool, model_id: str | None = None) -> None:
    """The test metrics overall and per trajectory, each column in words (tables and legend within WIDTH), the kept
    epoch's validation score, where the run was logged and its model.

    Args:
        scores: the run's scores (RunResult.scores).
        uri: the tracking store's URI.
        run: the MLflow run they were logged in.
        trained: whether the run trained its estimator (else it has no kept epoch).
        model_id: its logged model (None: none).
    """
    velocity, drift, uncertainty = summary_tables(scores)
    # every column is in the tables (reindexed), '-' where a score is missing: each gets its line
    words = LEGEND | (UNCERTAINTY_LEGEND if not uncertainty.empty else {})
    legend = "\n".join(textwrap.fill(text, WIDTH, initial_indent=f"  {name:<14}", subsequent_indent=" " * 16)
                       for name, text in words.items())
    tables = "\n\n".join(frame.to_string(float_format=lambda x: f"{x:.4f}", na_rep="-")
                         for frame in (velocity, drift, uncertainty) if not frame.empty)
    # An estimator scored as built (model-based, or trainer.max_epochs=0) has no kept epoch.
    kept = f"of the kept epoch {scores['best_epoch']}" if trained else "(nothing trained: the estimator as built)"
    what = "velocity error, position drift, then uncertainty" if not uncertainty.empty else \
        "velocity error, then position drift"
    log.info("\nTest scores %s: %s\n%s\n%s\n\n"
             "Validation VRMSE %s: %.4f m/s\nMLflow run %s (%s) in %s\n  its page: %s%s",
             kept, what, tables, legend, kept, scores["val/vrmse_best"], run.info.run_id, run.info.run_name, uri,
             ui.run_url(uri, run.info.experiment_id, run.info.run_id),
             f"\n  its model: models:/{model_id}" if model_id else "")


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
