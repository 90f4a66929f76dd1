"""An epoch's bookkeeping (epochs.py) has one implementation: sample-weighted epoch means and the best epoch so far,
for a run alone (VelocityModule) and for K seeds trained as one (MemberStack), which agree for K = 1."""

from __future__ import annotations

import lightning as L
import pytest
import torch
from hydra.utils import instantiate
from lightning.pytorch.loggers import Logger
from torchmetrics import MinMetric

from dvl_deeponet.training.build import build
from dvl_deeponet.training.epochs import BestScore, EpochSums
from dvl_deeponet.training.fit import fit
from dvl_deeponet.training.members import MemberBatches, MemberStack


def test_epoch_means_are_sample_weighted_and_start_over():
    sums = EpochSums()
    sums.add({"loss": torch.tensor(1.0), "loss_ls": torch.tensor([2.0, 4.0])}, 3)
    sums.add({"loss": torch.tensor(5.0), "loss_ls": torch.tensor([6.0, 0.0])}, 1)
    assert sums.n == 4
    means = sums.means()
    assert list(means) == ["loss", "loss_ls"]  # the order the terms came
    assert means["loss"] == 2.0 and means["loss_ls"].tolist() == [3.0, 3.0]  # (3*1 + 5) / 4; per member
    assert sums.n == 0 and sums.means() == {}


def test_the_best_is_kept_only_when_strictly_lower_per_member():
    best, best_epoch = BestScore((2,)), torch.zeros(2, dtype=torch.long)
    for epoch, scores in enumerate(([3.0, 2.0], [1.0, 2.0], [1.0, float("nan")], [0.5, 1.5])):
        better = best.keep(torch.tensor(scores), epoch, best_epoch)
    assert better.tolist() == [True, True]
    assert best.min_value.tolist() == [0.5, 1.5] and best_epoch.tolist() == [3, 3]
    best, best_epoch = BestScore((2,)), torch.zeros(2, dtype=torch.long)
    for epoch, scores in enumerate(([3.0, 2.0], [1.0, 2.0], [1.0, float("nan")])):
        best.keep(torch.tensor(scores), epoch, best_epoch)
    assert best.min_value.tolist() == [1.0, 2.0] and best_epoch.tolist() == [1, 0]  # a tie, or NaN, keeps the first


def test_a_float64_score_is_compared_before_it_is_rounded_to_float32():
    """As VelocityModule compared its float64 VRMSE with MinMetric's float32 minimum."""
    best, best_epoch = BestScore(), torch.tensor(0)
    best.keep(torch.tensor(0.1, dtype=torch.float64), 0, best_epoch)
    below = torch.tensor(float(best.min_value), dtype=torch.float64) - 1e-12  # the same float32, lower in float64
    assert best.keep(below, 1, best_epoch) and int(best_epoch) == 1
    assert best.min_value.dtype == torch.float32 and best.min_value == torch.tensor(0.1)


def test_the_best_score_loads_from_a_minmetric_checkpoint():
    old = MinMetric()
    old.persistent(True)
    old.update(torch.tensor(0.25, dtype=torch.float64))
    best = BestScore()
    best.load_state_dict(old.state_dict())  # strict: the same key, min_value
    assert best.min_value.dtype == torch.float32 and float(best.min_value) == 0.25


class Metrics(Logger):
    """What a trainer logs: {step: {metric: value}}."""

    name, version = "metrics", 0

    def __init__(self):
        super().__init__()
        self.rows: dict[int, dict[str, float]] = {}

    def log_metrics(self, metrics, step=None):
        self.rows.setdefault(int(metrics.get("step", step)), {}).update(metrics)

    def log_hyperparams(self, *args, **kwargs):
        pass


def test_a_stack_of_one_member_keeps_the_epoch_means_and_best_epoch_of_its_run_alone(compose_cfg):
    cfg = compose_cfg("trainer.max_epochs=3")
    torch.set_num_threads(1)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    datamodule, module = build(cfg)
    alone = Metrics()
    fit(instantiate(cfg.trainer, logger=alone, enable_checkpointing=False, enable_progress_bar=False), module,
        datamodule)
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    datamodule, member = build(cfg)
    stack = MemberStack([member])
    trainer = instantiate(cfg.trainer, logger=False, enable_checkpointing=False, enable_progress_bar=False)
    batches = MemberBatches([datamodule.train_batches(cfg.seed)], epoch=lambda: trainer.current_epoch)
    trainer.fit(stack, train_dataloaders=batches, val_dataloaders=datamodule.val_dataloader())
    assert len(stack.history[0]) == 3
    for epoch, row in enumerate(stack.history[0]):
        want = alone.rows[epoch]
        assert row["val/best_epoch"] == want["val/best_epoch"]
        for key in ("train/loss", "train/loss_vel", "train/loss_ls", "val/vrmse", "val/vrmse_best", "val/loss"):
            assert row[key] == pytest.approx(want[key], rel=1e-4), (epoch, key)
    stack.unstack(0, member)
    assert int(member.best_epoch) == int(module.best_epoch)
    assert float(member.val_vrmse_best.min_value) == pytest.approx(float(module.val_vrmse_best.min_value), rel=1e-4)
