"""How a training writes its checkpoints: each one whole or not at all, so that a full disk never costs a resume."""

from __future__ import annotations

from typing import Any

from lightning.pytorch.plugins.io import TorchCheckpointIO

from ..config.files import save_checkpoint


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
