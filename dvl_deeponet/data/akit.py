"""Read, validate, cache and synchronise the A-KIT trajectories (ROOT/TrajectoryN/{DVL,IMU,GT}_trajectoryN.csv)."""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import platformdirs

from ..errors import DataError
from .cache import default_cache_dir, entry_path, read_cache, trusted_cache, write_cache
from .csvfile import Table, read_bytes, read_table
from .intervals import authors_intervals, imu_intervals
from .layout import (
    COLUMNS,
    COVERAGE_SLACK_S,
    ENV_ROOT,
    IMU_RAW_SAMPLES,
    N_TRAJECTORIES,
    covers,
    csv_path,
    resolve_checks,
)
from .manifest import git_blob_sha1, release_of_blob
from .validate import validate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Trajectory:
    """One A-KIT trajectory as parsed arrays; GT columns follow the corrected release's meaning.

    Every time column is seconds since the first DVL epoch, so nothing downstream depends on the clock the vehicle
    stamped (UNIX time, a mission clock).

    Args:
        id: the trajectory's number (1..13 for A-KIT).
        dvl: (N, 4): t (s), v_x, v_y, v_z (body frame, m/s).
        imu: (M, 7): t (s), f_x, f_y, f_z (m/s^2), w_x, w_y, w_z (rad/s).
        gt: (N_gt, 10): t (s), lon, lat (rad), alt (m), v_N, v_E, v_D (m/s), roll, pitch, yaw (rad).
        digest: sha1 over the git blob ids of its three files: what the data was, byte for byte.
        release: the A-KIT release its GT file comes from (manifest), or unknown.
        files: {sensor: CSV path}, named by the errors of later checks; None for a trajectory not read from files.
        origin: the files' clock time (s, float64) of t = 0; a time on the files' clock is origin + t (A-KIT's
            files start at 0 s, where origin is 0).
    """

    id: int
    dvl: np.ndarray  # (N, 4): t, v_x, v_y, v_z (body frame, m/s)
    imu: np.ndarray  # (M, 7): t, f_x, f_y, f_z (m/s^2), w_x, w_y, w_z (rad/s)
    gt: np.ndarray  # (N_gt, 10): t, lon, lat, alt, v_N, v_E, v_D, roll, pitch, yaw
    digest: str = ""  # sha1 over the git blob ids of its three files: what the data was, byte for byte
    release: str = "unknown"  # the A-KIT release its GT file comes from (manifest), or unknown
    files: Mapping[str, Path] | None = None  # {sensor: CSV path}, named by the errors of later checks
    # The files' clock time (s, float64) of t = 0: every time column above is seconds since the first DVL epoch,
    # so nothing downstream depends on the clock the vehicle stamped (UNIX time, a mission clock); a time on the
    # files' clock is origin + t (A-KIT's files start at 0 s, where origin is 0).
    origin: float = 0.0

    @property
    def t(self) -> np.ndarray:
        """The DVL epochs' times t_k (N,), s since the first epoch."""
        return self.dvl[:, 0]

    @property
    def velocity(self) -> np.ndarray:
        """The recorded DVL velocity (N, 3), body frame, m/s."""
        return self.dvl[:, 1:4]

    def imu_mean(self, interval: str = "previous") -> np.ndarray:
        """u_k: the mean IMU sample over each DVL interval (eq. 12).

        Args:
            interval: "previous": over (t_{k-1}, t_k] (eq. 12); "authors": over [t_{k-1}, t_k) and, for k = 0,
                [t_0, t_1), as the authors' released notebooks take it.

        Returns:
            (N, 6): acc xyz (m/s^2), gyro xyz (rad/s).
        """
        start, end = self.intervals() if interval == "previous" else authors_intervals(self.t, self.imu[:, 0])
        csum = np.concatenate([np.zeros((1, 6)), np.cumsum(self.imu[:, 1:], axis=0)])
        return (csum[end] - csum[start]) / (end - start)[:, None]

    def imu_raw(self, n: int = IMU_RAW_SAMPLES) -> np.ndarray:
        """The n raw IMU samples up to and including t_k for each DVL epoch.

        Before the n-th IMU sample the window is padded with the first sample (only the first
        DVL epoch is affected at 100 Hz).

        Args:
            n: the samples per epoch.

        Returns:
            (N, n, 6): acc xyz (m/s^2), gyro xyz (rad/s), oldest first.
        """
        _, end = self.intervals()
        idx = np.clip(end[:, None] - n + np.arange(n)[None, :], 0, None)
        return self.imu[idx, 1:]

    def intervals(self) -> tuple[np.ndarray, np.ndarray]:
        """Index range [start, end) of the IMU samples in each interval (t_{k-1}, t_k].

        Returns:
            (start, end), each (N,) indices into `imu`.
        """
        return imu_intervals(self.t, self.imu[:, 0])

    def read_imu(self) -> Trajectory:
        """The trajectory with only the IMU samples imu_mean and imu_raw read (both give the same values on it)."""
        start, end = self.intervals()
        first = min(int(start[0]), max(int(end[0]) - IMU_RAW_SAMPLES, 0))
        return replace(self, imu=self.imu[first:int(end[-1])])

    def file(self, sensor: str) -> str:
        """The CSV file of `sensor` for a message (or what it is, for a trajectory not read from files).

        Args:
            sensor: "DVL", "IMU" or "GT".

        Returns:
            The file's path, or e.g. "the DVL data of trajectory 4".
        """
        return str(self.files[sensor]) if self.files else f"the {sensor} data of trajectory {self.id}"


