"""What the loader trusts: a parse cache entry only when its sha256 matches its arrays and the files it was made
from, and only from a folder that no one but the user can write; the data files only when they are regular files.

Anything else is never used as data: an entry is parsed again from the CSV files (and rewritten), a folder that is
not private is skipped with one warning, a FIFO or a device in place of a file is named for what it is."""

from __future__ import annotations

import logging
import os
import shutil
import signal
import stat
from pathlib import Path

import numpy as np
import pytest

from dvl_deeponet.data import akit
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.cache import cache_distrust, entry_sha256, private_group
from dvl_deeponet.data.layout import COLUMNS, csv_path
from dvl_deeponet.errors import DataError

NOBODY = 65534  # a uid and gid of no one here (nobody / nogroup)


@pytest.fixture
def short5(akit_root, tmp_path) -> Path:
    """The first 30 s of trajectory 5: valid, and quick to parse many times."""
    root = tmp_path / "akit"
    (root / "Trajectory5").mkdir(parents=True)
    for sensor, rows in (("DVL", 31), ("IMU", 3100), ("GT", 31)):
        lines = csv_path(akit_root, 5, sensor).read_text().splitlines(keepends=True)
        csv_path(root, 5, sensor).write_text("".join(lines[: rows + 1]))
    return root


@pytest.fixture
def parses(monkeypatch) -> list[str]:
    """The sensors akit.read_csv parses from now on (none: the cache entry was used)."""
    calls, read = [], akit.read_csv

    def counted(path, sensor, *args):
        calls.append(sensor)
        return read(path, sensor, *args)

    monkeypatch.setattr(akit, "read_csv", counted)
    return calls


