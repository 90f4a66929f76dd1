"""A Lightning training step is a whole epoch (module.EpochSteps): an optimizer step per mini-batch, the global
step counting them, and a stop signal or max_steps taking effect at the end of a mini-batch."""

from __future__ import annotations

import pytest
from hydra.utils import instantiate
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities.exceptions import SIGTERMException

from dvl_deeponet import compat
from dvl_deeponet.training.build import build
from dvl_deeponet.training.fit import fit as fit_on


class Steps(Callback):
    """Counts Lightning's batches and the optimizer steps; sets the stop flag (as signals._on_signal does) at
    optimizer step `stop_at`."""

    def __init__(self, stop_at: int | None = None):
        self.batches, self.steps, self.stop_at = 0, 0, stop_at

    def on_train_batch_end(self, trainer, *args) -> None:
        self.batches += 1

    def on_before_optimizer_step(self, trainer, *args) -> None:
        self.steps += 1
        if self.steps == self.stop_at:
            compat.stop_at_batch_end(trainer)


def fit(compose_cfg, steps: Steps, *overrides: str):
    """Two epochs of DeepONet-I with `steps` as the only callback; the trainer and the mini-batches of an epoch."""
    cfg = compose_cfg("trainer.max_epochs=2", *overrides)
    datamodule, module = build(cfg)
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False, callbacks=[steps],
                          enable_progress_bar=False)
    fit_on(trainer, module, datamodule)
    return trainer, len(datamodule.train_dataloader())


def test_a_training_step_is_an_epoch_of_optimizer_steps(compose_cfg):
    steps = Steps()
    trainer, per_epoch = fit(compose_cfg, steps)
    assert per_epoch > 1
    assert steps.batches == 2  # Lightning's per-batch loop ran once an epoch
    assert steps.steps == trainer.global_step == 2 * per_epoch  # and the optimizer stepped once a mini-batch


def test_a_stop_signal_ends_training_at_the_end_of_the_mini_batch(compose_cfg):
    steps = Steps(stop_at=3)
    with pytest.raises(SIGTERMException):
        fit(compose_cfg, steps)
    assert steps.steps == 3  # not the rest of the epoch


def test_max_steps_stops_within_an_epoch(compose_cfg):
    steps = Steps()
    trainer, per_epoch = fit(compose_cfg, steps, "+trainer.max_steps=5")
    assert per_epoch > 5 and trainer.global_step == steps.steps == 5
