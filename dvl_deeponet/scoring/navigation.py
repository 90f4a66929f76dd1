"""The drift score: dead-reckoning drift (drift.py) over K redraws of eq. 44, beside least squares on the same draws.

One noise draw makes a trajectory's drift a random walk's single sample (±50 %); K draws with seeds shared by
every estimator (physics.draw_rng) make it a score to rank by. Per draw d and epoch k a run logs the drift vector
d_k (north, east) of its estimate and of full-beam LS (eq. 4 on y~ before the outage mask, the reference under
variant III too), so a seed ensemble's drift is the mean of its members' (d_k is linear in v̂) without the GT.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch

from ..data.ground_truth import gt_at
from ..data.inputs import TensorBatches
from ..models.covariance import mixture
from ..physics import least_squares
from .drift import drift_vectors, integrate
from .metrics import vrmse
from .predictions import COV, PRED, TRUE, covariance_columns, covariance_matrices
from .uncertainty import inside_ellipse, position_covariance

LS = [f"v_ls_{a}" for a in "xyz"]
DRIFT_NE = ["drift_n", "drift_e"]
LS_DRIFT_NE = ["ls_drift_n", "ls_drift_e"]
POSITION_COV = ["pos_cov_nn", "pos_cov_ne", "pos_cov_ee"]  # Cov(d_k) (m^2) of an estimate with a covariance
KEYS = ["subset", "draw", "trajectory", "t"]
DRAW_COLUMNS = [*KEYS, *TRUE, *PRED, *LS, *DRIFT_NE, *LS_DRIFT_NE, "distance_m"]  # then COV and POSITION_COV, if any
# Per (subset, trajectory), means over the draws; drift_ratio = mean final drift / LS's mean final drift.
TABLE_COLUMNS = ["drift_final_m", "drift_max_m", "distance_m", "drift_pct", "ls_drift_final_m", "ls_drift_max_m",
                 "drift_ratio", "vrmse", "ls_vrmse"]  # and "consistency" (%), with a covariance
# A run's metrics <subset>/nav/<name>: means over the subset's trajectories, the worst ratio, VRMSE pooled over draws.
METRICS = ["drift_final_m", "drift_max_m", "drift_pct", "ls_drift_final_m", "drift_ratio", "drift_ratio_worst",
           "vrmse", "ls_vrmse"]


def draw_predictions(estimator, datamodule, subsets=("val", "test")) -> pd.DataFrame:
    """v̂, v, full-beam LS and their drift vectors at every scored epoch of each subset's trajectories, per draw; with
    the estimator's covariance (Estimator.estimate) also its entries and the drift's covariance, integrated with its
    recalibrated error correlation (uncertainty.position_covariance)."""
    H = torch.as_tensor(datamodule.H)
    gts = {i: traj.gt for i, traj in datamodule.trajectories.items()}
    rho = float(estimator.error_correlation) if estimator.calibrated else 0.0
    frames = []
    for subset in subsets:
        for draw in range(datamodule.drift_draws):
            samples = datamodule.draw_samples(subset, draw)
            batches = TensorBatches(lambda _, samples=samples: samples, datamodule.eval_batch_size, shuffle=False)
            with torch.no_grad():
                estimates = [estimator.estimate(batch) for batch in batches]
            v_hat = torch.cat([e[0] for e in estimates])
            # t: float64 s since each trajectory's first DVL epoch (make_samples), whose differences are the drift's
            # intervals: never a float32 copy
            frame = pd.DataFrame({"subset": subset, "draw": draw, "trajectory": samples["traj"].numpy(),
                                  "t": samples["t"].numpy()})
            for columns, values in ((TRUE, samples["v"]), (PRED, v_hat), (LS, least_squares(samples["y_full"].double(),
                                                                                          H))):
                frame[columns] = values.double().numpy()
            if estimates[0][1] is not None:
                frame = frame.assign(**covariance_columns(torch.cat([e[1] for e in estimates]).double().numpy()))
            frames.append(with_drift(frame, gts, rho))
    draws = pd.concat(frames, ignore_index=True)
    return draws[[*DRAW_COLUMNS, *(c for c in (*COV, *POSITION_COV) if c in draws)]]


def with_drift(frame: pd.DataFrame, gts: Mapping[int, np.ndarray], rho: float = 0.0) -> pd.DataFrame:
    """The frame (one subset and draw) with d_k of v̂ and of LS and the distance s_k per trajectory (drift.py); with
    COV columns also Cov(d_k), the covariance integrated with error correlation rho (POSITION_COV)."""
    parts = []
    for traj, rows in frame.groupby("trajectory", sort=False):
        rows = rows.sort_values("t").copy()
        t, v = rows["t"].to_numpy(), rows[TRUE].to_numpy()
        rotation, gt_velocity = gt_at(gts[int(traj)], t, f"the GT of trajectory {int(traj)}")
        for columns, estimate in ((DRIFT_NE, PRED), (LS_DRIFT_NE, LS)):
            rows[columns] = drift_vectors(t, rotation, v, rows[estimate].to_numpy())
        rows["distance_m"] = integrate(t, np.linalg.norm(gt_velocity[:, :2], axis=1))
        if COV[0] in rows:
            D = position_covariance(t, rotation, covariance_matrices(rows), rho)
            rows = rows.assign(**position_columns(D))
        parts.append(rows)
    return pd.concat(parts)


def navigation_table(draws: pd.DataFrame) -> pd.DataFrame:
    """The drift score per trajectory.

    Args:
        draws: `draw_predictions`' rows (DRAW_COLUMNS).

    Returns:
        Per (subset, trajectory), TABLE_COLUMNS: final and largest |d| of v̂ and of LS (m, means over draws), the
        distance, the final drift in % of it, drift_ratio (mean final ÷ LS's mean final, the same draws) and the
        VRMSE of v̂ and of LS over all draws (metrics.vrmse)."""
    def one_draw(rows: pd.DataFrame) -> pd.Series:
        d, ls = np.hypot(*rows[DRIFT_NE].to_numpy().T), np.hypot(*rows[LS_DRIFT_NE].to_numpy().T)
        summary = {"drift_final_m": d[-1], "drift_max_m": d.max(), "distance_m": rows["distance_m"].iloc[-1],
                   "ls_drift_final_m": ls[-1], "ls_drift_max_m": ls.max()}
        if POSITION_COV[0] in rows:  # the final drift inside the predicted 95 % ellipse: 100 or 0 (%)
            final = rows[DRIFT_NE].to_numpy()[-1]
            summary["consistency"] = 100.0 * float(inside_ellipse(final, position_matrices(rows.tail(1))[0]))
        return pd.Series(summary)

    ordered = draws.sort_values(KEYS)
    per_draw = ordered.groupby(["subset", "trajectory", "draw"]).apply(one_draw, include_groups=False)
    table = per_draw.groupby(["subset", "trajectory"]).mean()
    table["drift_pct"] = 100.0 * table["drift_final_m"] / table["distance_m"]
    table["drift_ratio"] = table["drift_final_m"] / table["ls_drift_final_m"]
    pooled = ordered.groupby(["subset", "trajectory"])
    table["vrmse"] = pooled.apply(lambda rows: frame_vrmse(rows, PRED), include_groups=False)
    table["ls_vrmse"] = pooled.apply(lambda rows: frame_vrmse(rows, LS), include_groups=False)
    return table[[*TABLE_COLUMNS, *(["consistency"] if "consistency" in table else [])]]


def frame_vrmse(frame: pd.DataFrame, estimate: list[str]) -> float:
    """The VRMSE (metrics.vrmse, eq. 47) of an estimate's columns against TRUE over every row.

    Args:
        frame: rows holding TRUE and the columns `estimate`.
        estimate: the estimate's columns, e.g. PRED or LS.

    Returns:
        The VRMSE, m/s."""
    return vrmse(frame[estimate].to_numpy(), frame[TRUE].to_numpy())


def navigation_metrics(table: pd.DataFrame, draws: pd.DataFrame) -> dict[str, float]:
    """A run's drift-score metrics (with a covariance, also <subset>/nav/consistency: the % of (trajectory, draw)
    pairs whose final horizontal drift lies inside the predicted 95 % ellipse).

    Args:
        table: `navigation_table` of `draws`.
        draws: `draw_predictions`' rows.

    Returns:
        {<subset>/nav/<name>: value} for METRICS: the subset's means over its trajectories, its worst drift ratio,
        the VRMSE of v̂ and of LS over all its rows (metrics.vrmse)."""
    metrics = {}
    for subset, rows in table.groupby(level="subset"):
        scope = draws[draws["subset"] == subset]
        values = {name: rows[name].mean() for name in ("drift_final_m", "drift_max_m", "drift_pct",
                                                       "ls_drift_final_m", "drift_ratio")}
        values |= {"drift_ratio_worst": rows["drift_ratio"].max(), "vrmse": frame_vrmse(scope, PRED),
                   "ls_vrmse": frame_vrmse(scope, LS)}
        if "consistency" in rows:  # over the (trajectory, draw) pairs: each trajectory has the same K draws
            values["consistency"] = rows["consistency"].mean()
        metrics |= {f"{subset}/nav/{name}": float(values[name]) for name in [*METRICS, "consistency"] if name in values}
    return metrics


def position_columns(D: np.ndarray) -> dict[str, np.ndarray]:
    """The POSITION_COV columns of drift covariances (N, 2, 2)."""
    return dict(zip(POSITION_COV, (D[:, 0, 0], D[:, 0, 1], D[:, 1, 1]), strict=True))


def position_matrices(frame: pd.DataFrame) -> np.ndarray:
    """The drift covariances Cov(d_k) (N, 2, 2) of a table's POSITION_COV columns."""
    nn, ne, ee = frame[POSITION_COV].to_numpy(np.float64).T
    return np.stack([np.stack([nn, ne], -1), np.stack([ne, ee], -1)], -2)


