"""What an inference input and output may be: numbers of exact shapes within the ranges of the run's data.checks
(data.inputs.plausible_ranges), which every training file passed, and epochs like those training saw (its
envelope); velocities within those ranges and covariances that are covariances (finite, symmetric, positive
definite); refused with one InputError naming the field, never clipped or reshaped."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
import torch

from ..data.attitude import Attitude
from ..data.envelope import Envelope
from ..errors import ConfigError, InputError
from ..models.covariance import not_covariances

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


def check_covariance(P: np.ndarray | None, v_hat: np.ndarray, model: str, where=lambda index: "") -> None:
    """Stop on a covariance that is not finite, symmetric and positive definite (models.covariance.not_covariances):
    like a non-finite v_hat, no velocity leaves with a covariance that is not one, since a vehicle's filter would
    weigh it by the inverse of that matrix.

    Args:
        P: the covariances (N, 3, 3), (m/s)^2; None: the estimator reports none, nothing to check.
        v_hat: their velocities (N, 3), already held by check_velocity.
        model: the model's name, for the message.
        where: names row `index` (a 1-tuple) in the message, as check_velocity's.

    Returns:
        None; an InputError naming the first row whose covariance is not one."""
    if P is None:
        return
    refused = not_covariances(torch.as_tensor(np.asarray(P, dtype=np.float64)),
                              torch.as_tensor(np.asarray(v_hat, dtype=np.float64)))
    if bool(refused.any()):
        row = int(torch.nonzero(refused)[0])
        diagonal = ", ".join(f"{x:.6g}" for x in np.diagonal(P[row]))
        raise InputError(f"{where((row,))}covariance: the estimator gives diagonal ({diagonal}) (m/s)^2, not a "
                         f"finite, symmetric positive-definite matrix; model={model}'s velocity is refused with "
                         "it")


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


def check_envelope(envelope: Envelope | None, t: np.ndarray, mask: np.ndarray, where: Callable[[int], str],
                   reads_time: bool, model: str, imu_counts: np.ndarray | None = None) -> None:
    """Stop on one trajectory's epochs that leave what the estimator's training saw: it would extrapolate, and say
    nothing of it.

    Args:
        envelope: what the training inputs were (epoch spacing, time since the first epoch, beam patterns, IMU
            rate); None: nothing was trained, every epoch passes.
        t: the epochs' times (N,), s.
        mask: the beams' availability (N, 4).
        where: names epoch k in the message.
        reads_time: whether the estimator reads the time since the first epoch (then that is held to training's).
        model: the model's name, for the message.
        imu_counts: the raw IMU samples of each epoch's interval (N,); None: the IMU rate is not checked.

    Returns:
        None; an InputError naming the first epoch outside and how."""
    if envelope is not None and (found := envelope.outside(t, mask, reads_time, imu_counts)):
        k, reason = found
        raise InputError(f"{where(k)}: {reason}; model={model} was not trained on such inputs "
                         "(least squares, model=ls, serves any epoch with three beams)")


def check_recorded_imu(attitude: Attitude, what: str) -> None:
    """Stop where the IMU arrives as recorded (tables, streams, exports) but the run compensated it.

    Args:
        attitude: the run's data.attitude.
        what: the path that takes the IMU as recorded, for the message (e.g. 'streaming').

    Returns:
        None; a ConfigError unless data.attitude.source is none."""
    if attitude.source != "none":
        raise ConfigError(f"{what}: this run's IMU inputs are gravity-compensated (data.attitude.source="
                          f"{attitude.source}), which needs the vehicle's attitude beside the IMU; {what} "
                          "takes the IMU as recorded and cannot serve it yet: predict on A-KIT trajectory files")
