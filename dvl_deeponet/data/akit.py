"""Read, validate, cache and synchronise the A-KIT trajectories (ROOT/TrajectoryN/{DVL,IMU,GT}_trajectoryN.csv)."""

from __future__ import annotations

import hashlib
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import platformdirs

from ..errors import ConfigError, DataError
from .cache import default_cache_dir, entry_path, read_cache, trusted_cache, write_cache
from .csvfile import Table, read_bytes, read_table
from .intervals import authors_intervals, imu_intervals
from .manifest import git_blob_sha1, release_of_blob
from .plausibility import DEFAULT_GRAVITY, check_gravity

log = logging.getLogger(__name__)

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
# The plausibility group (data.checks.ranges.<group>) of each column, by its meaning in the corrected
# release; None: the time column, which the order, rate and gap checks cover.
GROUPS = {
    "DVL": [None, *["dvl_velocity"] * 3],
    "IMU": [None, *["acc"] * 3, *["gyro"] * 3],
    "GT": [None, "longitude", "latitude", "altitude", *["gt_velocity"] * 3, "roll_pitch", "roll_pitch", "yaw"],
}
# Defaults of data.checks (conf/data/akit.yaml documents them). Measured on all 13 real trajectories:
# largest spacing of consecutive samples DVL 1.0025 s, IMU 0.0100005 s, GT 1.0025 s; largest |value|:
# acc 11.02 m/s^2 (gravity, Z), gyro 0.64 rad/s, DVL 2.78 m/s, GT velocity 2.76 m/s, latitude 0.574 rad,
# longitude 0.610 rad, altitude 35.0 m, roll/pitch 0.458 rad, yaw 6.280 rad (yaw lies in [0, 2 pi)).
DEFAULT_CHECKS = {
    # A missing DVL (or GT) epoch is a 2 s gap: stop on it. A few dropped IMU samples barely move a
    # 100-sample mean, so the IMU limit allows them and stops on anything longer.
    "max_gap_s": {"DVL": 1.5, "IMU": 0.05, "GT": 1.5},
    # Largest plausible |value| (the column's unit): a wide margin over the data, or the angle's own bound.
    "ranges": {
        "acc": 50.0, "gyro": 5.0, "dvl_velocity": 10.0, "gt_velocity": 10.0,
        "latitude": 1.5708, "longitude": 3.1416, "altitude": 1000.0, "roll_pitch": 3.1416, "yaw": 6.2832,
    },
    # How far the accelerometer's median |f| may lie from gravity (m/s^2), judged on IMU files spanning min_span_s
    # or more (data.plausibility, beside the real trajectories' numbers).
    "gravity": dict(DEFAULT_GRAVITY),
}
# Nominal sample periods and the relative tolerance on the median spacing.
PERIOD = {"DVL": 1.0, "IMU": 0.01, "GT": 1.0}
PERIOD_TOLERANCE = 0.1
# How far a file that another sensor's clock is interpolated over (GT at the DVL and IMU times) may fall short
# of that span at either end: half a DVL interval. Within it every DVL epoch still has its nearest GT sample
# in the file (np.interp holds the end value there, as a nearest-sample match would); beyond it whole epochs
# would be scored against, rotated by or compensated with another epoch's GT (a truncated or time-shifted file).
COVERAGE_SLACK_S = PERIOD["DVL"] / 2
# A CSV written by a decimal-comma locale (1,5 or "1,5"; ';' between columns; 1.234,5 or 1,234.5): the cell
# text is named, never parsed as another number.
IMU_RAW_SAMPLES = 100