def ensemble_draws(members: list[pd.DataFrame]) -> pd.DataFrame:
    """A seed ensemble's draws: its members' mean v̂ and mean d_k per (subset, draw, trajectory, t) (d is linear in v̂);
    a ValueError unless every member scored the same epochs and draws.

    With the members' covariances, the ensemble's are those of their equal mixture (models.covariance.mixture), of
    v_k and of d_k alike: the members' mean covariance plus their spread around the mean, so the ensemble's position
    ellipse holds each member's own integrated uncertainty and their disagreement."""
    frames = [m.sort_values(KEYS).reset_index(drop=True) for m in members]
    shared = [*KEYS, *TRUE, *LS, *LS_DRIFT_NE, "distance_m"]
    for frame in frames[1:]:
        if not frame[KEYS].equals(frames[0][KEYS]) or not np.allclose(frame[shared[4:]], frames[0][shared[4:]]):
            raise ValueError("the members' drift draws differ (other epochs, draws or noise)")
    mean = frames[0].copy()
    for columns in (PRED, DRIFT_NE):
        mean[columns] = np.mean([f[columns].to_numpy() for f in frames], axis=0)
    if all(set(POSITION_COV) <= set(f) for f in frames):
        mean = mean.assign(**covariance_columns(mixed_covariance(frames, PRED, covariance_matrices)),
                           **position_columns(mixed_covariance(frames, DRIFT_NE, position_matrices)))
    return mean


def mixed_covariance(frames: list[pd.DataFrame], columns: list[str], matrices) -> np.ndarray:
    """The covariance of the members' equal mixture (models.covariance.mixture) of the estimate in `columns` (rows in
    the same order in every member's table), each member's covariance read from its table by `matrices`."""
    means = torch.tensor(np.stack([f[columns].to_numpy(np.float64) for f in frames]))
    return mixture(means, torch.tensor(np.stack([matrices(f) for f in frames])))[1].numpy()