def assert_same(a: akit.Trajectory, b: akit.Trajectory) -> None:
    for name in ("dvl", "imu", "gt"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.origin == b.origin


def held(entry: Path) -> dict[str, np.ndarray]:
    with np.load(entry) as z:
        return {k: z[k] for k in z.files}


def fabricated(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The entry's arrays with the DVL velocities scaled by 1.5: plausible numbers that are not the files'."""
    dvl = arrays["dvl"].copy()
    dvl[:, 1:] *= 1.5
    return arrays | {"dvl": dvl}


def cache_records(caplog, level: int) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name.startswith("dvl_deeponet.data.") and r.levelno == level]


# --- entries: used only when their digests match ------------------------------------------------------------


def old_layout(entry: Path) -> None:
    """Fabricated arrays under the right key, as an entry held them before it carried digests."""
    arrays = fabricated(held(entry))
    np.savez(entry, **{k: arrays[k] for k in ("dvl", "imu", "gt", "source")})


def changed_arrays(entry: Path) -> None:
    np.savez(entry, **fabricated(held(entry)))


def changed_origin(entry: Path) -> None:
    np.savez(entry, **held(entry) | {"origin": np.array(5.0)})


def without(name: str):
    def drop(entry: Path) -> None:
        np.savez(entry, **{k: v for k, v in held(entry).items() if k != name})

    return drop


def other_source_bytes(entry: Path) -> None:
    """A self-consistent entry (its sha256 recomputed) of files with the same git blob ids but other bytes: what a
    SHA-1 collision of the files would give."""
    arrays = held(entry) | {"source_sha256": np.array("ab" * 96)}
    np.savez(entry, **arrays | {"sha256": np.array(entry_sha256(arrays))})


HOLDS = "ValueError: holds "  # the note on an entry without exactly the keys of one with digests
MISMATCH = "ValueError: its contents do not match the sha256 it records"
TAMPERED = {  # (how, what the debug note says)
    "fabricated arrays, old layout": (old_layout, HOLDS),
    "arrays changed after writing": (changed_arrays, MISMATCH),
    "origin changed after writing": (changed_origin, MISMATCH),
    "sha256 removed": (without("sha256"), HOLDS),
    "source sha256 removed": (without("source_sha256"), HOLDS),
    "source blob ids removed": (without("source"), HOLDS),
    "made from other bytes": (other_source_bytes, "ValueError: made from the files source_sha256=abab"),
}


@pytest.mark.parametrize("case", list(TAMPERED))
def test_a_tampered_entry_is_never_used_and_is_rewritten(short5, tmp_path, parses, caplog, case):
    cache = tmp_path / "cache"
    fresh = load_trajectory(short5, 5, cache)
    [entry] = cache.glob("*.npz")
    tamper, reason = TAMPERED[case]
    tamper(entry)
    parses.clear()
    with caplog.at_level(logging.DEBUG, logger="dvl_deeponet.data"):
        again = load_trajectory(short5, 5, cache)
    assert_same(again, fresh)
    assert sorted(parses) == sorted(COLUMNS)  # parsed from the CSV files
    [note] = cache_records(caplog, logging.DEBUG)
    assert note.startswith(f"parse cache entry {entry} is not used ({reason}")
    assert note.endswith("parsing the CSV files")
    assert cache_records(caplog, logging.WARNING) == []
    parses.clear()
    assert_same(load_trajectory(short5, 5, cache), fresh)  # the rewritten entry is sound and used
    assert parses == [] and list(cache.glob("*")) == [entry]


def test_an_entry_of_other_source_files_under_the_looked_up_name_is_not_used(short5, tmp_path, parses):
    """The files changed (a new key) and the old entry is put where the new key points: its sources differ."""
    cache = tmp_path / "cache"
    load_trajectory(short5, 5, cache)
    [old] = cache.glob("*.npz")
    dvl = csv_path(short5, 5, "DVL")
    header, first, *rest = dvl.read_text().splitlines()
    cells = first.split(",")
    dvl.write_text("\n".join([header, ",".join([cells[0], "2.5", *cells[2:]]), *rest]) + "\n")
    edited = load_trajectory(short5, 5, tmp_path / "fresh")
    looked_up = load_trajectory(short5, 5, cache)
    [new] = set(cache.glob("*.npz")) - {old}
    new.write_bytes(old.read_bytes())
    parses.clear()
    again = load_trajectory(short5, 5, cache)
    assert parses and again.dvl[0, 1] == 2.5
    assert_same(again, edited)
    assert_same(looked_up, edited)


# --- folders: used only when private ---------------------------------------------------------------------------


def forged_entry(short5: Path, tmp_path: Path, cache: Path) -> bytes:
    """A self-consistent entry (digests recomputed) of fabricated arrays at the name `cache` would be read under:
    what anyone who can write the folder can make. Made in a private folder, then copied in."""
    private = tmp_path / "private"
    load_trajectory(short5, 5, private)
    [entry] = private.glob("*.npz")
    arrays = fabricated(held(entry))
    arrays["sha256"] = np.array(entry_sha256(arrays))
    np.savez(entry, **arrays)
    cache.mkdir(parents=True, exist_ok=True)
    shutil.copy(entry, cache / entry.name)
    return (cache / entry.name).read_bytes()


def skipped_with_one_warning(short5, tmp_path, cache: Path, parses, caplog, reason: str) -> None:
    """Two loads from `cache`: both parse the CSV files, one warning giving `reason`, the folder left as it was."""
    forged = forged_entry(short5, tmp_path, cache)
    expected = load_trajectory(short5, 5, tmp_path / "reference")
    parses.clear()
    with caplog.at_level(logging.WARNING, logger="dvl_deeponet.data"):
        first, second = load_trajectory(short5, 5, cache), load_trajectory(short5, 5, cache)
    assert_same(first, expected)
    assert_same(second, expected)
    assert sorted(parses) == sorted([*COLUMNS] * 2)
    [warning] = cache_records(caplog, logging.WARNING)
    assert warning.startswith(f"parse cache {cache} is {reason}: going on without it, parsing the CSV files")
    [entry] = cache.iterdir()
    assert entry.read_bytes() == forged  # neither read nor rewritten


def test_a_forged_entry_with_matching_digests_is_used_from_a_private_folder(short5, tmp_path, parses):
    """What makes the folder check necessary: the digests catch changes, not a writer who recomputes them."""
    cache = tmp_path / "cache"
    forged_entry(short5, tmp_path, cache)
    cache.chmod(0o700)
    parses.clear()
    loaded = load_trajectory(short5, 5, cache)
    assert parses == [] and not np.array_equal(loaded.dvl, load_trajectory(short5, 5, tmp_path / "fresh").dvl)


def needs_root() -> None:
    if os.geteuid() != 0:
        pytest.skip("giving a folder to another user or group needs root")


@pytest.mark.parametrize("mode", [0o757, 0o1757, 0o703], ids=lambda mode: f"{mode:04o}")
def test_a_folder_others_can_write_is_skipped(short5, tmp_path, parses, caplog, mode):
    """Sticky or not: a folder others can write is not private (they can put an entry under a name not yet used)."""
    cache = tmp_path / "cache"
    cache.mkdir()
    cache.chmod(mode)
    skipped_with_one_warning(short5, tmp_path, cache, parses, caplog, f"writable by others (mode {mode:04o})")


@pytest.mark.parametrize(("mode", "writers"), [(0o777, f"group {NOBODY} and others"), (0o770, f"group {NOBODY}")],
                         ids=["0777", "0770"])
def test_a_folder_its_group_can_write_is_skipped(short5, tmp_path, parses, caplog, mode, writers):
    needs_root()
    cache = tmp_path / "cache"
    cache.mkdir()
    os.chown(cache, -1, NOBODY)
    cache.chmod(mode)
    skipped_with_one_warning(short5, tmp_path, cache, parses, caplog, f"writable by {writers} (mode {mode:04o})")


def test_a_folder_of_another_user_is_skipped(short5, tmp_path, parses, caplog):
    needs_root()
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o755)
    os.chown(cache, NOBODY, NOBODY)
    skipped_with_one_warning(short5, tmp_path, cache, parses, caplog,
                             f"owned by uid {NOBODY}, not by you (uid {os.geteuid()})")


def test_a_folder_inside_one_others_can_write_is_skipped(short5, tmp_path, parses, caplog):
    """Anyone could rename the cache folder away and put their own in its place."""
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    cache = shared / "cache"
    cache.mkdir(mode=0o700)
    skipped_with_one_warning(short5, tmp_path, cache, parses, caplog,
                             f"inside {shared}, which is writable by others (mode 0777) and could get another "
                             "folder in its place")


def test_a_private_folder_inside_a_sticky_shared_one_is_used(short5, tmp_path, parses, caplog):
    """/tmp's case: the sticky bit keeps others from renaming what is the user's."""
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o1777)
    cache = shared / "cache"
    with caplog.at_level(logging.WARNING, logger="dvl_deeponet.data"):
        load_trajectory(short5, 5, cache)
        parses.clear()
        load_trajectory(short5, 5, cache)
    assert parses == [] and cache_records(caplog, logging.WARNING) == []


def test_a_folder_of_the_users_private_group_is_used(short5, tmp_path, parses):
    """umask 002 with user private groups makes folders group-writable by the user's own group only."""
    if not private_group(os.getegid(), os.geteuid()):
        pytest.skip("the user's primary group is not a private group here")
    cache = tmp_path / "cache"
    cache.mkdir()
    os.chown(cache, -1, os.getegid())
    cache.chmod(0o770)
    load_trajectory(short5, 5, cache)
    parses.clear()
    load_trajectory(short5, 5, cache)
    assert parses == []


def test_new_cache_folders_are_made_private(short5, tmp_path):
    previous = os.umask(0o002)  # what would leave them group-writable
    try:
        load_trajectory(short5, 5, tmp_path / "a" / "b" / "cache")
    finally:
        os.umask(previous)
    for folder in (tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "cache"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    assert cache_distrust(tmp_path / "a" / "b" / "cache") is None


# --- files: regular files only, never opened when they are not ---------------------------------------------


@pytest.fixture
def no_hang():
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""
    def fail(*_):
        raise TimeoutError("the loader blocked")

    previous = signal.signal(signal.SIGALRM, fail)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


def fifo(path: Path) -> str:
    os.mkfifo(path)
    return "is a FIFO (named pipe), not a regular file"


def zero_device(path: Path) -> str:
    path.symlink_to("/dev/zero")
    return "is a symlink to /dev/zero, a character device, not a regular file"


def folder(path: Path) -> str:
    path.mkdir()
    return "is a folder, not a regular file"


def dangling(path: Path) -> str:
    target = path.parent / "gone.csv"
    path.symlink_to(target)
    return f"is a symlink to {target}, which does not exist"


NOT_FILES = {"FIFO": fifo, "symlink to /dev/zero": zero_device, "folder": folder, "dangling symlink": dangling}


@pytest.mark.parametrize("sensor", ["DVL", "IMU"])
@pytest.mark.parametrize("case", list(NOT_FILES))
def test_a_data_file_that_is_no_regular_file_is_named_for_what_it_is(short5, tmp_path, no_hang, case, sensor):
    path = csv_path(short5, 5, sensor)
    path.unlink()
    what = NOT_FILES[case](path)
    with pytest.raises(DataError) as err:
        load_trajectory(short5, 5, tmp_path / "cache")
    assert str(err.value) == f"{path}: {what} (expected the {sensor} file of trajectory 5)"
    assert not (tmp_path / "cache").exists()
