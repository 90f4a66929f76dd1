"""The packaged list of A-KIT files of both upstream releases with their git blob ids."""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path

RELEASES = {
    "original": "bfab8a02bbc8dc4f1a3a35621dcdb60f62333efe",
    "corrected": "0c4fca0c00727a0bf9a343d2af3101200ac9aeaa",
}


@dataclass(frozen=True)
class Entry:
    """One file of an A-KIT release, as the manifest lists it.

    Args:
        release: "original" or "corrected" (or another pinned source, e.g. "beamsnet").
        commit: the upstream commit that holds it.
        path: its path in the upstream repository, e.g. Data/Trajectory1/DVL_trajectory1.csv.
        blob: its git blob id (`git_blob_sha1`).
        size: its size in bytes; None where the manifest does not record it.
    """

    release: str
    commit: str
    path: str  # e.g. Data/Trajectory1/DVL_trajectory1.csv
    blob: str
    size: int | None  # None where the manifest does not record it


@cache
def load_manifest() -> tuple[Entry, ...]:
    """Every file of both releases, as listed in the packaged manifest.tsv (read once).

    Returns:
        One Entry per row.
    """
    text = resources.files("dvl_deeponet.data").joinpath("manifest.tsv").read_text()
    rows = csv.DictReader(text.splitlines(), delimiter="\t")
    return tuple(
        Entry(r["release"], r["commit"], r["path"], r["git_blob_sha1"], None if r["bytes"] == "-" else int(r["bytes"]))
        for r in rows
    )


@cache
def release_of_blob() -> dict[str, str]:
    """Map a git blob id to the release that holds it.

    Returns:
        {blob id: release}.
    """
    return {e.blob: e.release for e in load_manifest()}


def git_blob_sha1(data: bytes) -> str:
    """The id `git hash-object` gives: SHA-1 of b"blob <size>\\0" + content.

    Args:
        data: the file's content.

    Returns:
        The hex digest.
    """
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def file_blob_sha1(path: Path) -> str:
    """git blob id of a file on disk.

    Args:
        path: the file.

    Returns:
        The hex digest (`git_blob_sha1` of its bytes).
    """
    return git_blob_sha1(Path(path).read_bytes())
