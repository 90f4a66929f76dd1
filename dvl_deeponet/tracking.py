"""MLflow bookkeeping: a run per training (named, described, tagged, its data and artifacts), a parent per sweep."""

from __future__ import annotations

import atexit
import logging
import re
import signal
import tempfile
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path

import mlflow
import pandas as pd
from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from hydra.utils import instantiate
from lightning.pytorch.callbacks import Callback as LightningCallback
from lightning.pytorch.loggers import MLFlowLogger
from mlflow.data.dataset_source_registry import resolve_dataset_source
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Metric
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.utils.async_logging.run_operations import RunOperations
from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NOTE
from omegaconf import DictConfig, OmegaConf

from . import lifecycle, runspec, store, ui
from .checks import check_metrics, check_tracking_uri
from .drift import COLUMNS as DRIFT_COLUMNS
from .entry import refusing
from .metrics import NAMES as METRIC_NAMES
from .models.base import Estimator, Tuned
from .plots import plt, vae_over_time  # plots selects the Agg backend before pyplot loads
from .store import check_tracking_server, git_commit, prepare_store, tracking_uri

log = logging.getLogger(__name__)
SWEEP_ROLE = "sweep"  # tag role=sweep marks the parent run of a multirun; its jobs are its child runs
MAX_NAME = 120


# ---------------------------------------------------------------- sweeps: one parent run, the jobs as children


def sweep_id() -> str:
    """The multirun a run belongs to (its sweep folder, shared by every job), or '' for a single run."""
    if HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN:
        return str(HydraConfig.get().sweep.dir)
    return ""


def sweep_parent(client: MlflowClient, experiment_id: str, sweep: str) -> str | None:
    """The run id of the parent run of sweep `sweep` (created by SweepRun), if there is one."""
    if not sweep:
        return None
    found = client.search_runs([experiment_id], max_results=1, filter_string=(
        f"tags.role = '{SWEEP_ROLE}' and tags.sweep_id = '{sweep}'"))
    return found[0].info.run_id if found else None


def job_table(client: MlflowClient, experiment_id: str, parent: str) -> pd.DataFrame:
    """One row per job of a sweep (its child runs): name, status, validation best, test VRMSE, duration."""
    runs = client.search_runs([experiment_id], max_results=50000,
                              filter_string=f"tags.`{MLFLOW_PARENT_RUN_ID}` = '{parent}'", order_by=["start_time"])
    return pd.DataFrame([{"run": r.info.run_name, "status": r.info.status,
                          "val_vrmse_best": r.data.metrics.get("val/vrmse_best"),
                          "test_vrmse": r.data.metrics.get("test/vrmse"),
                          "time_s": duration_s(r.info)} for r in runs])


def duration_s(info) -> float | None:
    """A run's duration as MLflow shows it (end minus start), in seconds; None while it runs."""
    return (info.end_time - info.start_time) / 1000 if info.end_time else None


