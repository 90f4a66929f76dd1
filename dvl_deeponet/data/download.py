"""Fetch an A-KIT release from GitHub by commit and verify every file against the packaged manifest.

    python -m dvl_deeponet.data.download [root=DIR] [release=original|corrected] [base_url=URL]
    dvl-download root=DIR                                   # the same, as an installed script

root holds TrajectoryN/*.csv afterwards (default: $DVL_DEEPONET_DATA if set, else the per-user cache folder
that a run reads when data.root is not set). Files already there are kept, so an interrupted download
resumes; nothing appears in root until every missing file has arrived and matched the manifest. base_url
is a server holding <commit>/Data/TrajectoryN/ (default: raw.githubusercontent.com). An error prints one
line `error: ...` and exits with status 2.
"""

from __future__ import annotations

import http.client
import os
import shutil
import sys
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

from dvl_deeponet.cli.args import parse_args
from dvl_deeponet.data.akit import default_root, root_name
from dvl_deeponet.data.manifest import RELEASES, Entry, file_blob_sha1, load_manifest
from dvl_deeponet.errors import ConfigError, DataError, UserError

BASE_URL = "https://raw.githubusercontent.com/ansfl/A-KIT"
CHUNK = 1 << 16
HINT = "to work offline, set data.root (or the environment variable DVL_DEEPONET_DATA) to a local A-KIT copy"


def _local_path(entry: Entry) -> PurePosixPath:
    """Where an entry goes below root: the upstream path without its leading Data/."""
    return PurePosixPath(entry.path).relative_to("Data")


def _trajectory(entry: Entry) -> int:
    """The trajectory number of an entry (Data/Trajectory7/... -> 7)."""
    return int(_local_path(entry).parts[0].removeprefix("Trajectory"))


def _human(size: int) -> str:
    """A file size for the progress line."""
    return f"{size / 1e6:.1f} MB" if size >= 1e6 else f"{size / 1e3:.0f} kB"


def fetch(url: str, dest: Path, timeout: float, hint: str = HINT) -> None:
    """Stream url into dest.

    Args:
        url: what to download.
        dest: the file to write.
        timeout: how long a read may wait for data, s.
        hint: how to work offline, ending every message.

    Raises:
        DataError: any network failure (an HTTP error, an unreachable host, no data for `timeout`, a connection
            reset or a truncated body), ending in `hint`.
    """
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp, open(dest, "wb") as out:
            while chunk := resp.read(CHUNK):
                out.write(chunk)
    except urllib.error.HTTPError as e:  # before URLError: it is a subclass with a better reason
        raise DataError(f"could not download {url}: HTTP {e.code} {e.reason}; {hint}") from e
    except urllib.error.URLError as e:
        raise DataError(f"could not download {url}: {e.reason}; {hint}") from e
    except TimeoutError as e:
        raise DataError(f"could not download {url}: no data for {timeout:g} s; {hint}") from e
    except (OSError, http.client.HTTPException) as e:  # e.g. connection reset or a truncated body
        raise DataError(f"could not download {url}: {e!r}; {hint}") from e


def verify(url: str, path: Path, entry: Entry) -> int:
    """Refuse a file whose size or git blob id differs from `entry`.

    Args:
        url: where the file came from, naming it in the message.
        path: the file received.
        entry: its manifest entry (size and blob id).

    Returns:
        The file's size in bytes.

    Raises:
        DataError: the size (where the manifest records one) or the git blob id differs.
    """
    size = path.stat().st_size
    if entry.size is not None and size != entry.size:
        raise DataError(f"size mismatch for {url}: expected {entry.size} bytes, received {size}")
    blob = file_blob_sha1(path)
    if blob != entry.blob:
        raise DataError(f"blob id mismatch for {url}: expected {entry.blob}, received {blob}")
    return size


def download_akit(
    root: str | os.PathLike[str],
    release: str = "original",
    base_url: str = BASE_URL,
    trajectories: Iterable[int] = range(1, 14),
    timeout: float = 30.0,
    progress: bool = True,
) -> Path:
    """Download the missing files of an A-KIT release into root/TrajectoryN/.

    Files already there are kept as they are (not verified again), so an interrupted download resumes; nothing
    appears in root until every missing file has arrived and matched the manifest.

    Args:
        root: the data root to fill.
        release: "original" or "corrected" (RELEASES).
        base_url: a server holding <commit>/Data/TrajectoryN/.
        trajectories: the trajectories' numbers.
        timeout: how long a read may wait for data, s.
        progress: print a line per verified file to stderr.

    Returns:
        root.

    Raises:
        DataError: an unknown release or trajectory, a root that is a file or cannot be written beside, a failed
            download, or a file that does not match the manifest.
    """
    if release not in RELEASES:
        raise DataError(f"unknown A-KIT release {release!r}; known releases: {', '.join(RELEASES)}")
    root = Path(root)
    if root.exists() and not root.is_dir():  # before any download: the files could not be moved into it
        raise DataError(f"{root_name(root)} is a file, expected the folder to download A-KIT into "
                        "(it holds TrajectoryN/*.csv afterwards)")
    wanted = set(trajectories)
    entries = [e for e in load_manifest() if e.release == release]
    unknown = wanted - {_trajectory(e) for e in entries}
    if unknown:
        raise DataError(f"A-KIT {release} has no trajectory {sorted(unknown)}; it has 1 to 13")
    # Existing files are kept as they are (not re-verified), so an interrupted download resumes cheaply.
    todo = [e for e in entries if _trajectory(e) in wanted and not (root / _local_path(e)).exists()]
    if not todo:
        return root
    try:
        root.parent.mkdir(parents=True, exist_ok=True)  # root itself appears only with its first finished file
        # A sibling of root lies on the same file system, so the final moves are atomic renames.
        # absolute() so that a root of "." still gets a named sibling.
        tmp = Path(tempfile.mkdtemp(prefix=root.absolute().name + ".partial-", dir=root.absolute().parent))
    except OSError as err:  # e.g. a parent that is a file, or a read-only folder
        raise DataError(f"cannot download A-KIT into {root_name(root)}: cannot write in {root.absolute().parent} "
                        f"({err.strerror or err})") from None
    base_url = base_url.rstrip("/")
    width = len(str(len(todo)))
    try:
        for i, entry in enumerate(todo, 1):
            url = f"{base_url}/{RELEASES[release]}/{entry.path}"
            part = tmp / _local_path(entry)
            part.parent.mkdir(parents=True, exist_ok=True)
            fetch(url, part, timeout)
            size = verify(url, part, entry)
            if progress:
                line = f"[{i:>{width}}/{len(todo)}] {_local_path(entry)}  {_human(size)} ok"
                print(line, file=sys.stderr, flush=True)
        # Only now that every file verified does anything appear in root.
        for entry in todo:
            dest = root / _local_path(entry)
            dest.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp / _local_path(entry), dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return root


def main(argv: list[str] | None = None) -> int:
    """The command line, key=value like predict and export (see the module's docstring).

    Args:
        argv: the arguments; None: sys.argv[1:].

    Returns:
        The exit status: 0, or 2 after `error: ...` on stderr.
    """
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv, required=(),
                          optional=("root", "release", "base_url"), usage=__doc__)
        if args is None:
            return 0
        release = args.get("release") or "original"
        if release not in RELEASES:  # checked here too, so that the message names the option
            raise ConfigError(f"release={release}: unknown A-KIT release; expected one of {', '.join(RELEASES)}")
        root = download_akit(args.get("root") or default_root(), release=release,
                             base_url=args.get("base_url") or BASE_URL)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"A-KIT {release} release complete in {root}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
