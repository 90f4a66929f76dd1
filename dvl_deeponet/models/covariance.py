"""Velocity covariances: least squares' analytic one, and the check every reported covariance passes."""

from __future__ import annotations

import torch

from ..errors import InputError
from ..physics import normal_matrix, well_posed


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
    safe, defined = well_posed(normal_matrix(mask.to(H.dtype), H))
    P = sigma**2 * torch.linalg.inv(safe)
    return torch.where(defined[:, None, None], P, torch.full_like(P, float("nan")))


def not_covariances(P: torch.Tensor, v_hat: torch.Tensor) -> torch.Tensor:
    """Which epochs with a finite v_hat have a covariance that is not finite, symmetric and positive definite (where
    v_hat is NaN, the estimate is undefined and so is its covariance).

    Args:
        P: the covariances (B, 3, 3).
        v_hat: the estimates (B, 3).

    Returns:
        (B,) bool.
    """
    defined = torch.isfinite(v_hat).all(-1)
    Pd = P.double()
    finite = torch.isfinite(Pd).all(-1).all(-1)
    Pd = torch.where(finite[:, None, None], Pd, torch.eye(3, dtype=Pd.dtype))  # Cholesky of finite matrices only
    symmetric = (Pd - Pd.transpose(1, 2)).abs().amax((1, 2)) <= 1e-6 * Pd.abs().amax((1, 2)).clamp_min(1e-30)
    positive = torch.linalg.cholesky_ex(Pd).info == 0
    return defined & ~(finite & symmetric & positive)


def check_covariance(P: torch.Tensor, v_hat: torch.Tensor, name: str) -> None:
    """Stop on a covariance that is not one (`not_covariances`), as on a non-finite velocity.

    Args:
        P: the covariances (B, 3, 3).
        v_hat: the estimates (B, 3).
        name: the estimator, for the message.

    Raises:
        InputError: naming the first epoch whose covariance is not one.
    """
    refused = not_covariances(P, v_hat)
    if bool(refused.any()):
        epoch = int(torch.nonzero(refused)[0])
        raise InputError(f"{name}: the covariance of epoch {epoch} is not a finite, symmetric positive-definite "
                         f"matrix (diagonal {P[epoch].diagonal().tolist()}): its velocity is refused with it")


def whitened(error: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """z = L^-1 e, P = L L^T, and log det P per epoch, in the inputs' dtype: the Gaussian NLL's and the coverage's
    terms, e^T P^-1 e = |z|^2.

    Args:
        error: the errors e (B, 3).
        P: their covariances (B, 3, 3), positive definite.

    Returns:
        (z (B, 3), log det P (B,)).
    """
    L = torch.linalg.cholesky(P)
    z = torch.linalg.solve_triangular(L, error[..., None], upper=False).squeeze(-1)
    return z, 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)


def mixture(v: torch.Tensor, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean and covariance of an equal mixture of N Gaussians (deep ensembles): v_hat = (1/N) sum_n v_n and
    (1/N) sum_n P_n + (1/N) sum_n (v_n - v_hat)(v_n - v_hat)^T.

    Args:
        v: the members' estimates (N, B, 3).
        P: their covariances (N, B, 3, 3).

    Returns:
        (v_hat (B, 3), P (B, 3, 3)).
    """
    v_hat = v.mean(dim=0)
    spread = v - v_hat
    return v_hat, P.mean(dim=0) + torch.einsum("nbi,nbj->bij", spread, spread) / len(v)


def symmetric(P: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """A covariance in the estimate's dtype, symmetrized (the products that made it leave rounding asymmetries)."""
    P = P.to(dtype)
    return 0.5 * (P + P.transpose(-1, -2))