class SweepRun(Callback):
    """Hydra callback: a multirun is one MLflow parent run (tag role=sweep) whose child runs are its jobs.

    It also creates the store and experiment once, before parallel jobs race to create them, and it
    ends with one table of the jobs. A multirun that dies leaves its parent FAILED (atexit), not RUNNING;
    one stopped by SIGTERM or SIGINT leaves it KILLED and exits with 128+signal (lifecycle.Stopped).
    """

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        # The launcher's own process: a stop signal ends the sweep at once (joblib then kills its workers).
        store.configure_mlflow()
        self.handlers = lifecycle.catch_stop_signals()
        try:
            with refusing(), store.faults(tracking_uri(config)):  # before any job: one line and exit 2
                self.start(config)
        except SystemExit:
            lifecycle.restore_signals(self.handlers)
            raise

    def start(self, config: DictConfig) -> None:
        """Check the store, create it and the experiment, and open the sweep's parent run."""
        uri = tracking_uri(config)
        check_tracking_uri(config.logger.mlflow.tracking_uri)  # as every job does: no store folder created silently
        check_tracking_server(uri)  # once for the sweep: a server that does not answer fails before any job
        # First the store, under its lock: an MlflowClient creates a missing SQLite store at once, and two sweeps
        # starting on one new store (make reproduce runs two studies at a time) would race to create it.
        self.experiment_id = prepare_store(uri, config.logger.mlflow.experiment_name, ui.training_tags())
        self.client = MlflowClient(uri)
        store.end_dead_runs(self.client)
        what = config.get("search") or (config.study if config.study != "single" else "multirun")
        sweep = str(config.hydra.sweep.dir)  # what every job reads as its HydraConfig sweep.dir
        run = self.client.create_run(self.experiment_id, run_name=f"{what}-{datetime.now():%Y%m%d-%H%M%S}", tags={
            "role": SWEEP_ROLE, "study": str(config.study), "sweep_id": sweep, MLFLOW_GIT_COMMIT: git_commit(),
            **({"search": str(config.search)} if config.get("search") else {}), **store.process_tags(),
            MLFLOW_RUN_NOTE: f"Hydra multirun of {what}; its jobs are the child runs (sweep folder {sweep})."})
        self.parent = run.info.run_id
        atexit.register(self.end, None)  # undone by a normal end; a crashed sweep must not look RUNNING

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        table = job_table(self.client, self.experiment_id, self.parent)
        if not table.empty:
            log.info("\nJobs of this multirun (MLflow parent run %s):\n%s\n%s", self.parent,
                     table.to_string(index=False, float_format=lambda x: f"{x:.4f}", na_rep="-"),
                     ui.ui_hint(tracking_uri(config), self.experiment_id))  # not in the jobs' summaries (run.task)
            self.client.log_text(self.parent, table.to_csv(index=False), "jobs.csv")
            if table["val_vrmse_best"].notna().any():
                self.client.log_metric(self.parent, "val/vrmse_best", float(table["val_vrmse_best"].min()))
        failed = table.empty or (table["status"] != "FINISHED").any()
        self.end("FAILED" if failed else "FINISHED")

    def end(self, status: str | None) -> None:
        """Set the parent's final status once; None: the multirun broke off (KILLED after a stop signal, else
        FAILED), and the runs of the jobs it took down with it (joblib kills its workers) end KILLED too."""
        atexit.unregister(self.end)
        lifecycle.restore_signals(self.handlers)
        if status is None:
            store.end_dead_runs(self.client)
            signum = lifecycle.received()
            if signum:
                self.client.set_tag(self.parent, store.KILLED_REASON, signal.Signals(signum).name)
            status = "KILLED" if signum else "FAILED"
        self.client.set_terminated(self.parent, status)


# ---------------------------------------------------------------- one run


class RunLogger(MLFlowLogger):
    """Lightning's MLflow logger, writing asynchronously, for a run that `open_run` owns and ends.

    MLflow's asynchronous logging holds nothing back: each batch of metrics goes to a writer thread at once
    and is in the store some 10-40 ms later (unless MLFLOW_ASYNC_LOGGING_BUFFERING_SECONDS is set). What it
    does not do is report when: `wait_for_writes` waits for the batches logged so far, at the cost of
    their write time, where a flush (mlflow.flush_async_logging) waits up to a second more for its thread.

    The metrics of one epoch (its validation, then its training) are one write: the writer thread's
    SQLAlchemy work (~5 ms of Python a write, plus ~0.3 ms a metric) holds the GIL the training needs.
    """

    def __init__(self, tracking_uri: str, **kwargs):
        super().__init__(tracking_uri=tracking_uri, **kwargs, synchronous=False)
        self.writes = PendingWrites(tracking_uri)  # the client every write goes through, keeping their handles
        self.unwritten_step: int | None = None  # the step (epoch) of the metrics not yet written
        self.unwritten: dict[str, float] = {}
        self.datasets: dict[str, MetaDataset] = {}  # subset (train, val, test) -> its MLflow dataset (log_inputs)
        self.logged: set[str] = set()  # every metric key logged so far (train.test_and_log logs what a run lacks)

    def write_unwritten(self) -> None:
        """Queue the metrics held back for their step's write."""
        if self.unwritten:
            metrics, self.unwritten = ui.compared_first(self.unwritten), {}
            super().log_metrics(metrics, self.unwritten_step)

    def wait_for_writes(self) -> None:
        """Return once every metric and parameter logged so far is in the store (raise if a write failed)."""
        self.write_unwritten()
        self.writes.wait()

    @property
    def experiment(self) -> PendingWrites:
        """What Lightning writes metrics and parameters with: `writes`, once its own property found the run."""
        _ = super().experiment
        return self.writes

    def callbacks(self) -> list[LightningCallback]:
        """What every trainer of the run needs for its record to hold: the metrics of an epoch in the store
        before the next epoch's checkpoints, and a stop signal taken at the end of a batch."""
        return [MetricsStored(self), lifecycle.StopAtBatchEnd()]

    def log_metrics(self, metrics, step: int | None = None) -> None:
        """Every metric of a run passes here: a non-finite or absurd one fails the run (checks.check_metrics)."""
        check_metrics(metrics, step)
        self.logged.update(metrics)
        if step != self.unwritten_step:
            self.write_unwritten()
            self.unwritten_step = step
        self.unwritten.update(metrics)
        if step is None:  # not an epoch's: the run's own numbers (drift, time), written at once
            self.write_unwritten()

    def log_kept(self, metrics: dict[str, float], step: int, model_id: str | None) -> None:
        """The kept estimator's scores, at `step`, and linked to its logged model `model_id` (if it has one) with the
        dataset each was computed on, its prefix's subset: MLflow 3 shows them on the model's page, and the
        datasets the model was selected and tested on among them ("Datasets used")."""
        check_metrics(metrics, step)
        self.logged.update(metrics)
        self.wait_for_writes()
        stamp = int(time.time() * 1000)
        dataset = {subset: (d.name, d.digest) for subset, d in self.datasets.items()}
        self.writes.log_batch(self.run_id, [
            Metric(key, value, stamp, step, model_id, *dataset.get(key.split("/", 1)[0], (None, None)))
            for key, value in ui.compared_first(metrics).items()])
        self.writes.wait()

    def finalize(self, status: str = "success") -> None:
        """Only the metrics held back are queued: fit, validate, test and predict each finalize, but the run's
        status is set once, when open_run ends it (MLflow flushes the asynchronous metrics then; each flush
        waits up to a second)."""
        self.write_unwritten()


