"""The run's Lightning logger: every metric checked, an epoch's metrics written as one asynchronous batch, the kept
estimator's scores linked to its logged model."""

from __future__ import annotations

import logging
import time

from lightning.pytorch.callbacks import Callback as LightningCallback
from lightning.pytorch.loggers import MLFlowLogger
from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Metric
from mlflow.tracking import MlflowClient
from mlflow.utils.async_logging.run_operations import RunOperations

from ..config.checks import check_metrics
from . import ui

log = logging.getLogger(__name__)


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
        self.logged: set[str] = set()  # every metric key logged so far (RunRecord.log_result logs what a run lacks)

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
        before the next epoch's checkpoints."""
        return [MetricsStored(self)]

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
