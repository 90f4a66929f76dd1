"""The run's logger: every metric checked, an epoch's metrics written as one asynchronous batch, the kept estimator's
scores linked to its logged model. Plain MLflow: a run that fits nothing needs no Lightning (training.record puts it
behind Lightning's Logger interface for a Trainer)."""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, MutableMapping
from typing import Any

from mlflow.data.meta_dataset import MetaDataset
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient
from mlflow.utils.async_logging.run_operations import RunOperations

from ..config.checks import check_metrics
from . import ui

log = logging.getLogger(__name__)

MAX_PARAM = 250  # characters of a parameter value kept, as Lightning's MLFlowLogger keeps them
PARAM_BATCH = 100  # parameters per write: MLflow's limit


class RunLogger:
    """The metrics and parameters of a run that `open_run` owns and ends, written asynchronously.

    MLflow's asynchronous logging holds nothing back: each batch of metrics goes to a writer thread at once
    and is in the store some 10-40 ms later (unless MLFLOW_ASYNC_LOGGING_BUFFERING_SECONDS is set). What it
    does not do is report when: `wait_for_writes` waits for the batches logged so far, at the cost of
    their write time, where a flush (mlflow.flush_async_logging) waits up to a second more for its thread.

    The metrics of one epoch (its validation, then its training) are one write: the writer thread's
    SQLAlchemy work (~5 ms of Python a write, plus ~0.3 ms a metric) holds the GIL the training needs.

    Args:
        tracking_uri: the tracking store's URI.
        run_id: the open MLflow run every write goes to.
        experiment_name: its experiment's name (what a Trainer shows as the logger's name).
        run_name: its name.
    """

    def __init__(self, tracking_uri: str, run_id: str, experiment_name: str | None = None,
                 run_name: str | None = None):
        self.tracking_uri, self.run_id, self.experiment_name, self.run_name = (tracking_uri, run_id, experiment_name,
                                                                              run_name)
        self.writes = PendingWrites(tracking_uri)  # the client every write goes through, keeping their handles
        self.unwritten_step: int | None = None  # the step (epoch) of the metrics not yet written
        self.unwritten: dict[str, float] = {}
        self.datasets: dict[str, MetaDataset] = {}  # subset (train, val, test) -> its MLflow dataset (log_inputs)
        self.logged: set[str] = set()  # every metric key logged so far (RunRecord.log_result logs what a run lacks)

    def log_hyperparams(self, params: Mapping[str, Any]) -> None:
        """The run's parameters, nested keys joined by "/" (flat_params), each value cut to MAX_PARAM characters."""
        batch = [Param(key, str(value)[:MAX_PARAM]) for key, value in flat_params(params).items()]
        for start in range(0, len(batch), PARAM_BATCH):
            self.writes.log_batch(self.run_id, params=batch[start:start + PARAM_BATCH], synchronous=False)

    def write_unwritten(self) -> None:
        """Queue the metrics held back for their step's write."""
        if self.unwritten:
            metrics, self.unwritten = ui.compared_first(self.unwritten), {}
            stamp = int(time.time() * 1000)
            self.writes.log_batch(self.run_id, [Metric(key, value, stamp, self.unwritten_step or 0)
                                                for key, value in metrics.items()], synchronous=False)

    def wait_for_writes(self) -> None:
        """Return once every metric and parameter logged so far is in the store (raise if a write failed)."""
        self.write_unwritten()
        self.writes.wait()

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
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


def flat_params(params: Mapping[str, Any], parent: str = "") -> dict[str, Any]:
    """Nested parameters as one level, their keys joined by "/" (as Lightning's loggers flatten them: a list of
    mappings by index, any other value as it is), e.g. {"data": {"window": 2}} -> {"data/window": 2}."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{parent}/{key}" if parent else str(key)
        if isinstance(value, MutableMapping):
            flat |= flat_params(value, name)
        elif isinstance(value, list) and all(isinstance(item, MutableMapping) for item in value):
            for i, item in enumerate(value):  # an empty list too: it has no item, so no parameter
                flat |= flat_params(item, f"{name}/{i}")
        else:
            flat[name] = value
    return flat
