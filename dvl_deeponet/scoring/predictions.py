"""The predictions table: what every run logs (test_/val_predictions.csv) and `predict` writes."""

from __future__ import annotations

import numpy as np
import pandas as pd

TRUE = [f"v_true_{a}" for a in "xyz"]
PRED = [f"v_pred_{a}" for a in "xyz"]
BEAMS = [f"beam{i}" for i in range(1, 5)]  # the beams' velocities (m/s) of the MLflow model's input (inference.table)
MASKS = [f"mask_{b}" for b in BEAMS]  # their availability (1/0) in this table: not named as the velocities


def prediction_table(traj: np.ndarray, t: np.ndarray, v: np.ndarray, v_hat: np.ndarray,
                     mask: np.ndarray) -> pd.DataFrame:
    """The predictions table: one row per epoch.

    Args:
        traj: each epoch's trajectory number (N,).
        t: each epoch's time (N,), s.
        v: the target velocity (N, 3), m/s.
        v_hat: the estimate (N, 3), m/s.
        mask: the beams' availability (N, 4).

    Returns:
        Columns trajectory, t, v_true xyz, v_pred xyz (m/s), mask_beam1..4 (1: measured, 0: missing).
    """
    frame = pd.DataFrame({"trajectory": traj, "t": t})
    for columns, values in ((TRUE, v), (PRED, v_hat), (MASKS, mask.astype(int))):
        for i, column in enumerate(columns):
            frame[column] = values[:, i]
    return frame
