"""How a training writes its checkpoints: each one whole or not at all, so that a full disk never costs a resume."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

_UMASK = os.umask(0)
os.umask(_UMASK)  # read, not changed: a checkpoint gets the permissions an ordinary file would


# Lightning's own writer goes through a temporary file in /tmp that it then copies over the checkpoint: on
# another file system the copy is no rename, and a full disk there leaves a truncated last.ckpt (and the
# previous epoch's is gone with it).
class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint IO, writing a local checkpoint to a temporary file beside it, renamed over it."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        """Lightning's; a local path is written whole or not at all, an OSError naming the checkpoint."""
        if "://" in str(path) or storage_options is not None:  # remote storage: Lightning's own transaction
            return super().save_checkpoint(checkpoint, path, storage_options)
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
