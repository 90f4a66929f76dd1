"""Velocity covariances: least squares' analytic one, and the check every reported covariance passes."""

from __future__ import annotations

import torch

from ..errors import InputError


def ls_covariance(mask: torch.Tensor, H: torch.Tensor, sigma: float | torch.Tensor) -> torch.Tensor:
    """Cov(v_LS) = sigma^2 (H^T M H)^-1 of reduced LS on the available beams (eq. 4 on y^p = M y, eq. 7), white beam
    noise of std sigma; NaN where fewer than three beams leave LS undefined (rank(M H) < 3).

    Args:
        mask: the beams' availability (B, 4).
        H: the beam matrix (4, 3).
        sigma: the beams' noise std (m/s).

    Returns:
        (B, 3, 3), (m/s)^2, in H's dtype.
    """
    normal = torch.einsum("bi,ij,ik->bjk", mask.to(H.dtype), H, H)
    defined = torch.linalg.matrix_rank(normal) == 3
    eye = torch.eye(3, dtype=H.dtype).expand_as(normal)
    P = sigma**2 * torch.linalg.inv(torch.where(defined[:, None, None], normal, eye))
    return torch.where(defined[:, None, None], P, torch.full_like(P, float("nan")))


def check_covariance(P: torch.Tensor, v_hat: torch.Tensor, name: str) -> None:
    """Stop on a covariance that is not finite, symmetric and positive definite at an epoch with a finite v_hat (where
    v_hat is NaN, the estimate is undefined and so is its covariance), as on a non-finite velocity.

    Args:
        P: the covariances (B, 3, 3).
        v_hat: the estimates (B, 3).
        name: the estimator, for the message.

    Raises:
        InputError: naming the first epoch whose covariance is not one.
    """
    defined = torch.isfinite(v_hat).all(-1)
    Pd = P[defined].double()
    symmetric = (Pd - Pd.transpose(1, 2)).abs().amax((1, 2)) <= 1e-6 * Pd.abs().amax((1, 2)).clamp_min(1e-30)
    positive = torch.linalg.cholesky_ex(Pd).info == 0
    ok = torch.isfinite(Pd).all(-1).all(-1) & symmetric & positive
    if not bool(ok.all()):
        epoch = int(torch.nonzero(defined)[int(torch.nonzero(~ok)[0])])
        raise InputError(f"{name}: the covariance of epoch {epoch} is not a finite, symmetric positive-definite "
                         f"matrix (diagonal {P[epoch].diagonal().tolist()}): its velocity is refused with it")


def symmetric(P: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """A covariance in the estimate's dtype, symmetrized (the products that made it leave rounding asymmetries)."""
    P = P.to(dtype)
    return 0.5 * (P + P.transpose(-1, -2))