@dataclass(frozen=True)
class Trajectory:
    """One A-KIT trajectory as parsed arrays; GT columns follow the corrected release's meaning."""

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
        return self.dvl[:, 0]

    @property
    def velocity(self) -> np.ndarray:
        return self.dvl[:, 1:4]

    def imu_mean(self, interval: str = "previous") -> np.ndarray:
        """u_k: mean IMU sample over the DVL interval (t_{k-1}, t_k] (eq. 12), (N, 6); interval="authors": over
        [t_{k-1}, t_k) and, for k = 0, [t_0, t_1), as the authors' released notebooks take it."""
        start, end = self.intervals() if interval == "previous" else authors_intervals(self.t, self.imu[:, 0])
        csum = np.concatenate([np.zeros((1, 6)), np.cumsum(self.imu[:, 1:], axis=0)])
        return (csum[end] - csum[start]) / (end - start)[:, None]

    def imu_raw(self, n: int = IMU_RAW_SAMPLES) -> np.ndarray:
        """The n raw IMU samples up to and including t_k for each DVL epoch, (N, n, 6).

        Before the n-th IMU sample the window is padded with the first sample (only the first
        DVL epoch is affected at 100 Hz).
        """
        _, end = self.intervals()
        idx = np.clip(end[:, None] - n + np.arange(n)[None, :], 0, None)
        return self.imu[idx, 1:]

    def intervals(self) -> tuple[np.ndarray, np.ndarray]:
        """Index range [start, end) of the IMU samples in each interval (t_{k-1}, t_k]."""
        return imu_intervals(self.t, self.imu[:, 0])

    def read_imu(self) -> Trajectory:
        """The trajectory with only the IMU samples imu_mean and imu_raw read (both give the same values on it)."""
        start, end = self.intervals()
        first = min(int(start[0]), max(int(end[0]) - IMU_RAW_SAMPLES, 0))
        return replace(self, imu=self.imu[first:int(end[-1])])

    def file(self, sensor: str) -> str:
        """The CSV file of `sensor` for a message (or what it is, for a trajectory not read from files)."""
        return str(self.files[sensor]) if self.files else f"the {sensor} data of trajectory {self.id}"


def covers(span_t: np.ndarray, t: np.ndarray, slack: float) -> bool:
    """Whether samples at span_t reach within `slack` seconds of both ends of the times t."""
    return bool(span_t[0] <= t[0] + slack and span_t[-1] >= t[-1] - slack)


def interpolate(t: np.ndarray, source_t: np.ndarray, values: np.ndarray, what: str, needed: str) -> np.ndarray:
    """values (n, c), sampled at source_t, linearly at the times t; a DataError where np.interp would hold an end
    value silently (t more than COVERAGE_SLACK_S outside source_t): `what` spans ..., expected to cover `needed`."""
    if len(t) and not covers(source_t, t, COVERAGE_SLACK_S):
        raise DataError(f"{what} spans {source_t[0]:.3f}-{source_t[-1]:.3f} s, expected it to cover {needed} "
                        f"{t[0]:.3f}-{t[-1]:.3f} s (to within {COVERAGE_SLACK_S:g} s at either end)")
    return np.stack([np.interp(t, source_t, values[:, c]) for c in range(values.shape[1])], axis=1)


def default_root() -> Path:
    """Data root: $DVL_DEEPONET_DATA if set, else a per-user cache folder; a DataError if it is set but empty."""
    env = os.environ.get(ENV_ROOT)
    if env is None:
        return Path(platformdirs.user_cache_dir("dvl-deeponet")) / "akit"
    if not env.strip():
        raise DataError(f"${ENV_ROOT} is set to an empty string, expected the path of an A-KIT folder "
                        f"(ROOT/TrajectoryN/*.csv); unset it to use the per-user folder "
                        f"{platformdirs.user_cache_dir('dvl-deeponet')}/akit")
    return Path(env)


def root_name(root: Path) -> str:
    """`root` for a message, with where it came from when that was $DVL_DEEPONET_DATA."""
    return f"{root} (${ENV_ROOT})" if os.environ.get(ENV_ROOT) == str(root) else str(root)


def check_root(root: Path) -> None:
    """root is a folder holding A-KIT trajectory folders; else a DataError saying what it is instead."""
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


def csv_path(root: Path, traj: int, sensor: str) -> Path:
    return Path(root) / f"Trajectory{traj}" / f"{sensor}_trajectory{traj}.csv"


def resolve_checks(checks: Mapping | None = None) -> dict[str, dict[str, float]]:
    """data.checks over DEFAULT_CHECKS: positive finite numbers, else a ConfigError naming the option (its keys and
    types are schema.ChecksConfig's, checked by Hydra)."""
    checks = {} if checks is None else checks
    resolved = {}
    for block, defaults in DEFAULT_CHECKS.items():
        given = checks.get(block)
        given = {} if given is None else given
        for key, value in given.items():
            if not math.isfinite(value) or value <= 0:
                raise ConfigError(f"data.checks.{block}.{key}={value:g}: expected a positive finite number")
        resolved[block] = defaults | {key: float(value) for key, value in given.items()}
    return resolved


