"""The BeamsNet authors' released weights (github.com/ansfl/BeamsNet, code/ at a pinned commit), fetched and verified.

`released_weights("BeamsNetV1")` is the local path of BeamsNetV1.pkl: in `folder` if given, else in
$DVL_DEEPONET_BEAMSNET if set (no fallback then), else in the per-user cache
~/.cache/dvl-deeponet/beamsnet/<commit>/, downloaded there when missing. Every file is checked against the git
blob id pinned here before its path is returned; `model.pretrained=released` (models/beamsnet.py) reads it.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import platformdirs

from ..data.download import fetch, verify
from ..data.manifest import Entry
from ..errors import DataError

log = logging.getLogger(__name__)

ENV_WEIGHTS = "DVL_DEEPONET_BEAMSNET"
COMMIT = "56c196239d5f379efb19348f9bada509d8d3d4dc"  # ansfl/BeamsNet, 24 Jul 2022: the weights of the paper
BASE_URL = "https://raw.githubusercontent.com/ansfl/BeamsNet"
# file in code/ -> (git blob id, bytes): `git hash-object` and the size of the files at COMMIT
PINNED = {
    "BeamsNetV1.pkl": ("21cc3d1179ac9dca2e5cd3c14905b44f13a5c024", 3030529),
    "BeamsNetV2.pkl": ("04f98e467faf1c28c080bf802df0fce1ba4377e4", 4303),
}
FILES = " and ".join(PINNED)
HINT = (f"to work offline, set {ENV_WEIGHTS} to a folder holding {FILES} "
        f"(github.com/ansfl/BeamsNet, folder code/ at commit {COMMIT[:7]})")


def default_cache() -> Path:
    """The per-user folder of the fetched weights, beside the A-KIT default root and the parse cache."""
    return Path(platformdirs.user_cache_dir("dvl-deeponet")) / "beamsnet" / COMMIT  # keyed by commit: never stale


def released_weights(name: str, folder: str | os.PathLike[str] | None = None, base_url: str = BASE_URL,
                     timeout: float = 30.0) -> Path:
    """The verified local path of a released BeamsNet weights file, fetched if needed.

    Args:
        name: BeamsNetV1 or BeamsNetV2, .pkl optional.
        folder: a folder holding the user's own copy, used or refused, never replaced by a download; None:
            $DVL_DEEPONET_BEAMSNET if set (no fallback then), else the per-user cache (`default_cache`).
        base_url: the server holding <commit>/code/<file>.
        timeout: how long a read may wait for data, s.

    Returns:
        The file's path, its git blob id checked against PINNED.

    Raises:
        DataError: an unknown name, $DVL_DEEPONET_BEAMSNET set but empty, a folder without the file, a file that
            does not match its pinned blob id, or a failed download.
    """
    file = name if name.endswith(".pkl") else f"{name}.pkl"
    if file not in PINNED:
        raise DataError(f"no released BeamsNet weights named {name!r}; the authors released {FILES}")
    where = ""
    if folder is None and (env := os.environ.get(ENV_WEIGHTS)) is not None:
        if not env.strip():
            raise DataError(f"${ENV_WEIGHTS} is set to an empty string, expected a folder holding {FILES}; "
                            f"unset it to fetch them into {default_cache()}")
        folder, where = env, f" (${ENV_WEIGHTS})"
    if folder is not None:  # the user's own copy: used or refused, never silently replaced by a download
        path = Path(folder) / file
        if not path.is_file():
            raise DataError(f"{folder}{where} holds no {file}: expected a folder with the authors' released "
                            f"{FILES} (github.com/ansfl/BeamsNet, folder code/ at commit {COMMIT[:7]})")
        return checked(path, file, f"replace it with the file of commit {COMMIT[:7]}")
    path = default_cache() / file
    if path.is_file():
        return checked(path, file, "delete it to download it again")
    return download(file, path.parent, base_url, timeout)


def checked(path: Path, file: str, advice: str) -> Path:
    """`path`, if it holds the pinned content of `file`.

    Args:
        path: the local file.
        file: its name in PINNED.
        advice: what to do about a mismatch, ending the message.

    Returns:
        `path`.

    Raises:
        DataError: naming the file and both blob ids (or sizes).
    """
    try:
        verify(str(path), path, entry(file))
    except DataError as err:
        raise DataError(f"{err}: not the authors' released {file} ({advice})") from None
    return path


def download(file: str, cache: Path, base_url: str, timeout: float) -> Path:
    """Fetch `file` of COMMIT into `cache`; only a verified file gets its final name.

    Args:
        file: its name in PINNED.
        cache: the folder to fetch it into.
        base_url: the server holding <commit>/code/<file>.
        timeout: how long a read may wait for data, s.

    Returns:
        cache/file.

    Raises:
        DataError: the folder cannot be written, the download fails, or the file does not match its pinned blob
            id (nothing is then left in `cache`).
    """
    url = f"{base_url.rstrip('/')}/{COMMIT}/code/{file}"
    try:
        cache.mkdir(parents=True, exist_ok=True)
        # In the cache folder itself, so the final move is an atomic rename on the same file system.
        handle, name = tempfile.mkstemp(prefix=f"{file}.partial-", dir=cache)
    except OSError as err:  # e.g. a read-only home or a cache path that is a file
        raise DataError(f"cannot download {file} into {cache} ({err.strerror or err}); {HINT}") from None
    os.close(handle)
    part = Path(name)
    try:
        fetch(url, part, timeout, hint=HINT)
        try:
            verify(url, part, entry(file))
        except DataError as err:
            raise DataError(f"{err}: not the authors' released {file}, nothing was written to {cache}") from None
        os.replace(part, cache / file)
    finally:
        part.unlink(missing_ok=True)  # a failed or refused download leaves nothing behind
    log.info("fetched %s into %s", url, cache)
    return cache / file


def entry(file: str) -> Entry:
    """The pinned file as a manifest entry, the form download.verify checks.

    Args:
        file: its name in PINNED.

    Returns:
        Its Entry (release "beamsnet", COMMIT, code/<file>, blob id and size).
    """
    blob, size = PINNED[file]
    return Entry(release="beamsnet", commit=COMMIT, path=f"code/{file}", blob=blob, size=size)
