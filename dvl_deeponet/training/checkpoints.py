"""How a training writes its checkpoints: each one whole or not at all, so that a full disk never costs a resume;
and when: the best epoch once it is final, last.ckpt every few epochs, at the end and on a stop signal.

A checkpoint write (~4 ms) costs more than an epoch's bookkeeping, and a file per improvement and per epoch added
up to ~4 % of a run. So the best epoch's checkpoint is kept in memory until the training ends (BestCheckpoint),
and the last whole epoch's is copied in memory every epoch but written every `every_n_epochs` (LastCheckpoint).
Lightning's own ModelCheckpoint writes each checkpoint when it is taken, and its save_on_exception writes the
epoch the stop interrupted (a part epoch, which does not resume as the uninterrupted run goes on).
"""

from __future__ import annotations

import copy
import math
import os
import re
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import Checkpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities.exceptions import SIGTERMException

from .. import compat
from ..cli import signals
from ..config.files import load_checkpoint, save_checkpoint


# Lightning's own writer goes through a temporary file in /tmp that it then copies over the checkpoint: on
# another file system the copy is no rename, and a full disk there leaves a truncated last.ckpt (and the
# previous epoch's is gone with it).
class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint IO, writing a local checkpoint whole or not at all (config.files.save_checkpoint)."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        """Lightning's; a local path is written whole or not at all, an OSError naming the checkpoint."""
        if "://" in str(path) or storage_options is not None:  # remote storage: Lightning's own transaction
            return super().save_checkpoint(checkpoint, path, storage_options)
        save_checkpoint(checkpoint, path)


def snapshot(trainer) -> dict:
    """The checkpoint trainer.save_checkpoint would write now, copied: later epochs leave it as it is.

    Args:
        trainer: the Trainer whose fit runs.

    Returns:
        Lightning's checkpoint dict, its own tensors (the checkpoints BestCheckpoint keeps in it are copies
        already, never changed: shared).
    """
    kept = [cb.kept for cb in trainer.callbacks if isinstance(cb, BestCheckpoint) and cb.kept is not None]
    return copied(compat.dump_checkpoint(trainer), {id(k) for k in kept})


def copied(value: Any, shared: set[int] = frozenset()) -> Any:
    """A copy of a checkpoint's containers and tensors; a plain value is itself, anything else deep-copied.

    copy.deepcopy of a checkpoint costs ~20 times this (0.24 ms for DeepONet-I: its memo, each tensor's storage
    copied through Python).

    Args:
        value: a checkpoint or part of one.
        shared: the ids of containers in it not to copy.

    Returns:
        The copy.
    """
    if id(value) in shared or value is None or type(value) in (int, float, bool, str):
        return value
    if isinstance(value, torch.Tensor):
        return value.detach().clone()
    if isinstance(value, dict):  # also a state_dict's OrderedDict, with its _metadata (copy.copy keeps both)
        new = copy.copy(value)
        for key, item in value.items():
            new[key] = copied(item, shared)
        return new
    if type(value) in (list, tuple):
        return type(value)(copied(item, shared) for item in value)
    return copy.deepcopy(value)


def write(trainer, checkpoint: dict, path: Path) -> None:
    """Write a checkpoint `snapshot` took through the trainer's checkpoint IO (AtomicCheckpointIO: whole or not at all).

    Args:
        trainer: the Trainer whose fit runs (or ran).
        checkpoint: the checkpoint dict.
        path: the file.
    """
    trainer.strategy.save_checkpoint(checkpoint, str(path))


def stopped(exception: BaseException) -> bool:
    """Whether a trainer stage ended because of a stop signal (cli.signals; Lightning's own SIGTERM handler; a
    Ctrl+C without this program's handlers)."""
    return signals.received() is not None or isinstance(exception, (SIGTERMException, KeyboardInterrupt))


def file_name(pattern: str, metrics: dict[str, Any]) -> str:
    """A checkpoint's file name as Lightning's ModelCheckpoint names it: each `{name}` or `{name:format}` of
    `pattern` is `name=value` (a metric it lacks is 0; a / of its name a _).

    Args:
        pattern: e.g. best-{epoch}.
        metrics: {name: value}, e.g. epoch, step and the logged metrics.

    Returns:
        e.g. best-epoch=7.
    """
    def field(match: re.Match) -> str:
        value = metrics.get(match[1], 0)
        value = value.item() if isinstance(value, torch.Tensor) else value
        return f"{match[1].replace('/', '_')}={format(value, match[2] or '')}"

    return re.sub(r"\{([^{}:]+)(?::([^{}]*))?\}", field, pattern)