def load_trajectories(root: Path, ids, cache_dir: Path | None = None,
                      checks: Mapping | None = None) -> dict[int, Trajectory]:
    """Read (or take from the parse cache) the trajectories `ids` under root, checked with data.checks."""
    root = Path(root)
    check_root(root)
    checks = resolve_checks(checks)
    return {i: load_trajectory(root, i, cache_dir, checks) for i in ids}


def load_trajectory(root: Path, traj: int, cache_dir: Path | None = None,
                    checks: Mapping | None = None) -> Trajectory:
    """One trajectory, parsed once (the cache is keyed by the git blob ids of its three files), always validated.

    Its times are seconds since its first DVL epoch (`Trajectory.origin` on the files' clock), float64, taken on
    the decimals as written (csvfile.Table.relative). `checks` is data.checks (None: the defaults); cache entry and
    CSV files pass the same `validate`, so a tightened check stops with the CSV file named even when the trajectory
    is cached. The cache is used only from a folder that only the user can write (`cache_distrust`), and an entry
    only when its sha256 matches its arrays and the files it was made from (`read_cache`).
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
    """The three files (their bytes `data`) parsed, every time as seconds since the first DVL epoch as written;
    and that epoch on the files' clock, float64 (0 for a DVL file without rows, which `validate` refuses)."""
    tables = {s: read_csv(p, s, data[s]) for s, p in paths.items()}
    dvl = tables["DVL"]
    if not dvl.times:
        return {s: table.values for s, table in tables.items()}, 0.0
    origin = float(dvl.values[0, 0])
    return {s: table.relative(dvl.times[0], origin) for s, table in tables.items()}, origin


def corrected_gt(gt: np.ndarray, release: str) -> np.ndarray:
    """GT in the corrected release's meaning: the original swaps the Longitude/Latitude headers and negates pitch."""
    if release != "original":
        return gt
    gt = gt.copy()
    gt[:, [1, 2]] = gt[:, [2, 1]]
    gt[:, 8] *= -1.0
    return gt


def read_csv(path: Path, sensor: str, data: bytes | None = None) -> Table:
    """Parse one sensor file (csvfile.read_table; its bytes `data`, default read): its columns COLUMNS[sensor]."""
    return read_table(path, COLUMNS[sensor], data)


def validate(arrays: dict[str, np.ndarray], paths: dict[str, Path], checks: dict, release: str,
             origin: float = 0.0) -> None:
    """Stop on data a run cannot trust; the one check of freshly parsed files and of cache entries alike.

    `arrays` are as in the files (before `corrected_gt`), their times in s since the first DVL epoch, which is
    `origin` on the files' clock; a DataError names file, row, column and what was expected.
    """
    for sensor, values in arrays.items():
        path = paths[sensor]
        on_clock(origin, check_table, path, sensor, values)
        on_clock(origin, check_gaps, path, values[:, 0], checks["max_gap_s"][sensor],
                 f"data.checks.max_gap_s.{sensor}")
        if sensor == "IMU":  # before the ranges: an accelerometer in cm/s^2 is named as such, not as 980 > 50
            gravity = checks["gravity"]
            check_gravity(values[:, 1:4], f"{path}: columns {', '.join(repr(c) for c in COLUMNS['IMU'][1:4])}",
                          float(values[-1, 0] - values[0, 0]), gravity["tolerance"], gravity["min_span_s"])
        check_ranges(path, sensor, values, release, checks["ranges"])
    on_clock(origin, check_coverage, paths, arrays["IMU"][:, 0], arrays["DVL"][:, 0])
    on_clock(origin, check_gt_coverage, paths, arrays["GT"][:, 0], arrays["DVL"][:, 0])


def on_clock(origin: float, check, *args) -> None:
    """check(*args); its DataError, which shows times since the first DVL epoch, says so when the files' clock
    starts elsewhere (origin: that epoch on the files' clock)."""
    try:
        check(*args)
    except DataError as err:
        if not origin:
            raise
        raise DataError(f"{err} (times in s since the first DVL epoch, {origin!r} s on the files' clock)") from None


