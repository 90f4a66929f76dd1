"""Read, validate, cache and synchronise the A-KIT trajectories (ROOT/TrajectoryN/{DVL,IMU,GT}_trajectoryN.csv)."""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import platformdirs

from ..errors import DataError
from .manifest import file_blob_sha1, release_of_blob

N_TRAJECTORIES = 13
ENV_ROOT = "DVL_DEEPONET_DATA"

COLUMNS = {
    "DVL": ["Time [s]", "DVL X [m/s]", "DVL Y [m/s]", "DVL Z [m/s]"],
    "IMU": [
        "Time [s]", "ACC X [m/s^2]", "ACC Y [m/s^2]", "ACC Z [m/s^2]",
        "GYRO X [rad/s]", "GYRO Y [rad/s]", "GYRO Z [rad/s]",
    ],
    "GT": [
        "Time [s]", "Longitude [rad]", "Latitude [rad]", "Altitude [m]",
        "V North [m/s]", "V East [m/s]", "V Down [m/s]", "Roll [rad]", "Pitch [rad]", "Yaw [rad]",
    ],
}
# Nominal sample periods and the relative tolerance on the median spacing.
PERIOD = {"DVL": 1.0, "IMU": 0.01, "GT": 1.0}
PERIOD_TOLERANCE = 0.1
IMU_RAW_SAMPLES = 100
CACHE_VERSION = "1"


@dataclass(frozen=True)
class Trajectory:
    """One A-KIT trajectory as parsed arrays; GT columns follow the corrected release's meaning."""

    id: int
    dvl: np.ndarray  # (N, 4): t, v_x, v_y, v_z (body frame, m/s)
    imu: np.ndarray  # (M, 7): t, f_x, f_y, f_z (m/s^2), w_x, w_y, w_z (rad/s)
    gt: np.ndarray  # (N_gt, 10): t, lon, lat, alt, v_N, v_E, v_D, roll, pitch, yaw
    digest: str = ""  # sha1 over the git blob ids of its three files: what the data was, byte for byte
    release: str = "unknown"  # the A-KIT release its GT file comes from (manifest), or unknown

    @property
    def t(self) -> np.ndarray:
        return self.dvl[:, 0]

    @property
    def velocity(self) -> np.ndarray:
        return self.dvl[:, 1:4]

    def imu_mean(self) -> np.ndarray:
        """u_k: mean IMU sample over the DVL interval (t_{k-1}, t_k] (section 3.1), (N, 6)."""
        start, end = self._intervals()
        csum = np.concatenate([np.zeros((1, 6)), np.cumsum(self.imu[:, 1:], axis=0)])
        return (csum[end] - csum[start]) / (end - start)[:, None]

    def imu_raw(self, n: int = IMU_RAW_SAMPLES) -> np.ndarray:
        """The n raw IMU samples up to and including t_k for each DVL epoch, (N, n, 6).

        Before the n-th IMU sample the window is padded with the first sample (only the first
        DVL epoch is affected at 100 Hz).
        """
        _, end = self._intervals()
        idx = np.clip(end[:, None] - n + np.arange(n)[None, :], 0, None)
        return self.imu[idx, 1:]

    def _intervals(self) -> tuple[np.ndarray, np.ndarray]:
        """Index range [start, end) of the IMU samples in each interval (t_{k-1}, t_k]."""
        t = self.t
        previous = np.concatenate([[t[0] - np.median(np.diff(t))], t[:-1]])
        start = np.searchsorted(self.imu[:, 0], previous, side="right")
        end = np.searchsorted(self.imu[:, 0], t, side="right")
        return start, end


def default_root() -> Path:
    """Data root: $DVL_DEEPONET_DATA if set, else a per-user cache folder."""
    env = os.environ.get(ENV_ROOT)
    return Path(env) if env else Path(platformdirs.user_cache_dir("dvl-deeponet")) / "akit"


def default_cache_dir() -> Path:
    return Path(platformdirs.user_cache_dir("dvl-deeponet")) / "parsed"


def csv_path(root: Path, traj: int, sensor: str) -> Path:
    return Path(root) / f"Trajectory{traj}" / f"{sensor}_trajectory{traj}.csv"


