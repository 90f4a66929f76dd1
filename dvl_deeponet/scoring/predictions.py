"""The predictions table: what every run logs (test_/val_predictions.csv) and `predict` writes."""

from __future__ import annotations

import numpy as np
import pandas as pd

TRUE = [f"v_true_{a}" for a in "xyz"]
PRED = [f"v_pred_{a}" for a in "xyz"]
BEAMS = [f"beam{i}" for i in range(1, 5)]  # the beams' velocities (m/s) of the MLflow model's input (inference.table)
MASKS = [f"mask_{b}" for b in BEAMS]  # their availability (1/0) in this table: not named as the velocities
COV_ENTRIES = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the six entries of a symmetric 3 x 3 covariance
COV = [f"cov_{'xyz'[i]}{'xyz'[j]}" for i, j in COV_ENTRIES]  # (m/s)^2, where the estimator reports a covariance


def covariance_columns(P: np.ndarray) -> dict[str, np.ndarray]:
    """The six COV columns of covariances (N, 3, 3)."""
    return {column: P[:, i, j] for column, (i, j) in zip(COV, COV_ENTRIES, strict=True)}


def covariance_matrices(frame: pd.DataFrame) -> np.ndarray:
    """The covariances (N, 3, 3) of a table's COV columns."""
    P = np.empty((len(frame), 3, 3))
    for column, (i, j) in zip(COV, COV_ENTRIES, strict=True):
        P[:, i, j] = P[:, j, i] = frame[column].to_numpy(np.float64)
    return P


def prediction_table(traj: np.ndarray, t: np.ndarray, v: np.ndarray, v_hat: np.ndarray,
                     mask: np.ndarray, cov: np.ndarray | None = None) -> pd.DataFrame:
    """The predictions table: one row per epoch.

    Args:
        traj: each epoch's trajectory number (N,).
        t: each epoch's time (N,), s.
        v: the target velocity (N, 3), m/s.
        v_hat: the estimate (N, 3), m/s.
        mask: the beams' availability (N, 4).
        cov: the estimate's covariance (N, 3, 3), (m/s)^2; None: the estimator reports none.

    Returns:
        Columns trajectory, t, v_true xyz, v_pred xyz (m/s), mask_beam1..4 (1: measured, 0: missing), and with a
        covariance its six entries cov_xx .. cov_zz ((m/s)^2).
    """
    frame = pd.DataFrame({"trajectory": traj, "t": t})
    for columns, values in ((TRUE, v), (PRED, v_hat), (MASKS, mask.astype(int))):
        for i, column in enumerate(columns):
            frame[column] = values[:, i]
    if cov is not None:
        for column, values in covariance_columns(np.asarray(cov, dtype=np.float64)).items():
            frame[column] = values
    return frame
