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

    t is in s, float64 (a trajectory's times count from its first DVL epoch): intervals of float32 times are
    rounded (3e-5 s at 400 s, 128 s at a UNIX time), so such times are refused rather than integrated."""
    t = np.asarray(t)
    if t.dtype.kind == "f" and t.dtype.itemsize < 8:
        raise TypeError(f"integrate: times of dtype {t.dtype}, expected float64 (float32 rounds the intervals)")
    steps = rate[1:] * np.diff(t).reshape(-1, *[1] * (rate.ndim - 1))
    return np.concatenate([np.zeros_like(rate[:1]), np.cumsum(steps, axis=0)])


@dataclass(frozen=True)
class Drift:
    """One trajectory's horizontal drift d_k (north, east; m) and distance travelled s_k (m) at its epochs t."""

    t: np.ndarray
    drift: np.ndarray  # (N, 2)
    distance: np.ndarray  # (N,)
    gt_track: np.ndarray  # (N, 2): the GT velocity dead-reckoned from the first epoch, north and east (m)

    @property
    def horizontal(self) -> np.ndarray:
        """|d_k| (m)."""
        return np.linalg.norm(self.drift, axis=1)

    def summary(self) -> dict[str, float]:
        """Final and largest |d_k| (m), distance travelled (m) and the final drift in % of it."""
        final, distance = float(self.horizontal[-1]), float(self.distance[-1])
        return {"drift_final_m": final, "drift_max_m": float(self.horizontal.max()), "distance_m": distance,
                "drift_pct": 100.0 * final / distance if distance > 0 else np.nan}


def drift_vectors(t: np.ndarray, rotation: np.ndarray, v: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
    """d_k (N, 2), north and east: the body-frame errors v_hat - v (N, 3) rotated by R (N, 3, 3) and integrated."""
    return integrate(t, np.einsum("kij,kj->ki", rotation, v_hat - v)[:, :2])


def trajectory_drift(t: np.ndarray, v: np.ndarray, v_hat: np.ndarray, gt: np.ndarray, what: str = "the GT") -> Drift:
    """The drift of estimate v_hat against target v (N, 3; body frame, m/s) at the DVL times t, from gt's attitude."""
    rotation, velocity = gt_at(gt, t, what)
    return Drift(t, drift_vectors(t, rotation, v, v_hat), integrate(t, np.linalg.norm(velocity[:, :2], axis=1)),
                 integrate(t, velocity[:, :2]))


def drifts(predictions: pd.DataFrame, gts: Mapping[int, np.ndarray]) -> dict[int, Drift]:
    """The Drift of every trajectory of a predictions table (its scored epochs), from {trajectory: GT array}."""
    found = {}
    for traj, rows in predictions.sort_values(["trajectory", "t"]).groupby("trajectory"):
        found[int(traj)] = trajectory_drift(rows["t"].to_numpy(np.float64), rows[TRUE].to_numpy(np.float64),
                                            rows[PRED].to_numpy(np.float64), gts[int(traj)],
                                            f"the GT of trajectory {int(traj)}")
    return found


def drift_table(predictions: pd.DataFrame, gts: Mapping[int, np.ndarray]) -> pd.DataFrame:
    """Per trajectory (index): final and largest horizontal drift (m), distance (m), final drift % of distance."""
    return pd.DataFrame({traj: d.summary() for traj, d in drifts(predictions, gts).items()}).T[COLUMNS]


def drift_metrics(table: pd.DataFrame, prefix: str = "test") -> dict[str, float]:
    """Overall (mean final, largest at any epoch, sum of finals / sum of distances x 100) and per-trajectory metrics."""
    overall = {"drift_final_m": table["drift_final_m"].mean(), "drift_max_m": table["drift_max_m"].max(),
               "drift_pct": 100.0 * table["drift_final_m"].sum() / table["distance_m"].sum()}
    metrics = {f"{prefix}/{name}": float(value) for name, value in overall.items()}
    for traj, row in table.iterrows():
        metrics |= {f"{prefix}/T{traj}/{name}": float(row[name]) for name in COLUMNS}
    return metrics