def interpolate(t: np.ndarray, source_t: np.ndarray, values: np.ndarray, what: str, needed: str) -> np.ndarray:
    """`values` sampled at source_t, interpolated linearly at the times t.

    Args:
        t: the times to interpolate at (s).
        source_t: the samples' times (s), increasing.
        values: (n, c), the samples.
        what: what the samples are, for the message (e.g. "the GT of trajectory 4").
        needed: what the times t are, for the message (e.g. "the scored DVL epochs").

    Returns:
        (len(t), c), each column interpolated by np.interp.

    Raises:
        DataError: where np.interp would hold an end value silently: t more than COVERAGE_SLACK_S outside
            source_t ("`what` spans ..., expected it to cover `needed` ...").
    """
    if len(t) and not covers(source_t, t, COVERAGE_SLACK_S):
        raise DataError(f"{what} spans {source_t[0]:.3f}-{source_t[-1]:.3f} s, expected it to cover {needed} "
                        f"{t[0]:.3f}-{t[-1]:.3f} s (to within {COVERAGE_SLACK_S:g} s at either end)")
    return np.stack([np.interp(t, source_t, values[:, c]) for c in range(values.shape[1])], axis=1)


def default_root() -> Path:
    """The data root: $DVL_DEEPONET_DATA if set, else a per-user cache folder.

    Returns:
        The root's path (not checked; check_root does).

    Raises:
        DataError: $DVL_DEEPONET_DATA is set to an empty string.
    """
    env = os.environ.get(ENV_ROOT)
    if env is None:
        return Path(platformdirs.user_cache_dir("dvl-deeponet")) / "akit"
    if not env.strip():
        raise DataError(f"${ENV_ROOT} is set to an empty string, expected the path of an A-KIT folder "
                        f"(ROOT/TrajectoryN/*.csv); unset it to use the per-user folder "
                        f"{platformdirs.user_cache_dir('dvl-deeponet')}/akit")
    return Path(env)


def root_name(root: Path) -> str:
    """`root` for a message, with where it came from when that was $DVL_DEEPONET_DATA.

    Args:
        root: the data root.

    Returns:
        The path, followed by "($DVL_DEEPONET_DATA)" when the variable holds it.
    """
    return f"{root} (${ENV_ROOT})" if os.environ.get(ENV_ROOT) == str(root) else str(root)


def check_root(root: Path) -> None:
    """Check that root is a folder holding A-KIT trajectory folders.

    Args:
        root: the data root.

    Raises:
        DataError: saying what it is instead: missing, a file, or a folder without TrajectoryN/ (naming what it
            holds).
    """
    layout = f"the A-KIT layout ROOT/TrajectoryN/{{DVL,IMU,GT}}_trajectoryN.csv, N = 1..{N_TRAJECTORIES}"
    name = root_name(root)
    if not root.exists():
        raise DataError(f"data root {name} does not exist (expected {layout})")
    if not root.is_dir():
        raise DataError(f"data root {name} is a file, not a folder (expected a folder with {layout})")
    if not any((root / f"Trajectory{i}").is_dir() for i in range(1, N_TRAJECTORIES + 1)):
        held = sorted(p.name for p in root.iterdir())
        shown = ", ".join(held[:5]) + (f" and {len(held) - 5} more" if len(held) > 5 else "") if held else "nothing"
        raise DataError(f"data root {name} is a folder without A-KIT trajectories: it holds {shown} "
                        f"(expected {layout})")


def load_trajectories(root: Path, ids, cache_dir: Path | None = None,
                      checks: Mapping | None = None) -> dict[int, Trajectory]:
    """Read (or take from the parse cache) the trajectories `ids` under root, checked with data.checks.

    Args:
        root: the data root (ROOT/TrajectoryN/*.csv).
        ids: the trajectories' numbers.
        cache_dir: the parse cache folder; None: the per-user default (cache.default_cache_dir).
        checks: data.checks; None: the defaults.

    Returns:
        {number: Trajectory}, in the order of `ids`.

    Raises:
        DataError: the root or a file is missing or fails a check (load_trajectory).
        ConfigError: a value of data.checks is not a positive finite number.
    """
    root = Path(root)
    check_root(root)
    checks = resolve_checks(checks)
    return {i: load_trajectory(root, i, cache_dir, checks) for i in ids}


