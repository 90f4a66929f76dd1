"""Dead-reckoning drift: the horizontal position error that a velocity error integrates to, in metres.

The velocities of a predictions table are in the body (DVL) frame; the GT roll, pitch and yaw at the DVL
times rotate them into the navigation frame (NED). From the first scored epoch k0 (data.eval_from) on,

    d_k = sum_{j=k0+1..k} R_j (v̂_j - v_j) (t_j - t_{j-1}),    s_k = sum_{j=k0+1..k} |v_GT,NE,j| (t_j - t_{j-1}),

the horizontal drift d (north, east) and the distance travelled s; a DVL velocity holds over the interval
(t_{j-1}, t_j] it ends, as the IMU mean of eq. 12 does.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..data.ground_truth import gt_at
from .predictions import PRED, TRUE

COLUMNS = ["drift_final_m", "drift_max_m", "distance_m", "drift_pct"]


def integrate(t: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """sum_{j=1..k} rate_j (t_j - t_{j-1}) for every k, 0 at t_0: each sample holds over the interval it ends.

    Args:
        t: the times (N,), s, float64 (a trajectory's times count from its first DVL epoch): intervals of float32
            times are rounded (3e-5 s at 400 s, 128 s at a UNIX time), so such times are refused rather than
            integrated.
        rate: (N, ...), e.g. a velocity in m/s.

    Returns:
        The running integral, shaped as `rate` (e.g. m).

    Raises:
        TypeError: `t` is a float type narrower than float64.
    """
    t = np.asarray(t)
    if t.dtype.kind == "f" and t.dtype.itemsize < 8:
        raise TypeError(f"integrate: times of dtype {t.dtype}, expected float64 (float32 rounds the intervals)")
    steps = rate[1:] * np.diff(t).reshape(-1, *[1] * (rate.ndim - 1))
    return np.concatenate([np.zeros_like(rate[:1]), np.cumsum(steps, axis=0)])


@dataclass(frozen=True)
class Drift:
    """One trajectory's horizontal drift d_k (north, east; m) and distance travelled s_k (m) at its epochs t.

    Args:
        t: the scored epochs' times (N,), s.
        drift: d_k (N, 2), north and east, m.
        distance: s_k (N,), m.
        gt_track: (N, 2): the GT velocity dead-reckoned from the first epoch, north and east (m).
    """

    t: np.ndarray
    drift: np.ndarray  # (N, 2)
    distance: np.ndarray  # (N,)
    gt_track: np.ndarray  # (N, 2): the GT velocity dead-reckoned from the first epoch, north and east (m)

    @property
    def horizontal(self) -> np.ndarray:
        """|d_k| (m)."""
        return np.linalg.norm(self.drift, axis=1)

    def summary(self) -> dict[str, float]:
        """Final and largest |d_k| (m), distance travelled (m) and the final drift in % of it.

        Returns:
            {column of COLUMNS: value}; drift_pct is NaN for a trajectory that did not move.
        """
        final, distance = float(self.horizontal[-1]), float(self.distance[-1])
        return {"drift_final_m": final, "drift_max_m": float(self.horizontal.max()), "distance_m": distance,
                "drift_pct": 100.0 * final / distance if distance > 0 else np.nan}


def drift_vectors(t: np.ndarray, rotation: np.ndarray, v: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
    """d_k, north and east: the body-frame errors v_hat - v rotated into NED and integrated.

    Args:
        t: the epochs' times (N,), s, float64.
        rotation: R_k (N, 3, 3), body to NED.
        v: the target velocity (N, 3), body frame, m/s.
        v_hat: the estimate (N, 3), body frame, m/s.

    Returns:
        d_k (N, 2), m.
    """
    return integrate(t, np.einsum("kij,kj->ki", rotation, v_hat - v)[:, :2])


def trajectory_drift(t: np.ndarray, v: np.ndarray, v_hat: np.ndarray, gt: np.ndarray, what: str = "the GT") -> Drift:
    """The drift of an estimate against its target at the DVL times, from the GT's attitude.

    Args:
        t: the DVL times (N,), s, float64.
        v: the target velocity (N, 3), body frame, m/s.
        v_hat: the estimate (N, 3), body frame, m/s.
        gt: the trajectory's GT array (data.akit.Trajectory.gt).
        what: what the GT is, for the message.

    Returns:
        Its Drift: d_k, the distance from the GT's horizontal speed, and the GT's dead-reckoned track.

    Raises:
        DataError: the GT does not cover the times (ground_truth.gt_at).
    """
    rotation, velocity = gt_at(gt, t, what)
    return Drift(t, drift_vectors(t, rotation, v, v_hat), integrate(t, np.linalg.norm(velocity[:, :2], axis=1)),
                 integrate(t, velocity[:, :2]))


def drifts(predictions: pd.DataFrame, gts: Mapping[int, np.ndarray]) -> dict[int, Drift]:
    """The Drift of every trajectory of a predictions table (its scored epochs).

    Args:
        predictions: the predictions table (predictions.prediction_table), any row order.
        gts: {trajectory: GT array}.

    Returns:
        {trajectory: Drift}, over its rows in time order.
    """
    found = {}
    for traj, rows in predictions.sort_values(["trajectory", "t"]).groupby("trajectory"):
        found[int(traj)] = trajectory_drift(rows["t"].to_numpy(np.float64), rows[TRUE].to_numpy(np.float64),
                                            rows[PRED].to_numpy(np.float64), gts[int(traj)],
                                            f"the GT of trajectory {int(traj)}")
    return found


def drift_table(predictions: pd.DataFrame, gts: Mapping[int, np.ndarray]) -> pd.DataFrame:
    """Per trajectory: final and largest horizontal drift, distance and final drift in % of the distance.

    Args:
        predictions: the predictions table.
        gts: {trajectory: GT array}.

    Returns:
        One row per trajectory (the index), the COLUMNS (m, m, m, %).
    """
    return pd.DataFrame({traj: d.summary() for traj, d in drifts(predictions, gts).items()}).T[COLUMNS]


def drift_metrics(table: pd.DataFrame, prefix: str = "test") -> dict[str, float]:
    """The drift as metrics: overall and per trajectory.

    Args:
        table: `drift_table`'s.
        prefix: the metrics' prefix, e.g. "test".

    Returns:
        {prefix/name: value}: overall the mean final drift (m), the largest at any epoch (m) and sum of finals /
        sum of distances x 100 (%); per trajectory {prefix/T<n>/column: value} of every column.
    """
    overall = {"drift_final_m": table["drift_final_m"].mean(), "drift_max_m": table["drift_max_m"].max(),
               "drift_pct": 100.0 * table["drift_final_m"].sum() / table["distance_m"].sum()}
    metrics = {f"{prefix}/{name}": float(value) for name, value in overall.items()}
    for traj, row in table.iterrows():
        metrics |= {f"{prefix}/T{traj}/{name}": float(row[name]) for name in COLUMNS}
    return metrics