class BestCheckpoint(Checkpoint):
    """The best validation epoch's checkpoint, kept in memory and written once, when it is final: when the fit ends
    (also with nothing left to train) or a stop signal ends it.

    What it writes is what Lightning's ModelCheckpoint(monitor, mode, save_top_k=1, filename) writes at that epoch:
    the checkpoint dumped then (weights, optimizer and loop states, the module's input state), under the epoch's
    name. An epoch is kept when its score is strictly better (a NaN is the worst), as ModelCheckpoint keeps it.
    Its state (score, epoch, the kept checkpoint) goes into every checkpoint the trainer writes, so that a fit
    resumed from last.ckpt keeps what the uninterrupted one keeps.

    Args:
        monitor: the validation metric it selects on.
        mode: min or max: which score is better.
        filename: the file's name without .ckpt, {epoch} and a metric's {name} as ModelCheckpoint fills them.
        dirpath: the folder it writes into; None: <trainer.default_root_dir>/checkpoints.
    """

    def __init__(self, monitor: str = "val/vrmse", mode: str = "min", filename: str = "best-{epoch}",
                 dirpath: str | Path | None = None):
        if mode not in ("min", "max"):
            raise ValueError(f"mode={mode!r}: expected min or max")
        self.monitor, self.mode, self.filename = monitor, mode, filename
        self.dirpath = str(dirpath) if dirpath else None
        self.best_model_score: torch.Tensor | None = None
        self.best_epoch: int | None = None
        self.best_model_path = ""  # the file written ("" until it is)
        self.kept: dict | None = None  # the best epoch's checkpoint
        self.kept_name = ""  # its file name, without .ckpt
        self._written = False  # whether `kept` is in best_model_path
        self._replaced: set[str] = set()  # best files of the fit resumed from: one is stale once this one is written
        self._dumping = False
        self._loaded: dict | None = None

    @property
    def state_key(self) -> str:
        return self._generate_state_key(monitor=self.monitor, mode=self.mode)

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.dirpath is None:
            self.dirpath = os.path.join(trainer.default_root_dir, "checkpoints")

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        """Keep this epoch's checkpoint if its validation score is strictly better than the best so far."""
        current = trainer.callback_metrics.get(self.monitor)
        if current is None or trainer.fast_dev_run:  # no validation yet (the monitor is checked: job.check_built)
            return
        current = current.detach().clone()
        if torch.isnan(current):
            current = torch.tensor(math.inf if self.mode == "min" else -math.inf)
        better = torch.lt if self.mode == "min" else torch.gt
        if self.best_model_score is not None and not better(current, self.best_model_score):
            return
        self.best_model_score, self.best_epoch = current, trainer.current_epoch
        self.kept_name = file_name(self.filename, {"epoch": trainer.current_epoch, "step": trainer.global_step}
                                   | dict(trainer.callback_metrics))
        self._dumping = True  # its own state in it without the checkpoint it replaces
        try:
            self.kept = snapshot(trainer)
        finally:
            self._dumping = False
        self._written = False

    def teardown(self, trainer, pl_module, stage: str) -> None:
        if stage == "fit":
            self.write_kept(trainer)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        if stopped(exception):
            self.write_kept(trainer)

    def write_kept(self, trainer) -> None:
        """Write the kept checkpoint (once); a best file the resumed fit wrote is removed once it is stale.

        Args:
            trainer: the Trainer whose fit ran.
        """
        if self.kept is None or self._written:
            return
        path = Path(self.dirpath) / f"{self.kept_name}.ckpt"
        write(trainer, self.kept, path)
        self.best_model_path, self._written = str(path), True
        for stale in self._replaced - {str(path), str(trainer.ckpt_path)}:
            if Path(stale).parent == path.parent and Path(stale).is_file():  # never another folder's
                trainer.strategy.remove_checkpoint(stale)
        self._replaced = set()

    def state_dict(self) -> dict[str, Any]:
        if self.best_model_score is None:
            return {}
        state = {"monitor": self.monitor, "mode": self.mode, "best_model_score": self.best_model_score,
                 "best_epoch": self.best_epoch, "best_model_path": self.best_model_path, "kept_name": self.kept_name}
        return state if self._dumping else state | {"kept": self.kept}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.best_model_score, self.best_epoch = state_dict["best_model_score"], state_dict["best_epoch"]
        self.kept, self.kept_name = state_dict.get("kept", self._loaded), state_dict["kept_name"]
        self.best_model_path, self._written = state_dict["best_model_path"], False
        self._replaced = {p for p in (self.best_model_path, str(Path(self.dirpath) / f"{self.kept_name}.ckpt")) if p}

    def on_load_checkpoint(self, trainer, pl_module, checkpoint: dict[str, Any]) -> None:
        """What a checkpoint without this callback's kept checkpoint in its state says was kept: a fit resumed from
        the kept checkpoint itself, or from a last.ckpt ModelCheckpoint wrote (the best of it a file)."""
        states = checkpoint.get("callbacks") or {}
        own = states.get(self.state_key)
        if own is not None:
            if "kept" not in own and own.get("best_epoch") == checkpoint.get("epoch"):  # resumed from it
                self._loaded = copy.deepcopy(checkpoint)  # the optimizer goes on in the tensors it loads
            return
        for key, state in states.items():
            path = Path(str(state.get("best_model_path") or ""))
            if (str(key).startswith("ModelCheckpoint{") and f"'mode': '{self.mode}'" in str(key)
                    and state.get("monitor") == self.monitor and path.suffix == ".ckpt" and path.is_file()):
                kept = load_checkpoint(path, "ckpt_path")
                self.load_state_dict({"best_model_score": state["best_model_score"], "best_epoch": kept["epoch"],
                                      "kept": kept, "kept_name": path.stem, "best_model_path": str(path)})
                return