def load_trajectory(root: Path, traj: int, cache_dir: Path | None = None,
                    checks: Mapping | None = None) -> Trajectory:
    """One trajectory, parsed once (the cache is keyed by the git blob ids of its three files), always validated.

    Its times are seconds since its first DVL epoch (`Trajectory.origin` on the files' clock), float64, taken on
    the decimals as written (csvfile.Table.relative). Cache entry and CSV files pass the same `validate`, so a
    tightened check stops with the CSV file named even when the trajectory is cached. The cache is used only from a
    folder that only the user can write (`cache_distrust`), and an entry only when its sha256 matches its arrays and
    the files it was made from (`read_cache`).

    Args:
        root: the data root.
        traj: the trajectory's number.
        cache_dir: the parse cache folder; None: the per-user default.
        checks: data.checks; None: the defaults.

    Returns:
        The Trajectory, its GT in the corrected release's meaning (`corrected_gt`).

    Raises:
        DataError: the trajectory folder or a file is missing or unreadable, or the data fails `validate`.
    """
    checks = resolve_checks(checks)
    folder = Path(root) / f"Trajectory{traj}"
    if not folder.is_dir():
        raise DataError(f"{folder}: trajectory folder is missing (expected {N_TRAJECTORIES} folders Trajectory1..)")
    paths = {s: csv_path(root, traj, s) for s in COLUMNS}
    # Read once: the bytes hashed are the bytes parsed (a file rewritten meanwhile cannot mix into one entry).
    data = {s: read_bytes(p, f"the {s} file of trajectory {traj}") for s, p in paths.items()}
    blobs = {s: git_blob_sha1(data[s]) for s in COLUMNS}
    blob_ids = "".join(blobs[s] for s in COLUMNS)
    source = {"source": blob_ids, "source_sha256": "".join(hashlib.sha256(data[s]).hexdigest() for s in COLUMNS)}
    digest = hashlib.sha1(blob_ids.encode()).hexdigest()
    cache = Path(cache_dir or default_cache_dir())
    cache_file = entry_path(cache, traj, blob_ids)
    release = release_of_blob().get(blobs["GT"], "unknown")
    use_cache = trusted_cache(cache)
    entry = read_cache(cache_file, source) if use_cache else None
    if entry is not None:
        try:  # an entry passes the checks the files do (e.g. a tightened data.checks): else the files are read
            validate(entry[0], paths, checks, release, entry[1])
        except DataError as err:
            log.debug("parse cache entry %s is not used (%s): parsing the CSV files", cache_file, err)
            entry = None
    if entry is None:
        arrays, origin = parse_files(paths, data)
        validate(arrays, paths, checks, release, origin)  # before caching: nothing is cached from a bad file
        if use_cache:
            write_cache(cache_file, source, arrays, origin)
    else:
        arrays, origin = entry
    return Trajectory(traj, arrays["DVL"], arrays["IMU"], corrected_gt(arrays["GT"], release), digest, release,
                      paths, origin)


def parse_files(paths: dict[str, Path], data: dict[str, bytes]) -> tuple[dict[str, np.ndarray], float]:
    """The three files parsed, every time as seconds since the first DVL epoch as written.

    Args:
        paths: {sensor: CSV path}, named by the messages.
        data: {sensor: the file's bytes}.

    Returns:
        ({sensor: (rows, columns) float64}, that first epoch on the files' clock, float64; 0 for a DVL file
        without rows, which `validate` refuses).

    Raises:
        DataError: a file that is not a CSV of its sensor's columns with a finite number in every cell.
    """
    tables = {s: read_csv(p, s, data[s]) for s, p in paths.items()}
    dvl = tables["DVL"]
    if not dvl.times:
        return {s: table.values for s, table in tables.items()}, 0.0
    origin = float(dvl.values[0, 0])
    return {s: table.relative(dvl.times[0], origin) for s, table in tables.items()}, origin


def corrected_gt(gt: np.ndarray, release: str) -> np.ndarray:
    """GT in the corrected release's meaning: the original swaps the Longitude/Latitude headers and negates pitch.

    Args:
        gt: (N_gt, 10), the GT file's columns as written.
        release: the release the GT file comes from ("original", "corrected" or "unknown").

    Returns:
        `gt` itself for any release but the original; for it, a copy with longitude and latitude swapped and the
        pitch negated.
    """
    if release != "original":
        return gt
    gt = gt.copy()
    gt[:, [1, 2]] = gt[:, [2, 1]]
    gt[:, 8] *= -1.0
    return gt


def read_csv(path: Path, sensor: str, data: bytes | None = None) -> Table:
    """Parse one sensor file (csvfile.read_table): its columns COLUMNS[sensor].

    Args:
        path: the CSV file.
        sensor: "DVL", "IMU" or "GT".
        data: the file's bytes; None: read from `path`.

    Returns:
        The parsed Table.

    Raises:
        DataError: another header, or a cell that is not a finite number.
    """
    return read_table(path, COLUMNS[sensor], data)


