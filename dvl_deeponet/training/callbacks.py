"""The Lightning callbacks a run adds of its own: a stop signal waits for the end of a batch (cli.signals), and the
global RNG is reseeded per epoch, so that a resumed epoch draws what it drew uninterrupted."""

from __future__ import annotations

import torch
from lightning.pytorch.callbacks import Callback

from ..cli import signals
from ..physics import epoch_seed


class StopAtBatchEnd(Callback):
    """While a trainer stage runs, a stop signal waits for the end of the batch (see cli.signals).

    One that came too late for the loops to see stops the run when the stage ends.
    """

    def setup(self, trainer, pl_module, stage: str) -> None:
        """Let a stop signal wait for this trainer's batch end."""
        signals.watch(trainer)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        """The stage failed and no stage runs: a stop signal stops the process at once."""
        signals.watch(None)

    def teardown(self, trainer, pl_module, stage: str) -> None:
        """The stage ended: stop the run if a stop signal came during it."""
        signals.watch(None)
        if signals.received() is not None:
            raise signals.stop_now()


class SeedEachEpoch(Callback):
    """Reseed the global RNG from (seed, epoch): dropout of a resumed epoch draws what it drew uninterrupted.

    Args:
        seed: the run's seed.
    """

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        """Seed torch's global RNG with physics.epoch_seed(seed, epoch)."""
        torch.manual_seed(epoch_seed(self.seed, trainer.current_epoch))
