"""Safeguard: a learned estimate is trusted only where the Kalman filter's posterior finds it plausible."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from .base import Estimator
from .kalman import KalmanFilter

INF = math.inf


def gated(v_net: torch.Tensor, v_filter: torch.Tensor, P: torch.Tensor, k: float) -> torch.Tensor:
    """v_f + d min(1, k / m), d = v_net - v_f, m^2 = d^T P^-1 d: v_net pulled onto the filter's k-sigma ellipsoid."""
    d = v_net.double() - v_filter
    m = torch.linalg.solve(P, d[..., None]).squeeze(-1).mul(d).sum(-1).clamp_min(0).sqrt()
    scale = torch.where(m > k, k / m.clamp_min(1e-300), torch.ones_like(m))  # inside the ellipsoid: unchanged
    return v_filter + d * scale[:, None]


class FilterGate(Estimator):
    """The network's velocity where it lies within k standard deviations of the beam-space Kalman filter's
    posterior (v_f, P), else moved onto that ellipsoid (`gated`): k = inf is the network alone, k = 0 the filter.

    The filter sees only this epoch's window of beams, so the gate asks whether the beams can explain the
    network's answer; on inputs unlike the training data (a manoeuvre never seen, an IMU that reads gravity)
    a network can be confidently wrong while the beams still say where the velocity is. `tune` chooses the
    filter's process noise from its grid, then k from `grid`, by VRMSE on the validation trajectories with the
    kept weights (build.tune_safeguard): every setting comes from validation data. While training, k is None
    and the gate is open, so the network learns as it would without it.
    """

    def __init__(self, network: Estimator, filter: KalmanFilter, k: float | None = None,
                 grid: Sequence[float] = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, INF)):
        super().__init__()
        self.network = network
        self.filter = filter
        self.k = None if k is None else float(k)
        self.grid = [float(g) for g in grid]
        if any(g < 0 or math.isnan(g) for g in self.grid) or (self.k is not None and not self.k >= 0):
            raise ValueError(f"k={k} and grid={list(grid)} must be >= 0 (inf: the network alone)")
        self.variants = tuple(v for v in network.variants if v in filter.variants)
        self.name = f"{network.name}+gate"

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        v_net = self.network(batch)
        if self.k is None or self.k == INF:
            return v_net
        v_filter, P = self.filter.posterior(batch["beams"].double(), batch["mask"].double(), self.filter.process_noise)
        return gated(v_net, v_filter, P, self.k).to(v_net.dtype)

    def tune(self, batches: list[dict[str, torch.Tensor]]) -> dict[str, float]:
        """Pick the filter's process noise, then k from `grid`, by VRMSE on validation batches; returns the choice.

        The VRMSE of every k stays in `tuning_scores`, the chosen one in `validation_vrmse`."""
        chosen = self.filter.tune(batches)
        training = self.training
        self.eval()
        with torch.no_grad():
            parts = [(self.network(b).double(), *self.filter.posterior(b["beams"].double(), b["mask"].double(),
                                                                       self.filter.process_noise), b["v"].double())
                     for b in batches]
        self.train(training)
        n = sum(len(v) for *_, v in parts)
        self.tuning_scores = {k: math.sqrt(sum((gated(v_net, v_f, P, k) - v).pow(2).sum().item()
                                               for v_net, v_f, P, v in parts) / n) for k in self.grid}
        self.k = min(self.tuning_scores, key=self.tuning_scores.get)
        self.validation_vrmse = self.tuning_scores[self.k]
        return {"k": self.k, "filter.process_noise": chosen["process_noise"]}
