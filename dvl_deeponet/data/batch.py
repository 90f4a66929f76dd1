"""The batch contract (docs/design.md), built in one place: data module, stream, export wrapper and tables call it.

An epoch is its measured beams y^p = M y (4), their mask (4), its IMU mean u_k (6), its time and its raw IMU
window (100 x 6). `BatchBuilder` turns a window of epochs into the dict every estimator reads, in torch, so
that the exported graph (TorchScript, ONNX) holds the same operations as training: the branch rows
[y_k || u_k] (eq. 15) and tau (eq. 18) are normalized in float64 and rounded once to float32.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

Batch = dict[str, torch.Tensor]
BEAM_CHANNELS = 4  # y_k: the four Janus beams
IMU_CHANNELS = 6  # u_k: acc xyz, gyro xyz


def branch_dim(use_imu: bool) -> int:
    """D of the branch rows B_k (eq. 15).

    Args:
        use_imu: whether the scenario has the IMU (variants I and III).

    Returns:
        10 with the IMU, 4 for DVL only (variant.branch_dim).
    """
    return BEAM_CHANNELS + (IMU_CHANNELS if use_imu else 0)


def branch_rows(beams: torch.Tensor, imu: torch.Tensor, use_imu: bool) -> torch.Tensor:
    """Branch input rows B_k = [y_k || u_k] (eq. 15), or y_k alone for the DVL-only variant.

    Args:
        beams: measured beams y^p (..., 4), m/s.
        imu: IMU means u_k (..., 6): acc xyz (m/s^2), gyro xyz (rad/s).
        use_imu: whether to append u_k.

    Returns:
        (..., D), concatenated on the last axis.
    """
    return torch.cat([beams, imu], dim=-1) if use_imu else beams


def measured(beams: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """y^p = M y (eq. 7) of raw beams: a beam with mask 0 enters as 0 whatever it holds (NaN included).

    Args:
        beams: raw beams (..., 4), m/s.
        mask: their availability (..., 4), 1 measured, 0 missing.

    Returns:
        The measured beams, 0 where the mask is 0.
    """
    return torch.where(mask > 0, beams, torch.zeros_like(beams))


def elapsed(t: np.ndarray, first: float) -> np.ndarray:
    """The time the estimator sees (tau's t, eq. 18): seconds since the trajectory's first epoch, float64.

    Training, tables, streams and exports all use it, so a clock's origin (UNIX time, a mission clock) never
    moves a velocity. A trajectory read from files already counts from its first DVL epoch (akit.load_trajectory),
    where it is its time itself; a table's or a stream's times are taken on their own clock, so `t` must arrive
    here as float64 (a float32 UNIX time is rounded to 128 s): the difference is taken before any rounding to
    float32.

    Args:
        t: the epochs' times (s) on any clock, float64 (or integers).
        first: the trajectory's first epoch on that clock (s).

    Returns:
        t - first, float64 (s).

    Raises:
        TypeError: `t` is a float type narrower than float64.
    """
    t = np.asarray(t)
    if t.dtype.kind == "f" and t.dtype.itemsize < 8:
        raise TypeError(f"elapsed: times of dtype {t.dtype}, expected float64 (a float32 clock has lost the time)")
    return t.astype(np.float64) - float(first)


class BatchBuilder(nn.Module):
    """A window of epochs -> the batch contract, with the run's normalization statistics as float64 buffers.

    Args:
        normalizer: holds branch_mean, branch_std (D,), tau_mean, tau_std (s) (data.inputs.Normalizer).
        use_imu: whether the branch rows carry u_k (`branch_rows`).
    """

    def __init__(self, normalizer, use_imu: bool):
        super().__init__()
        self.use_imu = bool(use_imu)
        self.register_buffer("branch_mean", torch.as_tensor(normalizer.branch_mean, dtype=torch.float64))
        self.register_buffer("branch_std", torch.as_tensor(normalizer.branch_std, dtype=torch.float64))
        self.register_buffer("tau_mean", torch.tensor(normalizer.tau_mean, dtype=torch.float64))
        self.register_buffer("tau_std", torch.tensor(normalizer.tau_std, dtype=torch.float64))

    def forward(self, beams: torch.Tensor, mask: torch.Tensor, imu: torch.Tensor, t: torch.Tensor,
                imu_raw: torch.Tensor | None = None) -> Batch:
        """The batch of windows, as every estimator reads it.

        Inputs may be float32 (the exported model's) or float64 (the data module's): normalization is float64
        either way, (B - mean) / std and tau_k = (t_k - mu_t) / sigma_t (eq. 18), then rounded once to float32.

        Args:
            beams: measured beams y^p (B, W, 4), m/s.
            mask: their availability (B, W, 4), 1 measured, 0 missing.
            imu: IMU means u_k (B, W, 6): acc xyz (m/s^2), gyro xyz (rad/s).
            t: the last epoch's `elapsed` time (B, 1), s.
            imu_raw: the raw IMU window of the last epoch (B, 100, 6); None: left out of the batch (only
                BeamsNetV1 reads it).

        Returns:
            The batch contract: branch, tau, beams, mask, imu (float32), imu_raw where given, and y (the last
            epoch's beams).
        """
        rows = branch_rows(beams, imu, self.use_imu)
        batch = {
            "branch": ((rows.double() - self.branch_mean) / self.branch_std).float(),
            "tau": ((t.double() - self.tau_mean) / self.tau_std).float(),
            "beams": beams.float(),
            "mask": mask.float(),
            "imu": imu.float(),  # u_k in physical units (m/s^2, rad/s): what a model-based IMU filter propagates with
        }
        if imu_raw is not None:  # absent from a model-input table without the column: only BeamsNetV1 reads it
            batch["imu_raw"] = imu_raw.float()
        batch["y"] = beams[:, -1].float()
        return batch

    def windows(self, epochs: dict[str, np.ndarray], idx: np.ndarray) -> Batch:
        """The batch of some windows of one trajectory.

        Args:
            epochs: the trajectory's epoch arrays: beams, mask, imu, t (s), optionally imu_raw, and `origin`, its
                clock's time 0 s (default: its first epoch's t).
            idx: (S, W) epoch indices of the windows, each ending at its current epoch.

        Returns:
            The batch of the S windows (`forward`).
        """
        k = torch.from_numpy(idx[:, -1])
        idx = torch.from_numpy(idx)
        x = {name: tensor(epochs[name]) for name in ("beams", "mask", "imu")}
        t = tensor(elapsed(epochs["t"], epochs.get("origin", epochs["t"][0])))[k, None]
        raw = tensor(epochs["imu_raw"])[k] if "imu_raw" in epochs else None
        return self(x["beams"][idx], x["mask"][idx], x["imu"][idx], t, raw)


def tensor(values: np.ndarray) -> torch.Tensor:
    """The array as a tensor sharing its memory; a read-only array (a pandas column's) is copied first.

    Args:
        values: a numpy array.

    Returns:
        The tensor.
    """
    return torch.from_numpy(np.require(values, requirements="W"))
