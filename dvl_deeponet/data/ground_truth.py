"""The ground truth at the DVL times: the vehicle's attitude as the body-to-NED rotation R (drift.py's and the drift
draws' R_k) and its NED velocity, interpolated as data.akit does, never past the GT file's ends."""

from __future__ import annotations

import numpy as np

from .akit import interpolate

# Columns of data.akit.Trajectory.gt: t, lon, lat, alt, v_N, v_E, v_D, roll, pitch, yaw.
GT_T, GT_VELOCITY, GT_ATTITUDE = 0, slice(4, 7), slice(7, 10)

def body_to_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """R = R_z(yaw) R_y(pitch) R_x(roll), the body-to-NED rotation of the ZYX Euler angles.

    Args:
        roll: (N,), rad.
        pitch: (N,), rad.
        yaw: (N,), rad.

    Returns:
        (N, 3, 3) rotations, body to NED.
    """
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1),
    ], axis=-2)


def gt_at(gt: np.ndarray, t: np.ndarray, what: str = "the GT") -> tuple[np.ndarray, np.ndarray]:
    """The GT body-to-NED rotation and NED velocity interpolated at the times t.

    The yaw is unwrapped first: it lies in [0, 2 pi), and is interpolated across the wrap, not through it.

    Args:
        gt: the GT array (N_gt, 10) of data.akit.Trajectory.gt.
        t: the times (N,), s, on the GT's clock.
        what: what the GT is, for the message.

    Returns:
        (R (N, 3, 3), v_NED (N, 3) in m/s).

    Raises:
        DataError: naming `what`, where the GT does not cover the times (akit.interpolate).
    """
    angles = gt[:, GT_ATTITUDE].copy()
    angles[:, 2] = np.unwrap(angles[:, 2])  # yaw lies in [0, 2 pi): interpolate across the wrap, not through it
    at = interpolate(t, gt[:, GT_T], np.concatenate([angles, gt[:, GT_VELOCITY]], axis=1), what,
                     "the scored DVL epochs")
    return body_to_ned(at[:, 0], at[:, 1], at[:, 2]), at[:, 3:6]
