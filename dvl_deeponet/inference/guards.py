"""What an inference input and output may be: numbers of exact shapes within the ranges of the run's data.checks,
which every training file passed; refused with one InputError naming the field, never clipped or reshaped."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from omegaconf import DictConfig, OmegaConf

from ..data.akit import resolve_checks
from ..errors import InputError

IMU_GROUPS = ["acc"] * 3 + ["gyro"] * 3  # the data.checks.ranges group of each IMU column (acc xyz, gyro xyz)


def numbers(value, field: str) -> np.ndarray:
    """`value` as a float64 array; an InputError naming `field` for strings, None, ragged lists or other non-numbers."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):  # e.g. a ragged list
        array = np.asarray(None)
    if array.dtype.kind not in "iuf":  # bool, str, object (None, mixed): not a measurement
        raise InputError(f"{field}: expected numbers, got {shown(value)}")
    return array.astype(np.float64)


def shown(value) -> str:
    """A value as a message shows it: a number plainly, anything else quoted and cut to 60 characters."""
    if isinstance(value, int | float | np.number):
        return str(value)
    return repr(str(value)[:60])


def plausible_ranges(checks, H: np.ndarray) -> dict[str, tuple[float, str]]:
    """Largest plausible |value| of each inference input and of v_hat, with the option that sets it: the ranges
    of the run's data.checks, which every training file passed (beams: the DVL range projected onto them)."""
    ranges = resolve_checks(OmegaConf.to_container(checks) if isinstance(checks, DictConfig) else checks)["ranges"]
    velocity = ranges["dvl_velocity"]
    # |h . v| <= ||h||_1 max|v_i| for a velocity v inside ±dvl_velocity per axis
    beam = velocity * float(np.abs(H).sum(axis=1).max())
    return {"beam": (beam, f"m/s (data.checks.ranges.dvl_velocity={velocity:g} m/s projected onto the beams)"),
            "velocity": (velocity, "m/s (data.checks.ranges.dvl_velocity)"),
            "acc": (ranges["acc"], "m/s^2 (data.checks.ranges.acc)"),
            "gyro": (ranges["gyro"], "rad/s (data.checks.ranges.gyro)")}


def check_values(values: np.ndarray, fields: Sequence[str], groups: Sequence[str],
                 ranges: dict[str, tuple[float, str]], where=lambda index: "") -> None:
    """Stop on a value that is infinite, NaN (beams excepted: NaN = missing) or beyond its group's plausible range.

    `values` (..., C) has columns `fields` of range groups `groups`; `where(index)` names the row (e.g. 'row 3, ').
    Refused, never clipped: a clipped input would give a velocity nobody measured."""
    values = np.asarray(values, dtype=np.float64)
    limits = np.array([ranges[g][0] for g in groups])
    missing_ok = np.array([g == "beam" for g in groups])
    bad = np.isinf(values) | (np.isnan(values) & ~missing_ok) | (np.abs(values) > limits)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        column, value = index[-1], values[index]
        limit, unit = ranges[groups[column]]
        kind = "not a finite number" if not np.isfinite(value) else "implausible"
        nan = " or NaN for a missing beam" if missing_ok[column] else ""
        raise InputError(f"{where(index[:-1])}{fields[column]}: {value:.6g} is {kind}, expected a "
                         f"finite value within ±{limit:g} {unit}{nan}")


def check_velocity(v_hat: np.ndarray, ranges: dict[str, tuple[float, str]], where=lambda index: "") -> None:
    """Stop on a v_hat that is not finite or beyond the plausible velocity range: no wrong number leaves."""
    bad = ~np.isfinite(v_hat) | (np.abs(v_hat) > ranges["velocity"][0])
    if bad.any():
        row, axis = (int(i) for i in np.argwhere(bad)[0])
        limit, unit = ranges["velocity"]
        raise InputError(f"{where((row,))}v_hat_{'xyz'[axis]}: the estimator gives {v_hat[row, axis]:.6g}, not a "
                         f"velocity within ±{limit:g} {unit} (inputs unlike its training data, or a diverged run)")


def table_numbers(frame: pd.DataFrame, column: str) -> np.ndarray:
    """A table column as float64 (an empty cell is NaN); an InputError naming row and column for a cell that is
    there but not a number."""
    cells = frame[column]
    try:
        values = pd.to_numeric(cells, errors="coerce").to_numpy(dtype=np.float64)
    except (TypeError, ValueError):  # e.g. lists in the cells: coerce cannot even try
        values = np.full(len(cells), np.nan)
    bad = np.isnan(values) & ~cells.isna().to_numpy()
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(f"model input: row {row}, column {column}: {shown(cells.iloc[row])} is not a number")
    return values