class LastCheckpoint(Checkpoint):
    """last.ckpt, the last whole epoch to resume from: written every `every_n_epochs` epochs, at the end of the fit
    and on a stop signal; a SIGKILL loses the epochs since the last write, at most every_n_epochs.

    Each epoch's checkpoint is copied in memory when the epoch ends, where Lightning's ModelCheckpoint writes it, so
    that a stop in the middle of the next epoch writes the one before it: what a resumed fit goes on from as the
    uninterrupted one does.

    Args:
        filename: the file's name without .ckpt.
        dirpath: the folder it writes into; None: <trainer.default_root_dir>/checkpoints.
        every_n_epochs: written at the end of every epoch k with (k + 1) a multiple of it; 0: only at the end of the
            fit and on a stop signal.
    """

    def __init__(self, filename: str = "last", dirpath: str | Path | None = None, every_n_epochs: int = 10):
        if not isinstance(every_n_epochs, int) or isinstance(every_n_epochs, bool) or every_n_epochs < 0:
            raise ValueError(f"every_n_epochs={every_n_epochs!r}: expected a whole number >= 0")
        self.filename, self.every_n_epochs = filename, every_n_epochs
        self.dirpath = str(dirpath) if dirpath else None
        self.pending: dict | None = None  # the last whole epoch's checkpoint, not yet written

    @property
    def state_key(self) -> str:
        return self._generate_state_key(filename=self.filename)

    @property
    def path(self) -> Path:
        """The file it writes."""
        return Path(self.dirpath) / f"{self.filename}.ckpt"

    def setup(self, trainer, pl_module, stage: str) -> None:
        if self.dirpath is None:
            self.dirpath = os.path.join(trainer.default_root_dir, "checkpoints")

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        """Write this epoch's checkpoint if it is an n-th, else keep a copy of it until the next."""
        if trainer.fast_dev_run:
            return
        if self.every_n_epochs and (trainer.current_epoch + 1) % self.every_n_epochs == 0:
            self.pending = None
            trainer.save_checkpoint(self.path, weights_only=False)
        else:
            self.pending = snapshot(trainer)

    def teardown(self, trainer, pl_module, stage: str) -> None:
        if stage == "fit":
            self.write_pending(trainer)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        if stopped(exception):
            self.write_pending(trainer)

    def write_pending(self, trainer) -> None:
        """Write the last whole epoch's checkpoint if it is not written yet.

        Args:
            trainer: the Trainer whose fit ran.
        """
        if self.pending is not None:
            checkpoint, self.pending = self.pending, None
            write(trainer, checkpoint, self.path)