def check_table(path: Path, sensor: str, values: np.ndarray) -> None:
    """Shape, dtype, finite cells, strictly increasing time and the nominal rate of one file's array."""
    columns = COLUMNS[sensor]
    if values.dtype != np.float64 or values.ndim != 2 or values.shape[1] != len(columns):
        raise DataError(f"{path}: parsed to a {values.dtype} array of shape {values.shape}, "
                        f"expected float64 of shape (rows, {len(columns)})")
    if len(values) < 2:
        raise DataError(f"{path}: has {len(values)} data rows, expected at least 2")
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(f"{path}: row {row + 2}, column '{columns[col]}': expected a finite number, "
                        f"got {values[row, col]}")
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


def check_gaps(path: Path, t: np.ndarray, limit: float, option: str) -> None:
    """No two consecutive samples further apart than `limit` seconds."""
    dt = np.diff(t)
    if (dt > limit).any():
        row = int(np.argmax(dt > limit))
        raise DataError(
            f"{path}: row {row + 2}, column 'Time [s]': a gap of {dt[row]:.4g} s without samples from "
            f"t = {t[row]:.3f} s to {t[row + 1]:.3f} s, expected samples at most {limit:g} s apart "
            f"(change the limit with {option})"
        )


def check_ranges(path: Path, sensor: str, values: np.ndarray, release: str, ranges: dict[str, float]) -> None:
    """Every value within its column group's plausible range ±data.checks.ranges.<group>."""
    groups = list(GROUPS[sensor])
    if sensor == "GT" and release == "original":  # its Longitude header heads the latitudes, and vice versa
        groups[1], groups[2] = groups[2], groups[1]
    limits = np.array([np.inf if g is None else ranges[g] for g in groups])
    bad = np.abs(values) > limits
    if bad.any():
        row, col = np.argwhere(bad)[0]
        group = groups[col]
        raise DataError(
            f"{path}: row {row + 2}, column '{COLUMNS[sensor][col]}': value {values[row, col]:.6g} is implausible, "
            f"expected a value within ±{limits[col]:g} (change the range with data.checks.ranges.{group})"
        )


def check_coverage(paths: dict[str, Path], imu_t: np.ndarray, dvl_t: np.ndarray) -> None:
    """The IMU covers the DVL span (one IMU period of slack at either end) and has a sample in every DVL interval."""
    if not covers(imu_t, dvl_t, PERIOD["IMU"]):
        raise DataError(
            f"{paths['IMU']}: IMU spans {imu_t[0]:.3f}-{imu_t[-1]:.3f} s, expected it to cover the DVL span "
            f"{dvl_t[0]:.3f}-{dvl_t[-1]:.3f} s of {paths['DVL']}"
        )
    start, end = imu_intervals(dvl_t, imu_t)
    empty = end == start  # imu_mean would divide 0 by 0 there
    if empty.any():
        k = int(np.argmax(empty))
        lower = dvl_t[k - 1] if k else dvl_t[0] - float(np.median(np.diff(dvl_t)))
        raise DataError(
            f"{paths['IMU']}: column 'Time [s]': no IMU sample in ({lower:.3f}, {dvl_t[k]:.3f}] s, the interval "
            f"of DVL epoch row {k + 2} of {paths['DVL']}; expected at least one IMU sample per DVL interval"
        )


def check_gt_coverage(paths: dict[str, Path], gt_t: np.ndarray, dvl_t: np.ndarray) -> None:
    """The GT covers the DVL span (to within COVERAGE_SLACK_S): drift, distance and the ins attitude interpolate it
    at the DVL and IMU times, and np.interp would hold its end values beyond it."""
    if not covers(gt_t, dvl_t, COVERAGE_SLACK_S):
        raise DataError(
            f"{paths['GT']}: GT spans {gt_t[0]:.3f}-{gt_t[-1]:.3f} s, expected it to cover the DVL span "
            f"{dvl_t[0]:.3f}-{dvl_t[-1]:.3f} s of {paths['DVL']} (to within {COVERAGE_SLACK_S:g} s at either end: "
            "a truncated or time-shifted GT file?)"
        )