class PendingWrites(MlflowClient):
    """An MlflowClient that keeps the handles of its asynchronous writes, to wait for them."""

    def __init__(self, uri: str):
        super().__init__(uri)
        self.pending: list[RunOperations] = []

    def log_batch(self, *args, **kwargs) -> RunOperations | None:
        operations = super().log_batch(*args, **kwargs)
        if operations is not None:  # None: a synchronous write, done already
            self.pending.append(operations)
        return operations

    def wait(self) -> None:
        """Wait for the writes queued so far (MLflow raises if one failed)."""
        pending, self.pending = self.pending, []
        for operations in pending:
            operations.wait()


class MetricsStored(LightningCallback):
    """At every validation start, wait for the metrics logged so far: a last.ckpt of epoch k means the store
    holds every metric of the epochs before k (those of epoch k follow within milliseconds). Free: they were
    queued as one write when the epoch's training began (3 ms per 100 epochs here; waiting at validation end
    for the metrics just logged would cost 10 ms an epoch). A write that failed fails the run rather than
    leave a gap."""

    def __init__(self, logger: RunLogger):
        self.logger = logger

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.logger.write_unwritten()  # the previous epoch's metrics, validation and training together

    def on_validation_start(self, trainer, pl_module) -> None:
        self.logger.wait_for_writes()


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
             started: float | None = None) -> Iterator[RunLogger]:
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
            end_broken(client, run.info.run_id, resume_point(cfg) if trained else None)
            raise


def resume_point(cfg: DictConfig) -> Path | None:
    """The checkpoint a stopped training resumes from: the file callbacks.last writes (last.ckpt in the run's
    checkpoints folder), whether or not it exists yet; None when the run has no such callback or fixed file name."""
    node = cfg.get("callbacks", {}).get("last")
    if node is None or "{" in str(node.get("filename") or "{"):
        return None
    from .build import checkpoint_dir  # a run that trains has it loaded

    try:
        folder = Path(node.dirpath) if node.get("dirpath") else checkpoint_dir(cfg)
    except ValueError:  # outside a Hydra job: no output folder
        return None
    return folder / f"{node.filename}.ckpt"


def end_broken(client: MlflowClient, run_id: str, resume: Path | None = None) -> None:
    """End the active run an exception broke off: KILLED after a stop signal, else FAILED. One short try (a store
    that failed may fail again): a run it cannot end stays RUNNING until the next run marks it (end_dead_runs).
    `resume`: the checkpoint a stopped training resumes from (resume_point), None for a run that trains nothing."""
    with store.ending():
        try:
            if lifecycle.received():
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
    name = signal.Signals(lifecycle.received()).name
    log.info("Stopped by %s: MLflow run %s ends KILLED; %s", name, run_id, resume_advice(resume))
    with lifecycle.bounded_ending(f"Ending MLflow run {run_id}"):
        try:
            client.set_tag(run_id, store.KILLED_REASON, name)
        finally:
            if mlflow.active_run() is None:  # stopped while MLflow ended it FINISHED: off its stack, not yet ended
                client.set_terminated(run_id, "KILLED")
            else:
                mlflow.end_run("KILLED")  # writes the queued metrics first


