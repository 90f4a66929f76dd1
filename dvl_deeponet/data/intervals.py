"""Which IMU samples each DVL epoch's IMU mean u_k averages (eq. 12, and the authors' notebooks' interval)."""

from __future__ import annotations

import numpy as np


def imu_intervals(dvl_t: np.ndarray, imu_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index range [start, end) of the IMU samples in each DVL interval (t_{k-1}, t_k] (eq. 12).

    Args:
        dvl_t: the DVL epochs' times (N,), s; t_{-1} is t_0 less the median spacing.
        imu_t: the IMU samples' times (M,), s, increasing.

    Returns:
        (start, end), each (N,) indices into the IMU samples.
    """
    previous = np.concatenate([[dvl_t[0] - np.median(np.diff(dvl_t))], dvl_t[:-1]])
    return np.searchsorted(imu_t, previous, side="right"), np.searchsorted(imu_t, dvl_t, side="right")


def authors_intervals(dvl_t: np.ndarray, imu_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index range [start, end) of the IMU samples in [t_{k-1}, t_k), and in [t_0, t_1) for k = 0.

    The interval the authors' released notebooks average (data.imu_interval=authors).

    Args:
        dvl_t: the DVL epochs' times (N,), s.
        imu_t: the IMU samples' times (M,), s, increasing.

    Returns:
        (start, end), each (N,) indices into the IMU samples.
    """
    lower = np.concatenate([dvl_t[:1], dvl_t[:-1]])
    upper = np.concatenate([dvl_t[1:2], dvl_t[1:]])
    return np.searchsorted(imu_t, lower, side="left"), np.searchsorted(imu_t, upper, side="left")
