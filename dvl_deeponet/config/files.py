"""The files a config names: checkpoints read as tensors only (no code runs while loading) and written whole or not
at all, the MLflow store's file and the folders a run writes into."""

from __future__ import annotations

import io
import os
import re
import stat
import tempfile
import warnings
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlparse

from ..errors import ConfigError

if TYPE_CHECKING:  # torch is imported where a check needs it: the store (the report's) imports this module
    import torch

_UMASK = os.umask(0)
os.umask(_UMASK)  # read, not changed: a checkpoint gets the permissions an ordinary file would


def check_checkpoint(path: Path) -> None:
    """Check ckpt_path: a Lightning checkpoint a training can resume (weights, optimizer and loop states).

    Args:
        path: the checkpoint file.

    Raises:
        ConfigError: no such file, not a readable Lightning checkpoint, or one without epoch, optimizer_states
            or loops (e.g. a best-*.ckpt rather than last.ckpt).
    """
    if not path.is_file():
        raise ConfigError(f"ckpt_path={path}: no such checkpoint file")
    state = load_checkpoint(path, option="ckpt_path")
    missing = [key for key in ("epoch", "optimizer_states", "loops") if key not in state]
    if missing:
        raise ConfigError(f"ckpt_path={path}: not a resumable training checkpoint (no {', '.join(missing)}); "
                          "resume from a run's outputs/.../checkpoints/last.ckpt")


def check_resumes(path: Path, module: torch.nn.Module) -> None:
    """Check that ckpt_path holds the weights and optimizer state of the run being resumed.

    Same parameters, shapes and optimizer: a checkpoint of another model or setting would stop Lightning
    mid-restore, with a traceback.

    Args:
        path: the checkpoint file (ckpt_path).
        module: the LightningModule the run built, whose state_dict and configure_optimizers it must match.

    Raises:
        ConfigError: parameters missing, unexpected or of other shapes, or an optimizer with other settings or
            another number of parameters (up to two differences of each kind named).
    """
    state = load_checkpoint(path, option="ckpt_path")
    saved, expected = state["state_dict"], module.state_dict()
    differ = ([f"{k} missing" for k in expected if k not in saved][:2]
              + [f"{k} unexpected" for k in saved if k not in expected][:2]
              + [f"{k} {tuple(saved[k].shape)} instead of {tuple(v.shape)}" for k, v in expected.items()
                 if k in saved and tuple(saved[k].shape) != tuple(v.shape)][:2])
    optimizer = module.configure_optimizers()
    saved_groups = [g for s in state.get("optimizer_states", []) for g in s.get("param_groups", [])]
    if not differ and saved_groups:
        keys = lambda group: sorted(k for k in group if k != "params")  # noqa: E731 (the settings an optimizer has)
        if [keys(g) for g in saved_groups] != [keys(g) for g in optimizer.param_groups]:
            differ.append(f"its optimizer has the settings {keys(saved_groups[0])}, not {type(optimizer).__name__}'s")
        elif [len(g["params"]) for g in saved_groups] != [len(g["params"]) for g in optimizer.param_groups]:
            differ.append("its optimizer holds another number of parameters")
    if differ:
        raise ConfigError(f"ckpt_path={path}: a checkpoint of another model or setting ({'; '.join(differ)}); resume "
                          "with the overrides of the run that wrote it (its .hydra/overrides.yaml)")


def load_checkpoint(path: Path, option: str = "ckpt", shown: str | None = None) -> dict:
    """A Lightning checkpoint as tensors and plain containers (weights_only: no code runs while loading).

    Args:
        path: the checkpoint file.
        option: what the user gave, as the message names it (ckpt, ckpt_path).
        shown: where the file came from, for the message (a run's artifact rather than the temporary file it was
            downloaded to); None: `path`.

    Returns:
        The checkpoint's dict, with its state_dict.

    Raises:
        ConfigError: the file is missing, truncated or no checkpoint, holds objects other than tensors, or has
            no state_dict.
    """
    shown = shown or str(path)
    try:
        state = load_tensors(path)
    except Exception as err:  # missing, truncated or not a checkpoint: one user error
        raise ConfigError(f"{option}={shown}: cannot read it as a Lightning checkpoint ({load_error(err)})") from None
    if not isinstance(state, dict) or "state_dict" not in state:
        raise ConfigError(f"{option}={shown}: not a Lightning checkpoint (no state_dict)")
    return state


