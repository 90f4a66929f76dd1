"""training.checkpoints: the best epoch kept in memory and written once, last.ckpt every n-th epoch, at the end and
on a stop; what they write is what Lightning's ModelCheckpoint writes, and a resumed fit keeps what the
uninterrupted one keeps."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import pytest
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException
from torch import nn

from dvl_deeponet import compat
from dvl_deeponet.training.checkpoints import AtomicCheckpointIO, BestCheckpoint, LastCheckpoint, file_name

# val/score of each epoch: best at 3 (a tie at 4 is not better), then at 14, after a stop at 13 below.
SCORES = [5.0, 3.0, 4.0, 2.0, 2.0, 6.0, 2.5, 9.0, 8.0, 7.0, 9.0, 9.0, 3.0, 9.0, 1.0, 9.0, 9.0, 9.0]


class Tiny(L.LightningModule):
    """A linear model on 8 batches, its weights changing every batch; validation logs SCORES[epoch]."""

    def __init__(self):
        super().__init__()
        self.layer = nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        return ((self.layer(batch) - 1.0) ** 2).mean()

    def validation_step(self, batch, batch_idx):
        self.log("val/score", torch.tensor(SCORES[self.current_epoch]))

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=0.01)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.arange(32.0).reshape(16, 2) / 32, batch_size=2)

    def val_dataloader(self):
        return torch.utils.data.DataLoader(torch.ones(2, 2), batch_size=2)


class Watch(Callback):
    """What the checkpoints folder holds at each epoch end (after the checkpoint callbacks); sets the stop flag at
    batch `stop[1]` of epoch `stop[0]`, as cli.signals does on a SIGTERM."""

    def __init__(self, folder: Path, stop: tuple[int, int] | None = None):
        self.folder, self.stop, self.seen = folder, stop, {}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if (trainer.current_epoch, batch_idx) == self.stop:
            compat.stop_at_batch_end(trainer)

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch:
            self.seen[trainer.current_epoch - 1] = sorted(p.name for p in self.folder.glob("*.ckpt"))


def fit(folder: Path, epochs: int, callbacks: list, ckpt_path: Path | None = None, stop=None) -> Watch:
    torch.manual_seed(0)
    watch = Watch(folder, stop)
    trainer = L.Trainer(max_epochs=epochs, logger=False, enable_progress_bar=False, enable_model_summary=False,
                        num_sanity_val_steps=0, plugins=[AtomicCheckpointIO()], callbacks=[*callbacks, watch])
    module = Tiny()
    if stop is None:
        trainer.fit(module, ckpt_path=ckpt_path)
    else:
        with pytest.raises(SIGTERMException):
            trainer.fit(module, ckpt_path=ckpt_path)
    watch.trainer = trainer
    return watch


def ours(folder: Path, every: int = 10) -> list:
    return [BestCheckpoint(monitor="val/score", dirpath=folder), LastCheckpoint(dirpath=folder, every_n_epochs=every)]


def best_of(watch: Watch) -> BestCheckpoint:
    [best] = [cb for cb in watch.trainer.callbacks if isinstance(cb, BestCheckpoint)]
    return best


def load(path: Path) -> dict:
    return torch.load(path, weights_only=True)


def assert_same_checkpoint(ours: dict, lightnings: dict) -> None:
    """The same epoch, weights, optimizer and loop states, and the keys beside them (the callbacks' states aside)."""
    assert ours.keys() == lightnings.keys()
    assert (ours["epoch"], ours["global_step"], ours["loops"]) == (lightnings["epoch"], lightnings["global_step"],
                                                                    lightnings["loops"])
    for name, tensor in lightnings["state_dict"].items():
        assert torch.equal(ours["state_dict"][name], tensor), name
    [a], [b] = ours["optimizer_states"], lightnings["optimizer_states"]
    assert a["param_groups"] == b["param_groups"]
    assert all(torch.equal(a["state"][i][k], b["state"][i][k]) for i in b["state"] for k in b["state"][i])


def test_the_best_is_written_once_at_the_end_and_last_every_n_th_epoch(tmp_path):
    watch = fit(tmp_path, 12, ours(tmp_path, every=5))
    assert watch.seen[3] == [] and watch.seen[4] == ["last.ckpt"]  # nothing while it trains, last at 4 and 9
    assert load(tmp_path / "last.ckpt")["epoch"] == 11  # and at the end
    assert sorted(p.name for p in tmp_path.glob("*.ckpt")) == ["best-epoch=3.ckpt", "last.ckpt"]
    best = best_of(watch)
    assert best.best_model_path == str(tmp_path / "best-epoch=3.ckpt") and best.best_epoch == 3
    assert not list(tmp_path.glob("*.tmp"))


def test_what_is_written_is_what_model_checkpoint_writes(tmp_path):
    fit(tmp_path / "ours", 12, ours(tmp_path / "ours", every=1))
    fit(tmp_path / "lightning", 12, [
        ModelCheckpoint(dirpath=tmp_path / "lightning", monitor="val/score", mode="min", save_top_k=1,
                        filename="best-{epoch}"),
        ModelCheckpoint(dirpath=tmp_path / "lightning", filename="last")])
    for name in ("best-epoch=3.ckpt", "last.ckpt"):
        assert_same_checkpoint(load(tmp_path / "ours" / name), load(tmp_path / "lightning" / name))


def test_a_stop_writes_the_last_whole_epoch_and_the_resumed_fit_keeps_what_the_uninterrupted_one_does(tmp_path):
    full = fit(tmp_path / "full", 16, ours(tmp_path / "full"))
    part = tmp_path / "part"
    stopped = fit(part, 16, ours(part), stop=(13, 3))  # in the middle of epoch 13
    assert stopped.seen[12] == ["last.ckpt"]  # epoch 9's
    last = load(part / "last.ckpt")
    assert last["epoch"] == 12  # the epoch before the stop, not a part epoch
    assert sorted(p.name for p in part.glob("*.ckpt")) == ["best-epoch=3.ckpt", "last.ckpt"]
    [state] = [s for key, s in last["callbacks"].items() if key.startswith("BestCheckpoint")]
    assert (state["best_epoch"], float(state["best_model_score"])) == (3, 2.0)
    assert_same_checkpoint(state["kept"], load(part / "best-epoch=3.ckpt"))  # the weights, in last.ckpt too

    resumed = fit(part, 16, ours(part), ckpt_path=part / "last.ckpt")
    assert resumed.seen[13] == ["best-epoch=3.ckpt", "last.ckpt"]  # nothing written after the resume until the end
    # epoch 14 is better: its checkpoint replaces the stopped fit's best, as the uninterrupted fit's
    assert sorted(p.name for p in part.glob("*.ckpt")) == ["best-epoch=14.ckpt", "last.ckpt"]
    assert_same_checkpoint(load(part / "best-epoch=14.ckpt"), load(tmp_path / "full" / "best-epoch=14.ckpt"))
    assert_same_checkpoint(load(part / "last.ckpt"), load(tmp_path / "full" / "last.ckpt"))
    assert best_of(full).best_model_path.endswith("best-epoch=14.ckpt")


def test_a_resume_with_nothing_left_to_train_writes_the_kept_checkpoint(tmp_path):
    fit(tmp_path, 6, ours(tmp_path))
    kept = load(tmp_path / "best-epoch=3.ckpt")
    (tmp_path / "best-epoch=3.ckpt").unlink()
    again = fit(tmp_path, 6, ours(tmp_path), ckpt_path=tmp_path / "last.ckpt")
    assert best_of(again).best_model_path == str(tmp_path / "best-epoch=3.ckpt")
    assert_same_checkpoint(load(tmp_path / "best-epoch=3.ckpt"), kept)


def test_a_fit_resumed_from_the_kept_checkpoint_itself_keeps_it(tmp_path):
    fit(tmp_path, 6, ours(tmp_path))
    kept = load(tmp_path / "best-epoch=3.ckpt")
    again = fit(tmp_path, 6, ours(tmp_path), ckpt_path=tmp_path / "best-epoch=3.ckpt")  # epochs 4 and 5 again
    assert best_of(again).best_epoch == 3
    assert_same_checkpoint(load(tmp_path / "best-epoch=3.ckpt"), kept)


@pytest.mark.filterwarnings("ignore:Be aware that when using `ckpt_path`")  # its ModelCheckpoints are gone: so meant
def test_a_last_ckpt_of_model_checkpoint_resumes_with_its_best(tmp_path):
    """A last.ckpt an earlier release wrote (Lightning's ModelCheckpoint, its best a file) keeps its best."""
    fit(tmp_path / "full", 8, ours(tmp_path / "full"))
    old = tmp_path / "old"
    fit(old, 5, [ModelCheckpoint(dirpath=old, monitor="val/score", mode="min", save_top_k=1, filename="best-{epoch}"),
                 ModelCheckpoint(dirpath=old, filename="last")])
    resumed = fit(old, 8, ours(old), ckpt_path=old / "last.ckpt")
    assert best_of(resumed).best_epoch == 3
    assert sorted(p.name for p in old.glob("*.ckpt")) == ["best-epoch=3.ckpt", "last.ckpt"]
    assert_same_checkpoint(load(old / "best-epoch=3.ckpt"), load(tmp_path / "full" / "best-epoch=3.ckpt"))


def test_the_file_names_are_model_checkpoints():
    metrics = {"epoch": 7, "step": 120, "val/vrmse": torch.tensor(0.12345)}
    assert file_name("best-{epoch}", metrics) == "best-epoch=7"
    assert file_name("{epoch:03d}-{val/vrmse:.3f}", metrics) == "epoch=007-val_vrmse=0.123"
    assert file_name("last", metrics) == "last"


@pytest.mark.parametrize(("make", "message"), [
    (lambda: BestCheckpoint(mode="lowest"), "mode='lowest': expected min or max"),
    (lambda: LastCheckpoint(every_n_epochs=-1), "every_n_epochs=-1: expected a whole number >= 0"),
])
def test_bad_settings_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()