def log_inputs(datamodule, cfg: DictConfig, logger: RunLogger) -> None:
    """The data each subset read, as MLflow datasets: A-KIT release, split, trajectories, digest of the files;
    the logged model's metrics name them (RunLogger.log_kept)."""
    with warnings.catch_warnings():  # MLflow registers its local-folder source twice and warns it is ambiguous
        warnings.simplefilter("ignore", UserWarning)
        source = resolve_dataset_source(str(Path(datamodule.data_root).resolve()))
    for subset, context in (("train", "training"), ("val", "validation"), ("test", "test")):
        ids = datamodule.split[subset]
        releases = "+".join(sorted({datamodule.trajectories[i].release for i in ids}))
        dataset = MetaDataset(source, name=f"A-KIT-{releases}-{cfg.split.name}-{subset}",
                              digest=datamodule.digest(subset)[:16])  # MLflow keeps 36 characters at most
        log_input(dataset, context, {"trajectories": ",".join(map(str, ids))})
        logger.datasets[subset] = dataset


def log_input(dataset: MetaDataset, context: str, tags: dict[str, str], attempts: int = 5) -> None:
    """mlflow.log_input, tried again when a parallel job created the same dataset between MLflow's check and
    insert (a tracking server answers UNIQUE constraint failed); the next try finds it."""
    for attempt in range(attempts):
        try:
            return mlflow.log_input(dataset, context=context, tags=tags)
        except MlflowException as err:
            if "unique constraint" not in str(err).lower() or attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1))


def tuned_scores(tuned: Tuned, network: float) -> dict[str, float]:
    """What was chosen after training (build.tune_trained, e.g. the gate's k and guard quantile) scores on
    validation: the run's val/vrmse_best, beside the network's own, val/vrmse_network."""
    return {"val/vrmse_best": tuned.validation_vrmse, "val/vrmse_network": network}


def log_fitted(estimator: Estimator) -> None:
    """The fitted scalars (Estimator.fitted_state) as params fitted/<part.name>, e.g. fitted/q, once (NaN: none)."""
    mlflow.log_params({f"fitted/{key.replace('fitted_', '')}": float(value)
                       for key, value in estimator.fitted_state().items() if value.numel() == 1})


DRAWS_ARTIFACT = "drift_draws.csv.gz"
# The scores of each test trajectory, test/T<i>/<name>: one table of the run (a row a trajectory), not metric keys.
TRAJECTORY_KEY = re.compile(r"test/T(\d+)/(\w+)")
TRAJECTORY_TABLE = "test_trajectories.json"


def log_trajectories(scores: dict[str, float]) -> dict[str, float]:
    """The per-test-trajectory ones of `scores` (returned) as the run's table TRAJECTORY_TABLE: MLflow's log_table,
    which the run's Artifacts tab shows as a table and mlflow.load_table reads across runs (report.runs)."""
    found = {key: value for key, value in scores.items() if TRAJECTORY_KEY.fullmatch(key)}
    check_metrics(found, None)  # as every metric: a non-finite or absurd one fails the run
    rows: dict[int, dict[str, float]] = {}
    for key, value in found.items():
        traj, name = TRAJECTORY_KEY.fullmatch(key).groups()
        rows.setdefault(int(traj), {})[name] = value
    if rows:
        frame = pd.DataFrame.from_dict(rows, orient="index").sort_index()
        order = [*METRIC_NAMES, *DRIFT_COLUMNS]  # as the run's console table: velocity errors, then drift
        frame = frame[sorted(frame, key=lambda c: order.index(c) if c in order else len(order))]
        mlflow.log_table(frame.rename_axis("trajectory").reset_index(), TRAJECTORY_TABLE)
    return found


def log_test_artifacts(predictions: pd.DataFrame, validation: pd.DataFrame, best_checkpoint: str | None,
                       draws: pd.DataFrame | None = None, navigation: pd.DataFrame | None = None) -> None:
    """Test and validation predictions CSV, the drift score's draws and table (navigation.py), a VAE-over-time
    figure per test trajectory and the best checkpoint."""
    with tempfile.TemporaryDirectory() as tmp:
        for name, frame in (("test", predictions), ("val", validation)):
            frame.to_csv(Path(tmp) / f"{name}_predictions.csv", index=False)
        if draws is not None:  # what a seed ensemble's drift is computed from (report); gzip: ~10x smaller
            draws.to_csv(Path(tmp) / DRAWS_ARTIFACT, index=False, float_format="%.7g")
            navigation.to_csv(Path(tmp) / "navigation.csv", float_format="%.6g")
        mlflow.log_artifacts(tmp)
    for traj, rows in predictions.groupby("trajectory"):
        fig = vae_over_time(rows, f"Test trajectory {traj}: VAE over time ({mlflow.active_run().info.run_name})")
        mlflow.log_figure(fig, f"figures/vae_T{traj}.png")
        plt.close(fig)
    if best_checkpoint:
        mlflow.log_artifact(best_checkpoint, "checkpoints")
