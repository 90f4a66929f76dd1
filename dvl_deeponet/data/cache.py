"""The parse cache: a trajectory's arrays as parsed, in an .npz per trajectory under a folder of the user's own.

The cache is trusted local state and treated so: an entry holds the sha256 of its arrays and of the source files it
was made from, checked on read (any mismatch: the CSV files are parsed again and the entry rewritten), and a folder
that is not private to the user is neither read nor written (`trusted_cache`). The files stay the truth: an entry
passes the same checks as the files (data.akit.validate).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import platformdirs

log = logging.getLogger(__name__)
SENSORS = ("DVL", "IMU", "GT")
# 3: entries hold the arrays as in the files (the original release's GT not yet corrected) with times relative to the
# first DVL epoch, that epoch on the files' clock, the sha256 of the three files and one over the whole entry.
CACHE_VERSION = "3"
ENTRY_KEYS = ("dvl", "imu", "gt", "origin", "source", "source_sha256")  # and "sha256", over these
_SKIPPED: set[Path] = set()  # cache folders already warned about (unwritable or not private): one warning each


def default_cache_dir() -> Path:
    """The per-user parse cache folder, beside the default A-KIT root (platformdirs' user cache)."""
    return Path(platformdirs.user_cache_dir("dvl-deeponet")) / "parsed"


def entry_path(folder: Path, traj: int, blob_ids: str) -> Path:
    """Where the entry of one trajectory made from given files is.

    Keyed by the files' blob ids and CACHE_VERSION, so an edited file or another format never meets an old entry.

    Args:
        folder: the parse cache folder.
        traj: the trajectory's number.
        blob_ids: the git blob ids of its three files, concatenated in SENSORS order.

    Returns:
        folder/trajectoryN-<sha1 of CACHE_VERSION and the blob ids>.npz.
    """
    key = hashlib.sha1((CACHE_VERSION + blob_ids).encode()).hexdigest()
    return folder / f"trajectory{traj}-{key}.npz"


def trusted_cache(folder: Path) -> bool:
    """Whether the parse cache folder may be read and written.

    A cache entry is used as data, so a folder that others can write (or own) is skipped, with one warning per
    folder, and the CSV files are parsed instead.

    Args:
        folder: the parse cache folder.

    Returns:
        True when `cache_distrust` finds nothing against it.
    """
    reason = cache_distrust(folder)
    if reason is None:
        return True
    if folder not in _SKIPPED:
        _SKIPPED.add(folder)
        log.warning("parse cache %s is %s: going on without it, parsing the CSV files (its entries are used as data: "
                    "set data.cache_dir to a folder only you can write, or make this one yours and chmod go-w it)",
                    folder, reason)
    return False


def cache_distrust(folder: Path) -> str | None:
    """Why `folder` (the parse cache) is not private to the user.

    Not private: owned by another user, or writable by others or by a group not the user's own
    (st_mode & (S_IWGRP | S_IWOTH)), or inside a folder of the user's that others could write without the
    sticky bit (they could put another folder in its place).

    Args:
        folder: the parse cache folder (links resolved).

    Returns:
        The reason, for the warning; None when it is private, does not exist yet (it is created 0700), cannot be
        looked at (writing the entry then fails and says so), or the system has no POSIX owners (Windows).
    """
    if not hasattr(os, "geteuid"):
        return None
    uid = os.geteuid()
    real = Path(os.path.realpath(folder))
    try:
        info = os.stat(real)
    except FileNotFoundError:
        info = None
    except OSError:  # e.g. under a file: writing the entry fails and says so
        return None
    if info is not None:
        if info.st_uid != uid:
            return f"owned by uid {info.st_uid}, not by you (uid {uid})"
        if writers := other_writers(info, uid):
            return f"writable by {writers} (mode {stat.S_IMODE(info.st_mode):04o})"
    for parent in real.parents:
        try:
            info = os.stat(parent)
        except OSError:
            continue  # not created yet
        if info.st_uid == uid and not info.st_mode & stat.S_ISVTX and (writers := other_writers(info, uid)):
            return (f"inside {parent}, which is writable by {writers} (mode {stat.S_IMODE(info.st_mode):04o}) "
                    "and could get another folder in its place")
    return None


def other_writers(info: os.stat_result, uid: int) -> str:
    """Who besides the user may write a file of this stat.

    A group-writable file of the user's private group (named as the user, no other member: the user-private-group
    convention that umask 002 relies on) has no other writer.

    Args:
        info: the file's os.stat result.
        uid: the user's id.

    Returns:
        'others', 'group <gid>', both joined by ' and ', or ''.
    """
    writers = []
    if info.st_mode & stat.S_IWGRP and not private_group(info.st_gid, uid):
        writers.append(f"group {info.st_gid}")
    if info.st_mode & stat.S_IWOTH:
        writers.append("others")
    return " and ".join(writers)


def private_group(gid: int, uid: int) -> bool:
    """Whether group gid is the user's private group: the user's primary group, of the user's name, no other member.

    Args:
        gid: the group's id.
        uid: the user's id.

    Returns:
        True for that group; False otherwise, and where the user or group is unknown or the system has no pwd and
        grp (Windows).
    """
    try:
        import grp
        import pwd

        user, group = pwd.getpwuid(uid), grp.getgrgid(gid)
    except (ImportError, KeyError):
        return False
    return gid == user.pw_gid and group.gr_name == user.pw_name and set(group.gr_mem) <= {user.pw_name}


def entry_sha256(held: Mapping[str, np.ndarray]) -> str:
    """sha256 over a cache entry's ENTRY_KEYS: each one's name, dtype, shape and bytes, in that order.

    Args:
        held: the entry's arrays by name: the arrays, the first DVL epoch on the files' clock, the files' git blob
            ids and sha256 (other names are not hashed).

    Returns:
        The hex digest, CACHE_VERSION included.
    """
    digest = hashlib.sha256(f"dvl-deeponet parse cache {CACHE_VERSION}".encode())
    for name in ENTRY_KEYS:
        array = np.ascontiguousarray(held[name])
        digest.update(f"{name}:{array.dtype.str}:{array.shape}:".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def read_cache(cache_file: Path, source: dict[str, str]) -> tuple[dict[str, np.ndarray], float] | None:
    """The arrays and clock origin of a cache entry, if it may be used.

    It may be used when it holds exactly ENTRY_KEYS and its sha256, its sha256 matches them, and it was made from
    the files `source`. The caller validates the arrays as it validates the files.

    Args:
        cache_file: the entry (`entry_path`).
        source: {"source": the files' git blob ids, "source_sha256": their sha256}, as the entry must record them.

    Returns:
        ({sensor: array}, the first DVL epoch on the files' clock); None: parse the CSV files (again), for a
        missing entry or anything wrong with it.
    """
    try:
        with np.load(cache_file) as entry:  # allow_pickle=False: an object array is refused, never unpickled
            held = {name: entry[name] for name in entry.files}
        if sorted(held) != sorted([*ENTRY_KEYS, "sha256"]):
            raise ValueError(f"holds {sorted(held)}, expected {sorted([*ENTRY_KEYS, 'sha256'])}")
        if not hmac.compare_digest(str(held["sha256"]), entry_sha256(held)):
            raise ValueError("its contents do not match the sha256 it records (changed after it was written)")
        for name, expected in source.items():
            if str(held[name]) != expected:  # e.g. an entry copied from other files
                raise ValueError(f"made from the files {name}={held[name]}, expected {expected}")
        origin = held["origin"]
        if origin.dtype != np.float64 or origin.shape != ():
            raise ValueError(f"origin is a {origin.dtype} array of shape {origin.shape}, expected one float64")
        return {s: held[s.lower()] for s in SENSORS}, float(origin)
    except FileNotFoundError:
        return None
    # The cache is an optimisation and the CSV files are the truth: whatever is wrong with an entry
    # (BadZipFile, zlib.error, EOFError, a missing array, a digest that does not match...), it is never used: the
    # files are parsed again and the entry rewritten.
    except Exception as err:
        log.debug("parse cache entry %s is not used (%s: %s): parsing the CSV files", cache_file,
                  type(err).__name__, err)
        return None


def write_cache(cache_file: Path, source: dict[str, str], arrays: dict[str, np.ndarray], origin: float) -> None:
    """Cache validated arrays with their clock origin, the files they come from and the sha256 over all of it.

    An unwritable folder is skipped with one warning.

    Args:
        cache_file: the entry (`entry_path`).
        source: {"source": the files' git blob ids, "source_sha256": their sha256}.
        arrays: {sensor: array} as in the files, times in s since the first DVL epoch.
        origin: that epoch on the files' clock (s).
    """
    held = {s.lower(): values for s, values in arrays.items()} | {
        "origin": np.array(origin, dtype=np.float64), **{name: np.array(value) for name, value in source.items()}}
    try:
        write_atomic(cache_file, **held, sha256=np.array(entry_sha256(held)))
    except OSError as err:
        folder = cache_file.parent
        if folder not in _SKIPPED:
            _SKIPPED.add(folder)
            log.warning("parse cache %s cannot be written (%s): going on without it (set data.cache_dir to a "
                        "writable folder to parse the CSV files only once)", folder, err.strerror or err)


def write_atomic(path: Path, **arrays: np.ndarray) -> None:
    """Write an .npz so that a reader never sees a partial file (rename is atomic).

    Missing folders are made 0700, so that the cache stays private (cache_distrust).

    Args:
        path: the .npz file.
        **arrays: its arrays by name.
    """
    for folder in reversed([path.parent, *path.parent.parents]):
        if not folder.exists():
            folder.mkdir(mode=0o700, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
