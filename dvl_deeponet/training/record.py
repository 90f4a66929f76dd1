"""The run's record as a Lightning Trainer writes to it: its RunLogger behind Lightning's Logger interface, and the
callback that keeps the store an epoch ahead of the checkpoints."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lightning.pytorch.callbacks import Callback
from lightning.pytorch.loggers import Logger

from ..tracking.logger import PendingWrites, RunLogger


class TrainerLogger(Logger):
    """What a Trainer logs, through the run's RunLogger: every metric checked, an epoch's metrics one write.

    Args:
        run: the open run's logger (tracking.runs.RunRecord.logger).
    """

    def __init__(self, run: RunLogger):
        super().__init__()
        self.run = run

    @property
    def name(self) -> str | None:
        """The run's experiment."""
        return self.run.experiment_name

    @property
    def version(self) -> str:
        """The run's id."""
        return self.run.run_id

    @property
    def experiment(self) -> PendingWrites:
        """The MLflow client the run writes with."""
        return self.run.writes

    def log_hyperparams(self, params: Mapping[str, Any], *args, **kwargs) -> None:
        self.run.log_hyperparams(dict(params))

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        self.run.log_metrics(metrics, step)

    def finalize(self, status: str = "success") -> None:
        """Only the metrics held back are queued: fit, validate, test and predict each finalize, but the run's
        status is set once, when tracking.runs.open_run ends it."""
        self.run.write_unwritten()


class MetricsStored(Callback):
    """At every validation start, wait for the metrics logged so far: a last.ckpt of epoch k means the store
    holds every metric of the epochs before k (those of epoch k follow within milliseconds). Free: they were
    queued as one write when the epoch's training began (3 ms per 100 epochs here; waiting at validation end
    for the metrics just logged would cost 10 ms an epoch). A write that failed fails the run rather than
    leave a gap."""

    def __init__(self, run: RunLogger):
        self.run = run

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self.run.write_unwritten()  # the previous epoch's metrics, validation and training together

    def on_validation_start(self, trainer, pl_module) -> None:
        self.run.wait_for_writes()
