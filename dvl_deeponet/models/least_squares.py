"""Model-based least squares, the classical DVL solution (eq. 4)."""

from __future__ import annotations

import torch

from ..physics import beam_matrix, reduced_least_squares
from .base import Estimator


class LeastSquares(Estimator):
    """Per-epoch LS on the current measured beams, v = (H^T H)^-1 H^T y (eq. 4); no parameters, no fit.

    Serves variants I and II (four beams). Under the outages of variant III, epochs with fewer than
    three beams have no unique LS solution (rank H_p < 3), so the paper reports no LS number there.
    """

    variants = ("I", "II")
    name = "ls"
    inputs = frozenset({"y", "mask"})

    def __init__(self, beam_angle_deg: float = 20.0, azimuths_deg=(45.0, 135.0, 225.0, 315.0)):
        super().__init__()
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg).float())

    def why_not(self, variant: str) -> str:
        return ("LS is undefined at epochs with fewer than three beams (rank(H_k^p) < 3, eq. 10); use model=elc "
                "or model=kf")

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        v, _ = reduced_least_squares(batch["y"].double(), batch["mask"][:, -1], self.beam_matrix.double())
        return v.to(batch["y"].dtype)
