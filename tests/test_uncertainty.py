"""The covariances and their scores: LS's analytic covariance against its errors, the scores of an estimator whose
errors are exactly N(0, P), the Gauss-Markov fit and position covariance against simulation, the recalibration reading
validation only, and the variance head leaving the point estimate's training alone."""

import math

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from dvl_deeponet.errors import InputError
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.models.covariance import check_covariance, ls_covariance
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.physics import beam_matrix, reduced_least_squares
from dvl_deeponet.scoring.uncertainty import (
    chi2_3_cdf,
    fit_correlation,
    position_covariance,
    reliability,
    uncertainty_scores,
)
from dvl_deeponet.training.build import build_module, recalibrate

SIGMA = 0.042
N = 40_000


def random_covariances(g: torch.Generator, n: int) -> torch.Tensor:
    """n positive-definite 3 x 3 covariances of stds ~0.01-0.1 m/s and random correlations."""
    A = 0.05 * torch.randn(n, 3, 3, generator=g, dtype=torch.float64)
    return A @ A.transpose(1, 2) + 1e-4 * torch.eye(3, dtype=torch.float64)


@pytest.mark.parametrize("missing", [None, 2])
def test_the_analytic_ls_covariance_is_that_of_its_errors(missing):
    """Beams y = H v + sigma eps, four or three of them: LS's error covariance is sigma^2 (H^T M H)^-1 (eq. 4)."""
    g = torch.Generator().manual_seed(1)
    H = beam_matrix().double()
    v = torch.randn(N, 3, generator=g, dtype=torch.float64)
    y = v @ H.T + SIGMA * torch.randn(N, 4, generator=g, dtype=torch.float64)
    mask = torch.ones(N, 4, dtype=torch.float64)
    if missing is not None:
        mask[:, missing] = 0
    v_ls, _ = reduced_least_squares(y, mask, H)
    error = v_ls - v
    empirical = error.T @ error / N
    P = ls_covariance(mask, H, SIGMA)[0]
    # each entry within 4 standard errors of its sampling distribution, sqrt((P_ii P_jj + P_ij^2) / N)
    standard_error = torch.sqrt((P.diagonal()[:, None] * P.diagonal()[None, :] + P**2) / N)
    assert ((empirical - P).abs() <= 4 * standard_error).all()
    if missing is None:  # the figures: sigma_x = sigma_y ~ 0.087, sigma_z ~ 0.022 m/s at 20 deg
        assert P.diagonal().sqrt().numpy() == pytest.approx([0.0868, 0.0868, 0.0224], abs=5e-4)


def test_ls_has_no_covariance_where_it_is_undefined():
    H = beam_matrix().double()
    mask = torch.tensor([[1.0, 1, 0, 0], [1, 1, 1, 0]], dtype=torch.float64)
    P = ls_covariance(mask, H, SIGMA)
    assert torch.isnan(P[0]).all() and torch.isfinite(P[1]).all()


def test_an_estimator_with_gaussian_errors_gets_the_nominal_scores():
    """Errors exactly N(0, P): coverage at the nominal levels, the known expected NLL, a diagonal reliability curve;
    the same errors under 4 P (too wide) and P / 4 (too narrow) move the coverage the way they must."""
    g = torch.Generator().manual_seed(2)
    P = random_covariances(g, N)
    error = (torch.linalg.cholesky(P) @ torch.randn(N, 3, 1, generator=g, dtype=torch.float64)).squeeze(-1)
    v = torch.randn(N, 3, generator=g, dtype=torch.float64)
    scores = uncertainty_scores(v + error, P, v)
    binomial = lambda p: 400 * math.sqrt(p * (1 - p) / N)  # 4 standard errors, in %  # noqa: E731
    assert scores["coverage_68"] == pytest.approx(68.27, abs=binomial(0.6827))
    assert scores["coverage_95"] == pytest.approx(95.45, abs=binomial(0.9545))
    expected_nll = float((0.5 * (3 * math.log(2 * math.pi) + torch.logdet(P) + 3)).mean())
    assert scores["nll"] == pytest.approx(expected_nll, abs=4 * math.sqrt(1.5 / N))  # Var(chi^2_3 / 2) = 1.5
    assert scores["sharpness"] == pytest.approx(float(torch.sqrt(P.diagonal(dim1=1, dim2=2).sum(1) / 3).mean()))
    assert reliability(v + error, P, v) == pytest.approx(np.linspace(0.05, 0.95, 19), abs=0.01)
    assert uncertainty_scores(v + error, 4 * P, v)["coverage_68"] > 95
    assert uncertainty_scores(v + error, P / 4, v)["coverage_95"] < 70


