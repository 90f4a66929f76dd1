"""Velocity Kalman filter in beam space: a model-based reference that serves any number of beams."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..errors import ConfigError
from ..physics import beam_matrix, normal_equations
from .base import Estimator, grid_vrmse
from .covariance import symmetric


class KalmanFilter(Estimator):
    """Random-walk velocity filter over the window: v_k = v_{k-1} + w_k, y_k = M_k H v_k + n_k.

    Q = q^2 I (m/s per epoch) and R = sigma^2 I; a missing beam is an absent row of M_k H, so epochs
    with fewer than three beams still update the components the remaining beams observe, and the
    filter serves variants I, II and III alike. It is written in information form,

        P_k^-1 = (P_{k-1} + Q)^-1 + H^T M_k H / sigma^2,   v_k = P_k ((P_{k-1} + Q)^-1 v_{k-1} + H^T M_k y_k / sigma^2),

    started from a weak prior (v = 0, P = prior_std^2 I) at the first epoch of the window, so with four
    beams its first estimate is LS. It is causal: v_hat_k uses epochs k-W+1 .. k only; the window
    (`data.window`, 20 in conf/model/kf.yaml) bounds its memory. `process_noise` is tuned on the
    validation trajectories (`tune`); `grid` holds the candidates. The choice is fitted state (the buffer
    `fitted_q`, in the checkpoint): `process_noise` reads it as the float it was given.

    Args:
        process_noise: q (m/s per epoch), until `tune` chooses one.
        sigma: the beams' noise std (m/s).
        prior_std: the prior's std (m/s).
        grid: candidates for q; empty: nothing is tuned.
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).

    Raises:
        ConfigError: process_noise or sigma not > 0.
    """

    name = "kf"
    reports_covariance = True  # its posterior P
    inputs = frozenset({"beams", "mask", "y"})  # y: the output dtype

    def __init__(
        self,
        process_noise: float = 0.05,
        sigma: float = 0.042,
        prior_std: float = 10.0,
        grid: Sequence[float] = (),
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
    ):
        super().__init__()
        if process_noise <= 0 or sigma <= 0:
            raise ConfigError(f"model.estimator: process_noise={process_noise} and sigma={sigma} must be > 0")
        self.register_fitted("fitted_q", torch.tensor(float(process_noise), dtype=torch.float64))
        self.sigma = float(sigma)
        self.prior_std = float(prior_std)
        self.grid = [float(q) for q in grid]
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg), persistent=False)

    @property
    def process_noise(self) -> float:
        """q (m/s per epoch): as a Python float, so the filter's arithmetic is that of the float it was given."""
        return float(self.fitted_q)

    @process_noise.setter
    def process_noise(self, q: float) -> None:
        self.fitted_q.fill_(q)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The filtered velocity (B, 3), m/s, at each window's last epoch, with the fitted q."""
        return self.filter(batch["beams"].double(), batch["mask"].double(), self.process_noise).to(batch["y"].dtype)

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The filtered velocity and its posterior covariance P at each window's last epoch."""
        v, P = self.posterior(batch["beams"].double(), batch["mask"].double(), self.process_noise)
        dtype = batch["y"].dtype
        return v.to(dtype), symmetric(P, dtype)

    def filter(self, beams: torch.Tensor, mask: torch.Tensor, q: float) -> torch.Tensor:
        """Filtered velocity at the last epoch of each window.

        Args:
            beams: the beams (B, W, 4), m/s.
            mask: their availability (B, W, 4).
            q: the process noise (m/s per epoch).

        Returns:
            v (B, 3), m/s.
        """
        return self.posterior(beams, mask, q)[0]

    def posterior(self, beams: torch.Tensor, mask: torch.Tensor, q: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior mean and covariance at the last epoch of each window.

        Args:
            beams: the beams (B, W, 4), m/s.
            mask: their availability (B, W, 4).
            q: the process noise (m/s per epoch).

        Returns:
            (v (B, 3) in m/s, P (B, 3, 3)).
        """
        H = self.beam_matrix
        b = beams.shape[0]
        eye = torch.eye(3, dtype=beams.dtype)
        v = torch.zeros(b, 3, dtype=beams.dtype)
        P = (self.prior_std**2 * eye).expand(b, 3, 3)
        for k in range(beams.shape[1]):
            prior_info = torch.linalg.inv(P + (q**2 * eye if k else 0 * eye))
            normal, observed = normal_equations(beams[:, k], mask[:, k], H)
            info = prior_info + normal / self.sigma**2
            rhs = (prior_info @ v[..., None]).squeeze(-1) + observed / self.sigma**2
            P = torch.linalg.inv(info)
            v = (P @ rhs[..., None]).squeeze(-1)
        return v, P

    def tune(self, validation: list[dict[str, torch.Tensor]], training=()) -> dict[str, float]:
        """Pick process_noise from `grid` by VRMSE on validation batches (before training).

        The VRMSE of every candidate stays in `tuning_scores`.

        Args:
            validation: the validation batches.
            training: unused.

        Returns:
            The choice {"process_noise": q}.
        """
        scores = grid_vrmse(self.grid, lambda q: (self.filter(b["beams"].double(), b["mask"].double(), q)
                                                  - b["v"].double() for b in validation))
        if scores:
            self.process_noise = min(scores, key=scores.get)
        self.tuning_scores = scores
        return {"process_noise": self.process_noise}
