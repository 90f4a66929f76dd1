"""Velocity metrics of paper section 4.2 as plain functions over arrays; scoring.batched holds them as torchmetrics
Metrics (sums, exact across batches) built on the same per-sample errors.

VAE_i = ||v_hat_i - v_i||_2 (eq. 45) is `vector_errors`; VMAE (eq. 46) and VRMSE (eq. 47) are its mean and the root
of its square's mean. Every VRMSE of the project (a run's metrics, predict's scores, the drift score's columns, the
rescoring) is this one: the difference taken in the inputs' dtype, the norm and the sums in float64.
"""

from __future__ import annotations

import numpy as np
import torch

AXES = "xyz"


def as_tensor(values) -> torch.Tensor:
    """Velocities as a tensor: a tensor as it is, an array in row-major order (a copy only where it is not).

    The norm's last bit follows the memory layout, so an array is laid out one way whatever its source (a
    DataFrame's columns come out column-major); a tensor (a batch, as the Metric classes receive it) is taken as is.

    Args:
        values: a tensor or an array-like (N, 3), any float dtype (kept).

    Returns:
        The tensor."""
    if isinstance(values, torch.Tensor):
        return values
    return torch.from_numpy(np.require(np.asarray(values), requirements=["C", "W"]))


def vector_errors(v_hat, v) -> torch.Tensor:
    """VAE_i = ||v_hat_i - v_i||_2 (eq. 45) of every sample.

    Args:
        v_hat: estimated velocities (N, 3), a tensor or an array.
        v: reference velocities (N, 3), the same dtype.

    Returns:
        VAE (N,), float64: the difference in the inputs' dtype, its norm in float64."""
    return torch.linalg.vector_norm((as_tensor(v_hat) - as_tensor(v)).double(), dim=-1)


def squared_errors(v_hat, v) -> torch.Tensor:
    """VAE_i^2 of every sample, the terms of VRMSE (eq. 47).

    Args:
        v_hat: estimated velocities (N, 3).
        v: reference velocities (N, 3).

    Returns:
        VAE^2 (N,), float64."""
    return vector_errors(v_hat, v) ** 2


def vrmse(v_hat, v) -> float:
    """VRMSE = sqrt(mean_i VAE_i^2) (eq. 47).

    Args:
        v_hat: estimated velocities (N, 3), a tensor or an array.
        v: reference velocities (N, 3).

    Returns:
        The VRMSE in the velocities' unit (NaN for no samples)."""
    squared = squared_errors(v_hat, v)
    return float(torch.sqrt(squared.sum() / len(squared)))


def vmae(v_hat, v) -> float:
    """VMAE = mean_i VAE_i (eq. 46).

    Args:
        v_hat: estimated velocities (N, 3), a tensor or an array.
        v: reference velocities (N, 3).

    Returns:
        The VMAE in the velocities' unit (NaN for no samples)."""
    errors = vector_errors(v_hat, v)
    return float(errors.sum() / len(errors))


# scoring.batched.velocity_metrics' keys, in the order tables show them
NAMES = ("vrmse", "vmae", *(f"rmse_{a}" for a in AXES), "r2", "vaf")
