"""Velocity metrics of paper section 4.2: plain functions over arrays, and torchmetrics Metrics (sums, exact across
batches) built on the same per-sample errors.

VAE_i = ||v_hat_i - v_i||_2 (eq. 45) is `vector_errors`; VMAE (eq. 46) and VRMSE (eq. 47) are its mean and the root
of its square's mean. Every VRMSE of the project (a run's metrics, predict's scores, the drift score's columns, the
rescoring) is this one: the difference taken in the inputs' dtype, the norm and the sums in float64.
"""

from __future__ import annotations

import numpy as np
import torch
from torchmetrics import Metric, MetricCollection
from torchmetrics.regression import ExplainedVariance, R2Score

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


class _VectorError(Metric):
    """Accumulates the vector error VAE_i (`vector_errors`) as sums over samples."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def _errors(self, preds: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return vector_errors(preds, target)

    def update(self, preds: torch.Tensor, target: torch.Tensor) -> None:
        self.total += self._reduce(self._errors(preds, target))
        self.count += preds.shape[0]


class VRMSE(_VectorError):
    """VRMSE = sqrt(mean_i VAE_i^2) (eq. 47), over every batch updated; one update gives `vrmse`."""

    def _reduce(self, vae):
        return (vae**2).sum()

    def compute(self):
        return torch.sqrt(self.total / self.count)


class VMAE(_VectorError):
    """VMAE = mean_i VAE_i (eq. 46), over every batch updated; one update gives `vmae`."""

    def _reduce(self, vae):
        return vae.sum()

    def compute(self):
        return self.total / self.count


class AxisRMSE(VRMSE):
    """RMSE of one velocity component (the per-axis VRMSE_x/y/z of Table 8)."""

    def __init__(self, axis: int, **kwargs):
        super().__init__(**kwargs)
        self.axis = axis

    def _errors(self, preds, target):
        return (preds[:, self.axis] - target[:, self.axis]).double().abs()


NAMES = ("vrmse", "vmae", *(f"rmse_{a}" for a in AXES), "r2", "vaf")  # velocity_metrics' keys, as tables show them


def velocity_metrics(prefix: str = "") -> MetricCollection:
    """VRMSE, VMAE, per-axis RMSE, mean R^2 over the axes and VAF (%) averaged over the axes (eqs. 45-49)."""
    metrics = {
        "vrmse": VRMSE(),
        "vmae": VMAE(),
        **{f"rmse_{a}": AxisRMSE(i) for i, a in enumerate(AXES)},
        "r2": R2Score(multioutput="uniform_average"),
        # VAF_j = [1 - var(x_j - x_hat_j) / var(x_j)] * 100 is the explained variance in percent.
        "vaf": ExplainedVariance(multioutput="uniform_average") * 100.0,
    }
    return MetricCollection(metrics, prefix=prefix)
