"""DVL physics: Janus beam geometry, least squares, the paper's noise model and beam outages."""

from __future__ import annotations

import math
import os
import random
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

#: Default Janus geometry of the paper: beam angle 20 deg, azimuths 45 + 90 (i-1) deg.
BEAM_ANGLE_DEG = 20.0
AZIMUTHS_DEG = (45.0, 135.0, 225.0, 315.0)


def beam_matrix(angle_deg: float = BEAM_ANGLE_DEG, azimuths_deg: Sequence[float] = AZIMUTHS_DEG) -> torch.Tensor:
    """Beam matrix H (eq. 1): row i is b_i = [cos psi_i sin alpha, sin psi_i sin alpha, cos alpha]."""
    alpha = math.radians(angle_deg)
    psi = torch.tensor([math.radians(a) for a in azimuths_deg], dtype=torch.float64)
    rows = [torch.cos(psi) * math.sin(alpha), torch.sin(psi) * math.sin(alpha), torch.full_like(psi, math.cos(alpha))]
    return torch.stack(rows, dim=1)


def least_squares(y: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """Full least squares v = (H^T H)^-1 H^T y (eq. 4), batched over the leading dims of y (..., 4)."""
    return y @ torch.linalg.pinv(H).to(y.dtype).T


def normal_matrix(mask: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """H^T M H per sample of mask (B, 4): the available beams' information (eq. 4 on y^p = M y, eq. 7)."""
    return torch.einsum("bi,ij,ik->bjk", mask, H, H)


def normal_equations(y: torch.Tensor, mask: torch.Tensor, H: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(H^T M H, H^T M y) per sample of y, mask (B, 4): the available beams' information (eq. 4 on y^p = M y, eq. 7)."""
    return normal_matrix(mask, H), torch.einsum("bi,ij,bi->bj", mask, H, y)


def well_posed(normal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(H^T M H where rank(M H) = 3, else I; defined): the normal matrices made safe to solve or invert, and which
    epochs have a unique LS solution (fewer than three beams: underdetermined, eq. 10)."""
    defined = torch.linalg.matrix_rank(normal) == 3
    eye = torch.eye(3, dtype=normal.dtype).expand_as(normal)
    return torch.where(defined[:, None, None], normal, eye), defined


def reduced_least_squares(y: torch.Tensor, mask: torch.Tensor, H: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reduced LS on the available beams (eq. 4 on y^p = M y, eq. 7): v = (H^T M H)^-1 H^T M y where rank(M H) = 3.

    Returns (v, defined); v is NaN where fewer than three beams are available (the problem is
    underdetermined, rank(H_p) < 3), and `defined` marks the epochs with a unique solution.
    """
    normal, rhs = normal_equations(y, mask.to(y.dtype), H.to(y.dtype))
    safe, defined = well_posed(normal)  # the solve stays finite where undefined
    v = torch.linalg.solve(safe, rhs.unsqueeze(-1)).squeeze(-1)
    return torch.where(defined[:, None], v, torch.full_like(v, float("nan"))), defined


@dataclass(frozen=True)
class NoiseModel:
    """Beam error model of section 4.1 (eq. 44): y~ = (1 + s) H v + b 1_4 + sigma eps, eps ~ N(0, I_4)."""

    scale: float = 0.007
    bias: float = 0.001
    sigma: float = 0.042

    def __call__(self, clean_beams: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Corrupt clean beams H v (N, 4) with scale factor, bias and white noise drawn from rng."""
        eps = rng.standard_normal(clean_beams.shape)
        return (1.0 + self.scale) * clean_beams + self.bias + self.sigma * eps


def outage_mask(n_epochs: int, rng: np.random.Generator, every: int = 2, max_missing: int = 2) -> np.ndarray:
    """Beam availability m_k (eq. 5): at every `every`-th epoch, 1..max_missing random beams are removed."""
    mask = np.ones((n_epochs, 4), dtype=bool)
    for k in range(every - 1, n_epochs, every):
        n_missing = rng.integers(1, max_missing + 1)
        mask[k, rng.choice(4, size=n_missing, replace=False)] = False
    return mask


def trajectory_rng(seed: int, trajectory: int, *epoch: int) -> np.random.Generator:
    """Generator seeded by (noise seed, trajectory id): every model, split and window sees the same inputs.

    An extra `epoch` draws that epoch's fresh training noise (data.noise.resample_train).
    """
    return np.random.default_rng([seed, trajectory, *epoch])


DRAW_STREAM = 999_999  # the test-noise draws' stream: [seed, trajectory, DRAW_STREAM, d] is no training epoch's seed


def draw_rng(seed: int, trajectory: int, draw: int) -> np.random.Generator:
    """Generator of the d-th redraw of eq. 44 on a validation or test trajectory (the drift score's draws): seeded by
    (noise seed, trajectory, d) alone, so every estimator and split of a study scores the same K draws."""
    return np.random.default_rng([seed, trajectory, DRAW_STREAM, draw])


def epoch_seed(seed: int, epoch: int) -> int:
    """A torch seed derived from (seed, epoch), so an epoch draws the same whether or not training resumed."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's and torch's global generators with `seed`, as Lightning's seed_everything(seed,
    workers=True) does (its PL_GLOBAL_SEED and PL_SEED_WORKERS tell a Trainer built later), without Lightning."""
    os.environ["PL_GLOBAL_SEED"] = str(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    os.environ["PL_SEED_WORKERS"] = "1"
