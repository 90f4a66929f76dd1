"""Physical plausibility of the IMU: an accelerometer measures the specific force f = a - g, whose norm averages to
gravity over any stretch long enough for the vehicle's own accelerations to average out.

The per-value ranges (data.checks.ranges) cannot tell an accelerometer in g (|f| ~ 1) or with gravity removed
(|f| ~ 0) from one in m/s^2: every value is small. The norm's median can,

    median_j |f_j| = 9.80665 m/s^2 ± data.checks.gravity.tolerance,

judged only where the samples span at least data.checks.gravity.min_span_s. The median, not the mean: a few
absurd samples (a spike, one cell of 1e30) leave it where the rest put it, so they are named by the range check
of their own value instead. One function serves the files (data.akit.validate), the inference table and the
stream, so every path refuses the same inputs.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DataError, UserError

STANDARD_GRAVITY = 9.80665  # m/s^2
# Measured on the 13 A-KIT trajectories (|f| of the raw 100 Hz samples): per trajectory the median is 9.7955-9.7989
# m/s^2 (the mean 9.7954-9.8000), within 0.011 of standard gravity; the median of every 10 s window lies in
# 9.665-9.964 (within 0.158), of 1 s windows in 8.76-10.85 (manoeuvres: too short to tell). The tolerance sits
# between the worst 10 s window (0.158) and the nearest wrong unit (g: |1.0 - 9.81| = 8.8), a factor of 6 and 9
# from them: data.checks.gravity.tolerance = 1.0 m/s^2 over min_span_s = 10 s (conf/data/akit.yaml).
# A typical |f| that is gravity in another unit: (name, gravity in it, the factor to m/s^2).
UNITS = (
    ("g", 1.0, STANDARD_GRAVITY),
    ("ft/s^2", STANDARD_GRAVITY / 0.3048, 0.3048),
    ("cm/s^2 (Gal)", STANDARD_GRAVITY * 100.0, 0.01),
    ("mg", 1000.0, STANDARD_GRAVITY / 1000.0),
    ("mm/s^2", STANDARD_GRAVITY * 1000.0, 0.001),
)
# Below this fraction of gravity the samples hold no gravity at all: it was removed (linear acceleration), or the
# columns hold something else (the gyro, zeros).
NO_GRAVITY = 0.5 / STANDARD_GRAVITY


def check_gravity(acc: np.ndarray, where: str, span_s: float, tolerance: float, min_span_s: float,
                  error: type[UserError] = DataError) -> None:
    """Stop unless the accelerometer samples have a median |f| of gravity.

    Samples spanning less than `min_span_s` are not judged (a manoeuvre moves the median of 1 s of the real data by
    up to 1.05 m/s^2). `acc` may be raw samples or interval means u_k (a model-input table's): both have gravity's
    norm.

    Args:
        acc: the specific force f (n, 3), m/s^2; finite (checked before).
        where: the file and columns (or the table, the stream), for the message.
        span_s: the time the samples span, s.
        tolerance: how far the median |f| may lie from STANDARD_GRAVITY, m/s^2 (data.checks.gravity.tolerance).
        min_span_s: the shortest span judged, s (data.checks.gravity.min_span_s).
        error: the caller's error class (DataError for files, InputError for inference inputs).

    Raises:
        ValueError: `acc` is not a non-empty (n, 3) array (a caller's bug).
        UserError: of the class `error`, when the median |f| lies further than `tolerance` from gravity, naming
            the unit it likely is in (`likely_unit`).
    """
    acc = np.asarray(acc, dtype=np.float64)
    if acc.ndim != 2 or acc.shape[1] != 3 or not len(acc):
        raise ValueError(f"check_gravity: expected accelerometer samples of shape (n, 3), got {acc.shape}")
    if span_s >= min_span_s:
        check_gravity_norms(np.linalg.norm(acc, axis=1), where, span_s, tolerance, min_span_s, error)


def check_gravity_norms(norms: np.ndarray, where: str, span_s: float, tolerance: float,
                        min_span_s: float, error: type[UserError] = DataError) -> None:
    """check_gravity on the samples' norms |f_j| (the stream keeps them, not the samples).

    Args:
        norms: |f_j| of the samples (n,), m/s^2.
        where: what they are, for the message.
        span_s: the time the samples span, s; below `min_span_s` nothing is judged.
        tolerance: how far the median may lie from STANDARD_GRAVITY, m/s^2.
        min_span_s: the shortest span judged, s.
        error: the caller's error class.

    Raises:
        UserError: of the class `error`, when the median lies further than `tolerance` from gravity.
    """
    if not span_s >= min_span_s:
        return
    median = float(np.median(norms))
    if abs(median - STANDARD_GRAVITY) <= tolerance:
        return
    raise error(f"{where}: median |acc| {median:.4g} over {len(norms)} samples ({span_s:.4g} s), expected the "
                f"specific force in m/s^2, whose norm is gravity, {STANDARD_GRAVITY} within ±{tolerance:g} "
                f"(data.checks.gravity.tolerance): {likely_unit(median)}")


def likely_unit(norm: float) -> str:
    """What a typical |f| far from 9.81 m/s^2 looks like.

    Args:
        norm: the median |f|, in the unit of the samples.

    Returns:
        Gravity in another unit of UNITS (and the factor to m/s^2) when within 10 % of it, gravity removed (below
        NO_GRAVITY), not a finite number, or no unit known.
    """
    if not math.isfinite(norm):
        return "not a finite number"
    if norm < NO_GRAVITY * STANDARD_GRAVITY:
        return ("looks like gravity removed (linear acceleration) or the wrong columns: expected the raw "
                "accelerometer, gravity included")
    name, gravity, factor = min(UNITS, key=lambda unit: abs(math.log(norm / unit[1])))
    if abs(norm / gravity - 1.0) <= 0.1:
        return f"looks like {name}: multiply by {factor:g} for m/s^2"
    return "gravity in no unit known: check the columns and their unit"
