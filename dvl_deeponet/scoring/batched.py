"""The velocity metrics of paper section 4.2 as torchmetrics Metrics: sums over samples, exact across batches, on
the per-sample errors of scoring.metrics (imported where batches are scored: torchmetrics takes a second)."""

from __future__ import annotations

import torch
from torchmetrics import Metric, MetricCollection
from torchmetrics.regression import ExplainedVariance, R2Score

from .metrics import AXES, vector_errors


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
