"""The checks every trajectory passes, freshly parsed or from the parse cache: a file's table and order, its gaps,
its values' ranges, the accelerometer against gravity, and the IMU and GT covering the DVL span; each refusal is one
DataError naming the file, row, column and what was expected."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DataError
from .intervals import imu_intervals
from .layout import COLUMNS, COVERAGE_SLACK_S, GROUPS, PERIOD, PERIOD_TOLERANCE, covers
from .plausibility import check_gravity


def validate(arrays: dict[str, np.ndarray], paths: dict[str, Path], checks: dict, release: str,
             origin: float = 0.0) -> None:
    """Stop on data a run cannot trust; the one check of freshly parsed files and of cache entries alike.

    Args:
        arrays: {sensor: array} as in the files (before `corrected_gt`), their times in s since the first DVL epoch.
        paths: {sensor: CSV path}, named by the messages.
        checks: data.checks as `resolve_checks` gives them.
        release: the release the GT file comes from (the original's latitude and longitude columns are swapped).
        origin: the first DVL epoch on the files' clock (s); a message then says times are relative to it.

    Raises:
        DataError: naming file, row, column and what was expected: the table's shape, finite cells, time order
            and rate, a gap, the accelerometer's median norm against gravity, a value's range, or the IMU's or
            GT's coverage of the DVL span.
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
    """Call check(*args); its DataError, which shows times since the first DVL epoch, says so where that matters.

    Args:
        origin: the first DVL epoch on the files' clock (s); 0: the clocks agree, the message is left as it is.
        check: the check to call.
        *args: its arguments.

    Raises:
        DataError: the check's, with "(times in s since the first DVL epoch, ... s on the files' clock)" appended
            when `origin` is not 0.
    """
    try:
        check(*args)
    except DataError as err:
        if not origin:
            raise
        raise DataError(f"{err} (times in s since the first DVL epoch, {origin!r} s on the files' clock)") from None


def check_table(path: Path, sensor: str, values: np.ndarray) -> None:
    """Check the shape, dtype, finite cells, strictly increasing time and the nominal rate of one file's array.

    Args:
        path: the CSV file, for the message.
        sensor: "DVL", "IMU" or "GT" (its columns and nominal PERIOD).
        values: the file's (rows, columns) array.

    Raises:
        DataError: not float64 of its columns, fewer than 2 rows, a cell that is not finite, a time that does not
            follow the one before, or a median sample spacing more than PERIOD_TOLERANCE from the nominal period.
    """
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
    """Check that no two consecutive samples are further apart than `limit` seconds.

    Args:
        path: the CSV file, for the message.
        t: its sample times (s).
        limit: the largest spacing allowed (s).
        option: the option that sets `limit`, for the message (data.checks.max_gap_s.<sensor>).

    Raises:
        DataError: the first gap longer than `limit`.
    """
    dt = np.diff(t)
    if (dt > limit).any():
        row = int(np.argmax(dt > limit))
        raise DataError(
            f"{path}: row {row + 2}, column 'Time [s]': a gap of {dt[row]:.4g} s without samples from "
            f"t = {t[row]:.3f} s to {t[row + 1]:.3f} s, expected samples at most {limit:g} s apart "
            f"(change the limit with {option})"
        )


def check_ranges(path: Path, sensor: str, values: np.ndarray, release: str, ranges: dict[str, float]) -> None:
    """Check that every value lies within its column group's plausible range ±data.checks.ranges.<group>.

    Args:
        path: the CSV file, for the message.
        sensor: "DVL", "IMU" or "GT" (its columns' GROUPS).
        values: the file's (rows, columns) array, as in the file.
        release: the GT file's release (the original's Longitude header heads the latitudes, and vice versa).
        ranges: {group: largest plausible |value|} in the column's unit.

    Raises:
        DataError: the first value outside its group's range.
    """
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
    """Check that the IMU covers the DVL span and has a sample in every DVL interval.

    Args:
        paths: {sensor: CSV path}, for the message.
        imu_t: the IMU sample times (s).
        dvl_t: the DVL epochs' times (s).

    Raises:
        DataError: the IMU starts or ends more than one IMU period beyond the DVL span, or a DVL interval
            (t_{k-1}, t_k] holds no IMU sample (imu_mean would divide 0 by 0 there).
    """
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
    """Check that the GT covers the DVL span to within COVERAGE_SLACK_S.

    Drift, distance and the ins attitude interpolate it at the DVL and IMU times, and np.interp would hold its end
    values beyond it.

    Args:
        paths: {sensor: CSV path}, for the message.
        gt_t: the GT sample times (s).
        dvl_t: the DVL epochs' times (s).

    Raises:
        DataError: the GT starts or ends more than COVERAGE_SLACK_S beyond the DVL span (a truncated or
            time-shifted GT file).
    """
    if not covers(gt_t, dvl_t, COVERAGE_SLACK_S):
        raise DataError(
            f"{paths['GT']}: GT spans {gt_t[0]:.3f}-{gt_t[-1]:.3f} s, expected it to cover the DVL span "
            f"{dvl_t[0]:.3f}-{dvl_t[-1]:.3f} s of {paths['DVL']} (to within {COVERAGE_SLACK_S:g} s at either end: "
            "a truncated or time-shifted GT file?)"
        )
