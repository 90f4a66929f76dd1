"""The console a user reads while a model trains: a bar over epochs on a terminal, else a line every tenth of
them (a log file, CI, a cluster job); Lightning's Trainer with either."""

from __future__ import annotations

import logging
import sys
import time

import lightning as L
from lightning.pytorch.callbacks import Callback
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

log = logging.getLogger(__name__)


def trainer(*, enable_progress_bar: bool | None = None, callbacks=None, **kwargs) -> L.Trainer:
    """Lightning's Trainer (conf/trainer/default.yaml) with an EpochProgressBar instead of Lightning's own bar, or
    EpochLines where there is no bar.

    Args:
        enable_progress_bar: show the bar; None (null): only when the output is a terminal.
        callbacks: a callback or a list of them (None: none), the bar added.
        **kwargs: Lightning Trainer's other arguments.

    Returns:
        The Trainer, Lightning's own bar off.
    """
    shown = sys.stdout.isatty() if enable_progress_bar is None else bool(enable_progress_bar)
    callbacks = [callbacks] if isinstance(callbacks, Callback) else list(callbacks or [])
    callbacks.append(EpochProgressBar() if shown else EpochLines())
    return L.Trainer(callbacks=callbacks, enable_progress_bar=False, **kwargs)


class EpochProgressBar(Callback):
    """A rich bar over the epochs of a fit, with the last epoch's train/loss and val/vrmse.

    A training step here is a whole epoch (module.EpochSteps): Lightning's bars count batches, so they would stand
    still and read 0.00it/s; validation, test and predict are one batch each and get no bar. Built on rich's public
    Progress, not on Lightning's RichProgressBar, whose per-batch logic it would have to undo.
    """

    METRICS = ("train/loss", "val/vrmse")  # logged by module.VelocityModule at each epoch's end

    def __init__(self):
        self.progress: Progress | None = None

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Start the bar, over trainer.max_epochs (none: no total)."""
        self.progress = Progress(TextColumn("Epoch"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                 TextColumn("•"), TimeRemainingColumn(), TextColumn("{task.fields[metrics]}"))
        total = trainer.max_epochs if trainer.max_epochs and trainer.max_epochs > 0 else None
        self.task = self.progress.add_task("fit", total=total, metrics="")
        self.progress.start()

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Show the epochs done and the last one's metrics."""
        self.show(trainer)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Show the last epoch, then end the bar."""
        self.show(trainer)
        self.stop()

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        """End the bar."""
        self.stop()

    def show(self, trainer: L.Trainer) -> None:
        """Show the epochs done (a resumed run's too) and the last one's metrics, together.

        An epoch's train/loss is logged after every callback's on_train_epoch_end, so an epoch is shown when the next
        begins or the fit ends.

        Args:
            trainer: the Trainer (its current epoch and callback metrics).
        """
        if self.progress is not None:
            metrics = trainer.callback_metrics
            text = " ".join(f"{k}: {float(metrics[k]):.3f}" for k in self.METRICS if k in metrics)
            self.progress.update(self.task, completed=trainer.current_epoch, metrics=text)

    def stop(self) -> None:
        """End the live display, leaving the bar's last state on the console."""
        if self.progress is not None:
            self.progress.stop()
            self.progress = None


class EpochLines(Callback):
    """A plain line every tenth of the epochs, and at the last: epoch, train loss, validation VRMSE, time elapsed.

    What a file, a CI log or a cluster job's output shows of a fit instead of the bar, which draws on a terminal
    only. An epoch's train/loss is logged after every callback's on_train_epoch_end (EpochProgressBar.show), so an
    epoch is written when the next begins or the fit ends.
    """

    SHARES = 10  # lines per fit

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """Start the clock; every `every` epochs get a line (each one when max_epochs is not set)."""
        self.started, self.written = time.perf_counter(), trainer.current_epoch
        self.total = trainer.max_epochs if (trainer.max_epochs or 0) > 0 else None
        self.every = max(1, round(self.total / self.SHARES)) if self.total else 1

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """The epochs done so far, when they end a tenth."""
        if trainer.current_epoch and trainer.current_epoch % self.every == 0:
            self.show(trainer)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        """The last epoch, unless its line was written."""
        self.show(trainer)

    def show(self, trainer: L.Trainer) -> None:
        """One line for the epochs done (trainer.current_epoch): the last one's metrics and the time since the start."""
        done = trainer.current_epoch
        if done <= self.written:
            return
        self.written = done
        metrics = trainer.callback_metrics
        words = {"train/loss": "train loss", "val/vrmse": "val VRMSE"}
        text = "  ".join(f"{word} {float(metrics[key]):.4f}" for key, word in words.items() if key in metrics)
        log.info("epoch %d%s  %s  %.1f s", done, f"/{self.total}" if self.total else "", text,
                 time.perf_counter() - self.started)