def load_trajectories(root: Path, ids, cache_dir: Path | None = None) -> dict[int, Trajectory]:
    """Read (or take from the parse cache) the trajectories `ids` under root."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"data root {root} does not exist (expected the A-KIT layout ROOT/TrajectoryN/*.csv)")
    return {i: load_trajectory(root, i, cache_dir) for i in ids}


def load_trajectory(root: Path, traj: int, cache_dir: Path | None = None) -> Trajectory:
    """One trajectory, parsed once: the cache is keyed by the git blob ids of its three files."""
    folder = Path(root) / f"Trajectory{traj}"
    if not folder.is_dir():
        raise DataError(f"{folder}: trajectory folder is missing (expected {N_TRAJECTORIES} folders Trajectory1..)")
    paths = {s: csv_path(root, traj, s) for s in COLUMNS}
    for sensor, path in paths.items():
        if not path.is_file():
            raise DataError(f"{path}: file is missing (expected the {sensor} file of trajectory {traj})")
    blobs = {s: file_blob_sha1(p) for s, p in paths.items()}
    blob_ids = "".join(blobs[s] for s in COLUMNS)
    digest = hashlib.sha1(blob_ids.encode()).hexdigest()
    key = hashlib.sha1((CACHE_VERSION + blob_ids).encode()).hexdigest()
    cache_file = Path(cache_dir or default_cache_dir()) / f"trajectory{traj}-{key}.npz"
    release = release_of_blob().get(blobs["GT"], "unknown")
    if cache_file.is_file():
        try:
            with np.load(cache_file) as z:
                return Trajectory(traj, z["dvl"], z["imu"], z["gt"], digest, release)
        except (OSError, ValueError, KeyError):
            pass  # an unreadable cache entry is re-parsed and overwritten below
    arrays = {s: read_csv(p, s) for s, p in paths.items()}
    if release == "original":
        # The original release swaps the Longitude/Latitude headers and has the opposite pitch sign.
        arrays["GT"][:, [1, 2]] = arrays["GT"][:, [2, 1]]
        arrays["GT"][:, 8] *= -1.0
    check_coverage(paths["IMU"], arrays["IMU"][:, 0], arrays["DVL"][:, 0])
    trajectory = Trajectory(traj, arrays["DVL"], arrays["IMU"], arrays["GT"], digest, release)
    _write_atomic(cache_file, dvl=trajectory.dvl, imu=trajectory.imu, gt=trajectory.gt)
    return trajectory


def read_csv(path: Path, sensor: str) -> np.ndarray:
    """Parse one sensor file and validate headers, numbers, time order and rate; (rows, columns) float64."""
    expected = COLUMNS[sensor]
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        raise DataError(f"{path}: file is empty (expected the header {','.join(expected)})") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as err:
        raise DataError(f"{path}: not a readable CSV file ({str(err).strip()})") from None
    header = [c.strip() for c in frame.columns]
    if header != expected:
        raise DataError(f"{path}: columns are {header}, expected {expected}")
    if len(frame) < 2:
        raise DataError(f"{path}: has {len(frame)} data rows, expected at least 2")
    values = frame.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64, copy=True)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(
            f"{path}: row {row + 2}, column '{expected[col]}': expected a finite number, got {frame.iat[row, col]!r}"
        )
    t = values[:, 0]
    dt = np.diff(t)
    if (dt <= 0).any():
        row = int(np.argmax(dt <= 0)) + 1
        raise DataError(
            f"{path}: row {row + 2}, column 'Time [s]': time {t[row]} does not follow {t[row - 1]} "
            "(expected strictly increasing time)"
        )
    period = float(np.median(dt))
    nominal = PERIOD[sensor]
    if abs(period - nominal) > PERIOD_TOLERANCE * nominal:
        raise DataError(
            f"{path}: column 'Time [s]': median sample spacing {period:.4g} s, expected about {nominal} s "
            f"({1 / nominal:g} Hz)"
        )
    return values


def check_coverage(path: Path, imu_t: np.ndarray, dvl_t: np.ndarray) -> None:
    """The IMU must cover the whole DVL span (one IMU period of slack at either end)."""
    slack = PERIOD["IMU"]
    if imu_t[0] > dvl_t[0] + slack or imu_t[-1] < dvl_t[-1] - slack:
        raise DataError(
            f"{path}: IMU spans {imu_t[0]:.3f}-{imu_t[-1]:.3f} s, expected it to cover the DVL span "
            f"{dvl_t[0]:.3f}-{dvl_t[-1]:.3f} s"
        )


def _write_atomic(path: Path, **arrays: np.ndarray) -> None:
    """Write an .npz so that a reader never sees a partial file (rename is atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
