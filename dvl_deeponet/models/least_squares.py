"""Model-based least squares, the classical DVL solution (eq. 4)."""

from __future__ import annotations

import torch

from ..physics import beam_matrix, reduced_least_squares
from .base import Estimator
from .covariance import ls_covariance, symmetric


class LeastSquares(Estimator):
    """Per-epoch LS on the current measured beams, v = (H^T H)^-1 H^T y (eq. 4); no parameters, no fit.

    Serves variants I and II (four beams). Under the outages of variant III, epochs with fewer than
    three beams have no unique LS solution (rank H_p < 3), so the paper reports no LS number there. Its covariance
    is the analytic sigma^2 (H^T M H)^-1 of the beams used (`ls_covariance`), none where LS is undefined.

    Args:
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).
        sigma: the beams' noise std (m/s), of the covariance.
    """

    variants = ("I", "II")
    name = "ls"
    inputs = frozenset({"y", "mask"})
    reports_covariance = True

    def __init__(self, beam_angle_deg: float = 20.0, azimuths_deg=(45.0, 135.0, 225.0, 315.0), sigma: float = 0.042):
        super().__init__()
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg).float())
        self.sigma = float(sigma)

    def why_not(self, variant: str) -> str:
        """LS is undefined at epochs with fewer than three beams (eq. 10)."""
        return ("LS is undefined at epochs with fewer than three beams (rank(H_k^p) < 3, eq. 10); use model=elc "
                "or model=kf")

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, of the current beams (NaN where fewer than three are available)."""
        v, _ = reduced_least_squares(batch["y"].double(), batch["mask"][:, -1], self.beam_matrix.double())
        return v.to(batch["y"].dtype)

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """v_hat and sigma^2 (H^T M H)^-1 of the current beams (NaN where LS is undefined)."""
        P = ls_covariance(batch["mask"][:, -1], self.beam_matrix.double(), self.noise_std())
        return self(batch), symmetric(P, batch["y"].dtype)

    def noise_std(self) -> float | torch.Tensor:
        """The beams' noise std sigma (m/s) of the covariance."""
        return self.sigma


class CalibratedLeastSquares(LeastSquares):
    """LS (eq. 4) on beams with eq. 44's scale factor and bias removed: (y~ - b) / (1 + s), s and b fitted.

    s and b are common to the four beams (eq. 44) and fitted by least squares on the training trajectories' beams
    against their true projections H v (`fit_beam_errors`; fitted state in the checkpoint). One beam's projection
    barely varies along a track (std ~0.14 m/s), so a fit per beam confounds its scale with its bias (±0.004);
    pooled, the four beams' different mean projections pin both. What a model fitted on the training data can
    learn of eq. 44 without memory: its drift is the white noise's alone, the floor of an estimator without lag.
    The covariance's sigma is the fit's residual std divided by 1 + s (fitted state too).

    Args:
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).
        sigma: the beams' noise std (m/s) until fitted.
    """

    name = "ls-calibrated"

    def __init__(self, beam_angle_deg: float = 20.0, azimuths_deg=(45.0, 135.0, 225.0, 315.0), sigma: float = 0.042):
        super().__init__(beam_angle_deg, azimuths_deg, sigma)
        self.register_fitted("beam_scale", torch.tensor(1.0, dtype=torch.float64))  # 1 + s
        self.register_fitted("beam_bias", torch.tensor(0.0, dtype=torch.float64))  # b, m/s
        self.register_fitted("beam_sigma", torch.tensor(float(sigma), dtype=torch.float64))  # m/s, of calibrated beams

    def tune(self, validation, training=()) -> dict:
        """Fit 1 + s and b on the training batches (before training, as every model-based part is tuned).

        Args:
            validation: unused.
            training: the training batches; none: 1 + s and b stay as they are.

        Returns:
            {}: fitted state, no config value (the checkpoint holds it).
        """
        fitted = fit_beam_errors(training, self.beam_matrix.double())
        if fitted is not None:
            self.beam_scale.fill_(fitted[0])
            self.beam_bias.fill_(fitted[1])
            self.beam_sigma.fill_(fitted[2] / fitted[0])
        return {}  # fitted state, no config value: the checkpoint holds it

    def noise_std(self) -> torch.Tensor:
        """The calibrated beams' noise std (m/s): the fit's residual std / (1 + s)."""
        return self.beam_sigma

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, of the current beams, calibrated."""
        return self.solve(batch["y"], batch["mask"][:, -1])[0].to(batch["y"].dtype)

    def solve(self, beams: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reduced LS (eq. 4 on the available beams, float64) on calibrated beams.

        Args:
            beams: the beams (..., 4), m/s, calibrated here.
            mask: their availability (..., 4).

        Returns:
            (v (..., 3) in m/s, NaN where undefined; defined, where at least three beams are available).
        """
        calibrated = (beams.double() - self.beam_bias) / self.beam_scale
        return reduced_least_squares(calibrated, mask, self.beam_matrix.double())


def fit_beam_errors(training, H: torch.Tensor) -> tuple[float, float, float] | None:
    """(1 + s, b, sigma) of eq. 44, y~_i = (1 + s)(H v)_i + b + sigma eps, fitted by least squares.

    Args:
        training: the training batches; the available beams of the last epoch of every window enter.
        H: the beam matrix (4, 3), float64.

    Returns:
        (1 + s, b in m/s, the residuals' std sigma in m/s); None without training batches.
    """
    y, projection = [], []
    for batch in training:
        available = batch["mask"][:, -1] > 0
        y.append(batch["y"].double()[available])
        projection.append((batch["v"].double() @ H.T)[available])
    if not y:
        return None
    x, y = torch.cat(projection), torch.cat(y)
    design = torch.stack([x, torch.ones_like(x)], dim=1)
    solution = torch.linalg.lstsq(design, y[:, None]).solution
    residual = y - (design @ solution)[:, 0]
    return float(solution[0, 0]), float(solution[1, 0]), float(residual.pow(2).sum().div(len(y) - 2).sqrt())