def save_checkpoint(checkpoint: dict, path: str | Path) -> None:
    """Write a checkpoint whole or not at all: to a temporary file beside it, renamed over it (a full disk never
    leaves a truncated last.ckpt, nor costs the previous one); an OSError names the checkpoint.

    Args:
        checkpoint: what torch.save writes (tensors and plain values).
        path: the local checkpoint file; its folder is created.
    """
    import torch

    path = Path(path)
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(path)) from None
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp's own 0600 would hide it from the user's group
        with os.fdopen(fd, "wb") as fh:
            fh.write(buffer.getbuffer())
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):  # a full disk: name the checkpoint, not the temporary file
            raise OSError(err.errno, err.strerror, str(path)) from None
        raise


def load_tensors(path: Path):
    """torch.load of `path` as tensors and plain containers (weights_only: no code runs while loading).

    Its warnings are silenced: a refused file is one error line (load_error), not a warning before it.

    Args:
        path: the file to load.

    Returns:
        What the file holds, mapped to the CPU.
    """
    import torch

    with warnings.catch_warnings():  # e.g. torch's note on a pickle protocol it may not read
        warnings.simplefilter("ignore")
        return torch.load(path, map_location="cpu", weights_only=True)


def load_error(err: BaseException) -> str:
    """Why load_tensors refused a file, on one line.

    Args:
        err: the exception load_tensors raised.

    Returns:
        Its type and, for a weights-only refusal, the unpickler's own reason (its first sentence), else the
        error's first line.
    """
    text = str(err).strip()
    if found := re.search(r"WeightsUnpickler error:\s*(.+)", text):  # around it: torch's advice to load unsafely
        text = "it holds objects other than tensors: " + re.split(r"(?<=\.)\s", found[1].strip())[0]
    return f"{type(err).__name__}: {text.splitlines()[0] if text else 'truncated or empty'}"


def not_a_regular_file(path: Path) -> str | None:
    """What `path` is when it exists and is no regular file (a link followed).

    Args:
        path: the path to look at.

    Returns:
        'a folder', 'a FIFO (named pipe)', ... (with the link's target for a symlink); None for a regular file or
        nothing there.
    """
    try:
        mode = path.stat().st_mode
    except OSError:
        return None
    kinds = ((stat.S_ISREG, ""), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
             (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    kind = next((name for test, name in kinds if test(mode)), "not a regular file")
    if kind and path.is_symlink():
        kind += f" (it links to {path.resolve()})"
    return kind or None


def check_tracking_uri(uri: str | None) -> None:
    """Check logger.mlflow.tracking_uri: a SQLite file in an existing, writable folder, or a server.

    A server is probed by tracking, not here; None is MLflow's default, sqlite:///mlflow.db in the working directory.

    Args:
        uri: the tracking URI as composed.

    Raises:
        ConfigError: a plain path (MLflow's retired file store), a SQLite file in a folder that does not exist or
            cannot be written, or a SQLite path that is no regular file or cannot be written.
    """
    if uri is None:
        return  # MLflow's default, sqlite:///mlflow.db in the working directory
    scheme = urlparse(uri).scheme
    if scheme in ("", "file") or (len(scheme) == 1 and uri[1:3] == ":\\"):  # a path (C:\ on Windows)
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: a path is MLflow's retired file store; give a database "
                          f"file as sqlite:///{Path(urlparse(uri).path or uri).resolve()} or a server as "
                          "http://HOST:PORT")
    if scheme != "sqlite":
        return
    path = uri.removeprefix("sqlite:///")
    if path == ":memory:" or not path:
        return
    folder = Path(path).parent
    if not folder.is_dir():  # SQLAlchemy would create the folders silently: a typo would make a new store
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: the folder {folder} does not exist (create it first)")
    writable_folder(folder, f"logger.mlflow.tracking_uri={uri}")
    if kind := not_a_regular_file(Path(path)):  # SQLite would block on a FIFO, or call a device a broken disk
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: {path} is {kind}, not a regular file; give a SQLite "
                          "database file, e.g. sqlite:///path/to/mlflow.db")
    try:
        if Path(path).exists():
            with open(path, "r+b"):
                pass
    except OSError as err:
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: cannot write {path} ({err.strerror or err})") from None


def writable_folder(folder: Path, option: str, create: bool = False) -> None:
    """Stop unless a file can be written in `folder`: tried, since permission bits do not tell (root, read-only mounts).

    Args:
        folder: the folder to write in.
        option: the option that named it, for the message.
        create: create the folder (and its parents) first.

    Raises:
        ConfigError: the folder cannot be created or written.
    """
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ConfigError(f"{option}: cannot write in {folder} ({err.strerror or err})") from None