def test_the_chi2_quantiles_are_those_of_three_degrees_of_freedom():
    assert chi2_3_cdf(np.array([3.53, 8.02])) == pytest.approx([0.6827, 0.9545], abs=5e-4)  # 3.53 is 3.527 rounded


def ar1(rho: float, n: int, rng: np.random.Generator, size=(3,)) -> np.ndarray:
    z = np.empty((n, *size))
    z[0] = rng.standard_normal(size)
    for k in range(1, n):
        z[k] = rho * z[k - 1] + math.sqrt(1 - rho**2) * rng.standard_normal(size)
    return z


@pytest.mark.parametrize("rho", [0.0, 0.6, 0.95])
def test_the_gauss_markov_fit_finds_the_correlation(rho):
    rng = np.random.default_rng(3)
    runs = [ar1(rho, 2000, rng) for _ in range(3)]
    assert fit_correlation(runs) == pytest.approx(rho, abs=0.08)


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_the_position_covariance_is_that_of_the_integrated_errors(rho):
    """d_N = sum_k R_k L_k z_k dt_k with z a Gauss-Markov sequence, simulated: its covariance is D_N."""
    rng = np.random.default_rng(4)
    n, draws = 120, 4000
    t = np.cumsum(rng.uniform(0.9, 1.1, n))
    heading = np.cumsum(rng.normal(0, 0.1, n))
    c, s = np.cos(heading), np.sin(heading)
    R = np.zeros((n, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1
    P = random_covariances(torch.Generator().manual_seed(5), n).numpy()
    D = position_covariance(t, R, P, rho)[-1]
    z = np.moveaxis(ar1(rho, n, rng, size=(draws, 3)), 0, 1)  # (draws, n, 3)
    e = np.einsum("kij,dkj->dki", np.linalg.cholesky(P), z)
    dt = np.diff(t, prepend=t[0])
    d = np.einsum("kij,dkj->di", R[:, :2], e * dt[None, :, None])
    empirical = d.T @ d / draws
    assert empirical == pytest.approx(D, rel=0.1, abs=0.05 * np.sqrt(np.outer(D.diagonal(), D.diagonal())).max())


def test_a_covariance_that_is_not_one_is_refused_in_one_line():
    v = torch.zeros(3, 3)
    P = torch.eye(3).repeat(3, 1, 1) * 1e-3
    check_covariance(P, v, "ls")
    P[1, 2, 2] = -1e-3
    with pytest.raises(InputError, match=r"^ls: the covariance of epoch 1 is not a finite, symmetric positive-definite"
                                         r" matrix [^\n]*$"):
        check_covariance(P, v, "ls")
    P[1, 2, 2] = float("nan")
    with pytest.raises(InputError, match="epoch 1"):
        check_covariance(P, v, "ls")
    v[1] = float("nan")  # an undefined estimate: its covariance is undefined too
    check_covariance(P, v, "ls")


def test_the_recalibration_reads_validation_only(compose_cfg):
    """LS on S1: the recalibration (c, rho) does not move when the test trajectories change; it does when the
    validation ones do (so the test could fail)."""
    cfg = compose_cfg("model=ls", "data.drift_draws=0")
    datamodule = instantiate(cfg.data, seed=0, _convert_="all")
    datamodule.setup()
    estimator = build_estimator(cfg)
    fitted = recalibrate(estimator, datamodule, None)
    assert 0.8 < fitted["covariance_scale"] < 1.25  # the analytic covariance at the noise model's sigma is about right
    assert 90 < fitted["coverage_95_held_out"] < 99  # a scale fitted on one validation trajectory, on the other
    test = datamodule.samples["test"]
    test["y"] = test["y"] * 3.0  # a test noise three times the validation one
    assert recalibrate(estimator, datamodule, None) == fitted
    val = datamodule.samples["val"]
    val["y"] = val["y"] + 0.05 * torch.randn(val["y"].shape, generator=torch.Generator().manual_seed(0))
    assert recalibrate(estimator, datamodule, None)["covariance_scale"] > 1.3 * fitted["covariance_scale"]


def test_the_variance_head_leaves_the_point_estimate_s_gradient_alone(compose_cfg):
    """The head's NLL is of the detached estimate: the network's gradient is eq. 34's with or without the head."""
    plain_cfg = compose_cfg("model=cnn")
    head_cfg = compose_cfg("model=cnn", "uncertainty=head")
    torch.manual_seed(0)
    plain = build_module(plain_cfg, build_estimator(plain_cfg))
    torch.manual_seed(0)
    headed = build_module(head_cfg, build_estimator(head_cfg))
    assert headed.estimator.trains_covariance and headed.estimator.reports_covariance
    from test_protocol import contract_batch

    batch = contract_batch(plain_cfg, b=16)
    plain.losses(batch)["loss"].backward()
    terms = headed.losses(batch)
    assert "loss_nll" in terms
    terms["loss"].backward()
    for (name, p), q in zip(plain.estimator.named_parameters(), headed.estimator.network.parameters(), strict=True):
        assert torch.equal(p.grad, q.grad), name
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in headed.estimator.head.parameters())


def test_ls_reports_its_covariance_through_estimate():
    ls = LeastSquares(sigma=SIGMA)
    ls.add_calibration()
    ls.covariance_scale.fill_(2.0)
    mask = torch.ones(2, 1, 4)
    batch = {"y": torch.tensor([[0.5, 0.4, 0.3, 0.2], [0.1, 0.2, 0.3, 0.4]], dtype=torch.float64), "mask": mask}
    v, P = ls.estimate(batch)
    assert torch.equal(v, ls(batch))
    assert torch.allclose(P, 2.0 * ls_covariance(mask[:, -1], beam_matrix().double(), SIGMA))


def test_a_seed_ensemble_s_covariance_is_its_members_mixture():
    """The report's ensemble of logged predictions: the mean of the members' covariances plus their spread, as
    models.ensemble.SeedEnsemble gives it."""
    import pandas as pd

    from dvl_deeponet.models.ensemble import SeedEnsemble
    from dvl_deeponet.report.ensemble import covariance_scores, ensemble_mean
    from dvl_deeponet.scoring.predictions import covariance_columns, covariance_matrices

    g = torch.Generator().manual_seed(6)
    members = [LeastSquares(sigma=s) for s in (0.03, 0.06)]
    batch = {"y": 0.5 + 0.1 * torch.randn(50, 4, generator=g, dtype=torch.float64), "mask": torch.ones(50, 1, 4)}
    estimates = [m.estimate(batch) for m in members]
    shifted = [(v + 0.01 * k, P) for k, (v, P) in enumerate(estimates)]  # members that disagree
    frames = {k: pd.DataFrame({"trajectory": 4, "t": np.arange(50.0), "v_true_x": 0.0, "v_true_y": 0.0,
                               "v_true_z": 0.0, "v_pred_x": v[:, 0], "v_pred_y": v[:, 1], "v_pred_z": v[:, 2]}
                              | covariance_columns(P.numpy())) for k, (v, P) in enumerate(shifted)}
    mean, why = ensemble_mean(frames)
    assert why == ""
    v = torch.stack([s[0] for s in shifted])
    spread = v - v.mean(0)
    expected = torch.stack([s[1] for s in shifted]).mean(0) + torch.einsum("nbi,nbj->bij", spread, spread) / 2
    assert np.allclose(covariance_matrices(mean), expected.numpy())
    ensemble = SeedEnsemble(members)
    assert ensemble.reports_covariance
    _, P = ensemble.estimate(batch)  # the members agree on v (the same LS): their mixture is their mean P
    assert torch.allclose(P, torch.stack([e[1] for e in estimates]).mean(0))
    scores = covariance_scores(mean, "val_")
    assert set(scores) == {"val_nll_mean", "val_coverage_68_mean", "val_coverage_95_mean",
                           "val_coverage_95_held_out_mean"}
    assert scores["val_coverage_95_held_out_mean"] == scores["val_coverage_95_mean"]
