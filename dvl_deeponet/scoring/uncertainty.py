"""How well an estimator knows its own error (docs/design.md "Uncertainty"): the Gaussian NLL of the velocity, the
coverage of its 68.3 % and 95.4 % ellipsoids, its sharpness, the reliability curve, and the recalibration fitted on
the validation trajectories: a scale c on the covariance and the first-order Gauss-Markov correlation rho of
consecutive epochs' whitened errors, which the position covariance integrates (`position_covariance`)."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..models.covariance import whitened as whitened_error

# chi^2_3 quantiles of the 1-, 2-sigma probabilities 68.3 % and 95.4 %: a 3-D Gaussian error lies inside
# e^T P^-1 e <= q with these probabilities
COVERAGE = {"coverage_68": (0.6827, 3.53), "coverage_95": (0.9545, 8.02)}
ELLIPSE_95 = -2 * math.log(1 - 0.95)  # chi^2_2 quantile of 95 %: the horizontal position ellipse
LEVELS = np.linspace(0.05, 0.95, 19)  # the reliability curve's nominal coverages
RHO_GRID = np.concatenate([np.linspace(0.0, 0.9, 10), 1 - np.geomspace(0.09, 1e-4, 30)])


def chi2_3_cdf(x: np.ndarray) -> np.ndarray:
    """P(chi^2_3 <= x) = erf(sqrt(x/2)) - sqrt(2x/pi) exp(-x/2)."""
    x = np.maximum(np.asarray(x, dtype=np.float64), 0.0)
    return np.vectorize(math.erf)(np.sqrt(x / 2)) - np.sqrt(2 * x / math.pi) * np.exp(-x / 2)


def whitened(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """z = L^-1 (v_hat - v), P = L L^T, and log det P, in float64, per epoch (models.covariance.whitened).

    Args:
        v_hat: the estimates (N, 3).
        P: their covariances (N, 3, 3), positive definite.
        v: the true velocities (N, 3).

    Returns:
        (z (N, 3), log det P (N,)).
    """
    return whitened_error(v_hat.double() - v.double(), P.double())


def uncertainty_scores(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor) -> dict[str, float]:
    """The velocity's uncertainty scores over its epochs.

    Args:
        v_hat: the estimates (N, 3), m/s.
        P: their covariances (N, 3, 3), (m/s)^2.
        v: the true velocities (N, 3).

    Returns:
        nll: mean -log N(v; v_hat, P) (nats); coverage_68 and coverage_95: the fractions of epochs whose squared
        Mahalanobis distance e^T P^-1 e lies inside the chi^2_3 quantiles (%); sharpness: the mean predicted std,
        sqrt(trace P / 3) (m/s).
    """
    z, log_det = whitened(v_hat, P, v)
    m2 = (z**2).sum(-1)
    scores = {"nll": float((0.5 * (3 * math.log(2 * math.pi) + log_det + m2)).mean())}
    scores |= {name: 100.0 * float((m2 <= q).double().mean()) for name, (_, q) in COVERAGE.items()}
    scores["sharpness"] = float(torch.sqrt(torch.diagonal(P.double(), dim1=-2, dim2=-1).sum(-1) / 3).mean())
    return scores


def reliability(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor) -> np.ndarray:
    """The reliability curve: at each nominal coverage of LEVELS, the observed fraction of epochs inside that
    chi^2_3 ellipsoid (a calibrated estimator's lies on the diagonal)."""
    z, _ = whitened(v_hat, P, v)
    level = chi2_3_cdf((z**2).sum(-1).numpy())
    return np.array([(level <= p).mean() for p in LEVELS])


def fit_scale(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor) -> float:
    """c such that c P covers 95.4 % of the epochs given: the 95.4 % quantile of e^T P^-1 e over chi^2_3's (8.02).
    Fitted on the validation trajectories; a navigation filter gates and bounds by that ellipsoid."""
    z, _ = whitened(v_hat, P, v)
    return float(torch.quantile((z**2).sum(-1), COVERAGE["coverage_95"][0]) / COVERAGE["coverage_95"][1])


def ar1_block_ratio(rho: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """E[(sum of L consecutive z)^2] / L of a unit AR(1), 1 + 2 sum_{j<L} (1 - j/L) rho^j, for each rho and L.

    Args:
        rho: (R,) correlations of consecutive epochs.
        lengths: (M,) block lengths L.

    Returns:
        (R, M).
    """
    out = np.empty((len(rho), len(lengths)))
    for m, L in enumerate(lengths):
        j = np.arange(1, L)
        out[:, m] = 1 + 2 * ((1 - j / L)[None, :] * rho[:, None] ** j[None, :]).sum(1)
    return out


def fit_correlation(whitened_runs: list[np.ndarray]) -> float:
    """rho of a first-order Gauss-Markov error z_k = rho z_{k-1} + sqrt(1 - rho^2) w_k, fitted to how the whitened
    errors' sums grow with their length: for each L = 1, 2, 4, ... (at least 8 blocks of a trajectory), the mean of
    (sum of L consecutive z)^2 / L over every block, axis and trajectory, against the AR(1)'s (`ar1_block_ratio`),
    least squares in log, relative to L = 1 (the scale is c's). A bias that persists grows like L: rho near 1.

    Args:
        whitened_runs: per validation trajectory, its whitened errors z (N, 3) in time order.

    Returns:
        rho in [0, 1).
    """
    longest = max(len(z) for z in whitened_runs)
    lengths = 2 ** np.arange(0, int(np.log2(max(longest // 8, 1))) + 1)
    observed = []
    for L in lengths:
        sums = [z[: len(z) // L * L].reshape(-1, L, z.shape[1]).sum(1) for z in whitened_runs if len(z) >= 8 * L]
        observed.append(np.mean(np.concatenate(sums) ** 2) / L)
    observed = np.array(observed) / observed[0]
    model = ar1_block_ratio(RHO_GRID, lengths)
    misfit = ((np.log(model) - np.log(observed)[None, :]) ** 2).sum(1)
    return float(RHO_GRID[int(np.argmin(misfit))])


def position_covariance(t: np.ndarray, rotation: np.ndarray, P: np.ndarray, rho: float) -> np.ndarray:
    """Cov(d_k) of the horizontal drift d_k = sum_{j=1..k} R_j e_j dt_j (scoring.drift) when the velocity errors are
    e_j = L_j z_j, P_j = L_j L_j^T, z a unit first-order Gauss-Markov sequence of correlation rho.

    With A_j = [R_j L_j]_NE dt_j, C_k = Cov(d_k, z_k) and D_k = Cov(d_k), from D_0 = 0, C_0 = 0:
    C_k = rho C_{k-1} + A_k,   D_k = D_{k-1} + A_k A_k^T + rho (C_{k-1} A_k^T + A_k C_{k-1}^T).

    Args:
        t: the epochs' times (N,), s, float64.
        rotation: R_k (N, 3, 3), body to NED.
        P: the covariances (N, 3, 3), body frame.
        rho: the correlation of consecutive epochs.

    Returns:
        D_k (N, 2, 2), m^2.
    """
    A = np.einsum("kij,kjl->kil", rotation[:, :2], np.linalg.cholesky(P)) * np.diff(t, prepend=t[0])[:, None, None]
    C, D = np.zeros((2, 3)), np.zeros((len(t), 2, 2))
    for k in range(1, len(t)):
        a = A[k]
        cross = rho * C @ a.T
        D[k] = D[k - 1] + a @ a.T + cross + cross.T
        C = rho * C + a
    return D


def inside_ellipse(d: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Whether each final drift d (..., 2) lies inside the predicted 95 % ellipse d^T D^-1 d <= chi^2_2(95 %)."""
    return np.einsum("...i,...ij,...j->...", d, np.linalg.inv(D), d) <= ELLIPSE_95


def fit_calibration(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor, traj: torch.Tensor,
                    t: torch.Tensor) -> tuple[float, float]:
    """The recalibration of a covariance on the validation trajectories: c (`fit_scale`), then rho
    (`fit_correlation`) of the errors whitened by c P, each trajectory's in time order.

    Args:
        v_hat: the validation estimates (N, 3), their epochs with a defined estimate.
        P: their covariances (N, 3, 3), before recalibration.
        v: the true velocities (N, 3).
        traj: each epoch's trajectory (N,).
        t: each epoch's time (N,), s.

    Returns:
        (c, rho).
    """
    c = fit_scale(v_hat, P, v)
    z, _ = whitened(v_hat, c * P.double(), v)
    runs = []
    for i in torch.unique(traj):
        rows = torch.nonzero(traj == i).squeeze(1)
        runs.append(z[rows[torch.argsort(t[rows])]].numpy())
    return c, fit_correlation(runs)


def held_out_coverage(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor, traj: torch.Tensor) -> dict[str, float]:
    """The validation coverage of a recalibration not fitted on the epochs it covers: each validation trajectory's
    epochs under the scale c fitted on the others (`fit_scale`), pooled. The recalibration makes the validation
    coverage 95.4 % by construction; this says how well a scale fitted on some trajectories carries to another.

    Args:
        v_hat: the validation estimates (N, 3), their epochs with a defined estimate.
        P: their covariances (N, 3, 3), before recalibration.
        v: the true velocities (N, 3).
        traj: each epoch's trajectory (N,).

    Returns:
        {coverage_68_held_out, coverage_95_held_out} in %; {} with fewer than two validation trajectories.
    """
    ids = torch.unique(traj)
    if len(ids) < 2:
        return {}
    inside = {name: 0 for name in COVERAGE}
    for i in ids:
        fit, held = traj != i, traj == i
        c = fit_scale(v_hat[fit], P[fit], v[fit])
        z, _ = whitened(v_hat[held], c * P[held].double(), v[held])
        m2 = (z**2).sum(-1)
        for name, (_, q) in COVERAGE.items():
            inside[name] += int((m2 <= q).sum())
    return {f"{name}_held_out": 100.0 * count / len(traj) for name, count in inside.items()}
