"""A multirun's parent run: started with the sweep, its jobs its child runs, ended with a table of their times."""

from __future__ import annotations

import atexit
import logging
import signal
from datetime import datetime
from typing import TYPE_CHECKING

from hydra.core.hydra_config import HydraConfig
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig

from ..cli import signals
from ..cli.edge import refusing
from ..config.files import check_tracking_uri

if TYPE_CHECKING:
    import pandas as pd
    from mlflow.tracking import MlflowClient

log = logging.getLogger(__name__)
# MLflow's tag mlflow.parentRunId (mlflow.utils.mlflow_tags): named here, since Hydra builds this callback for every
# command and MLflow takes a second to import; a single run, which has no parent, never imports it for this.
PARENT_TAG = "mlflow.parentRunId"


SWEEP_ROLE = "sweep"  # tag role=sweep marks the parent run of a multirun; its jobs are its child runs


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
    import pandas as pd

    runs = client.search_runs([experiment_id], max_results=50000,
                              filter_string=f"tags.`{PARENT_TAG}` = '{parent}'", order_by=["start_time"])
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
    one stopped by SIGTERM or SIGINT leaves it KILLED and exits with 128+signal (signals.Stopped).
    """

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        # The launcher's own process: a stop signal ends the sweep at once (joblib then kills its workers).
        from . import store
        from .store import tracking_uri

        store.configure_mlflow()
        self.handlers = signals.catch_stop_signals()
        try:
            with refusing(), store.faults(tracking_uri(config)):  # before any job: one line and exit 2
                self.start(config)
        except SystemExit:
            signals.restore_signals(self.handlers)
            raise

    def start(self, config: DictConfig) -> None:
        """Check the store, create it and the experiment, and open the sweep's parent run."""
        from mlflow.tracking import MlflowClient
        from mlflow.utils.mlflow_tags import MLFLOW_GIT_COMMIT, MLFLOW_RUN_NOTE

        from . import store, ui
        from .store import check_tracking_server, git_commit, prepare_store, tracking_uri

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
        from . import ui
        from .store import tracking_uri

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
        from . import store

        atexit.unregister(self.end)
        signals.restore_signals(self.handlers)
        if status is None:
            store.end_dead_runs(self.client)
            signum = signals.received()
            if signum:
                self.client.set_tag(self.parent, store.KILLED_REASON, signal.Signals(signum).name)
            status = "KILLED" if signum else "FAILED"
        self.client.set_terminated(self.parent, status)
