"""The IMU-aided filter fusing another estimator's velocity and covariance (models/fused.py): the measurement where the
IMU is worthless, propagation where the measurement is undefined, weights that follow the covariance, its configs."""

from __future__ import annotations

import pytest
import torch
from test_inertial import trajectory, two_beams_at_the_end, with_mask
from test_protocol import contract_batch

from dvl_deeponet.errors import ConfigError, VariantError
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.models.fused import FusedFilter
from dvl_deeponet.models.inertial import skew
from dvl_deeponet.models.kalman import KalmanFilter
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.training.build import build_module

W = 20


def noisy(batch: dict, std: float = 0.05, seed: int = 3) -> dict:
    """The batch with white beam noise of `std` (m/s) on its available beams."""
    g = torch.Generator().manual_seed(seed)
    beams = (batch["beams"] + std * torch.randn(batch["beams"].shape, generator=g, dtype=torch.float64)) * batch["mask"]
    return batch | {"beams": beams, "y": beams[:, -1]}


def test_with_a_worthless_imu_the_fused_velocity_is_the_measurement():
    """q_v huge: the propagated prior carries no information, so the posterior is LS of the four current beams and
    its covariance LS's sigma^2 (H^T H)^-1."""
    batch = noisy(trajectory(8, W, seed=1))
    ls = LeastSquares(sigma=0.05)
    fused = FusedFilter(ls, window=W, process_noise=1e6, bias_noise=1e6)
    v, P = fused.velocity_covariance(batch)
    torch.testing.assert_close(v, ls(batch), atol=1e-10, rtol=0)
    torch.testing.assert_close(P, ls.velocity_covariance(batch)[1], atol=1e-12, rtol=1e-8)
    assert (v - batch["v"]).abs().max() > 1e-3  # the beams' noise is in it: it is the measurement, not v


def test_where_the_measurement_is_undefined_the_filter_propagates():
    # Two beams over the last six epochs: LS is NaN there, and noise-free motion is carried through by the IMU.
    batch = with_mask(trajectory(16, W), two_beams_at_the_end(16, W))
    ls = LeastSquares(sigma=1e-3)  # exact beams: the weak priors shrink nothing
    assert torch.isnan(ls(batch)).all()
    fused = FusedFilter(ls, window=W, process_noise=1e-4, bias_noise=1e-6)
    torch.testing.assert_close(fused(batch).double(), batch["v"], atol=1e-6, rtol=0)
    # At an undefined epoch the posterior is the previous one propagated: x = F x + [a dt, 0], P = F P F^T + Q.
    noise = noisy(trajectory(4, W, seed=2))
    v_m, R_m = fused.measurements(noise)
    imu, q_v, q_b = noise["imu"], 0.05, 0.01
    before, P_before = fused.posterior(v_m[:, :-1], R_m[:, :-1], imu[:, :-1], q_v, q_b)
    undefined = torch.cat([v_m[:, :-1], torch.full_like(v_m[:, -1:], float("nan"))], 1)
    x, P = fused.posterior(undefined, R_m, imu, q_v, q_b)
    F = torch.eye(6, dtype=torch.float64).repeat(4, 1, 1)
    F[:, :3, :3] -= skew(imu[:, -1, 3:])
    F[:, :3, 3:] = -torch.eye(3, dtype=torch.float64)
    expected = (F @ before[..., None]).squeeze(-1) + torch.cat([imu[:, -1, :3], torch.zeros(4, 3)], 1)
    Q = torch.diag(torch.tensor([q_v**2] * 3 + [q_b**2] * 3, dtype=torch.float64))
    torch.testing.assert_close(x, expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(P, F @ P_before @ F.transpose(1, 2) + Q, atol=1e-12, rtol=1e-9)


@pytest.mark.parametrize("sigma", [0.01, 0.05, 0.2])
def test_the_measurement_counts_for_what_its_covariance_says(sigma):
    """The last epoch's update is the Kalman gain of its covariance: v = v^- + P^- (P^- + R)^-1 (v_m - v^-), with
    (v^-, P^-) the propagated prior (the same window with that measurement undefined); a smaller R pulls harder."""
    batch = noisy(trajectory(6, W, seed=4))
    batch = batch | {"beams": batch["beams"].clone()}
    batch["beams"][:, -1] += 0.3  # a jump the IMU does not see: prior and measurement disagree
    batch["y"] = batch["beams"][:, -1]
    pulls = {}
    for s in (sigma, 4 * sigma):
        fused = FusedFilter(LeastSquares(sigma=s), window=W, process_noise=0.02, bias_noise=0.001)
        v_m, R_m = fused.measurements(batch)
        imu = batch["imu"]
        prior, P_prior = fused.posterior(torch.cat([v_m[:, :-1], torch.full_like(v_m[:, -1:], torch.nan)], 1), R_m,
                                         imu, 0.02, 0.001)
        v_prior, P_vv = prior[:, :3], P_prior[:, :3, :3]
        gain = P_vv @ torch.linalg.inv(P_vv + R_m[:, -1])
        expected = v_prior + (gain @ (v_m[:, -1] - v_prior)[..., None]).squeeze(-1)
        v = fused.posterior(v_m, R_m, imu, 0.02, 0.001)[0][:, :3]
        torch.testing.assert_close(v, expected, atol=1e-9, rtol=0)
        pulls[s] = ((v - v_prior).norm(dim=1) / (v_m[:, -1] - v_prior).norm(dim=1))
    assert (pulls[sigma] > pulls[4 * sigma]).all() and (pulls[sigma] < 1).all()


def test_a_measurement_without_a_covariance_or_a_window_that_does_not_fit_is_refused():
    with pytest.raises(ConfigError, match="needs a measurement"):
        FusedFilter(None)
    with pytest.raises(ConfigError, match="measurement_window=21"):
        FusedFilter(LeastSquares(), window=W, measurement_window=21)
    with pytest.raises(ConfigError, match="process_noise=0"):
        FusedFilter(LeastSquares(), window=W, process_noise=0)
    no_covariance = KalmanFilter()
    no_covariance.reports_covariance = False
    with pytest.raises(ConfigError, match="reports no covariance"):
        FusedFilter(no_covariance, window=W)


@pytest.mark.parametrize("measurement", ["ls", "ls_calibrated", "kf"])
def test_the_config_builds_and_serves_i_and_iii_only(compose_cfg, measurement):
    for variant in ("I", "III"):
        cfg = compose_cfg("model=ins_fused", f"measurement={measurement}", f"variant={variant}")
        fused = build_estimator(cfg)
        fused.check_variant(variant)
        assert isinstance(fused, FusedFilter) and fused.calibrated and not fused.learnable
        assert fused.span == cfg.data.window - cfg.model.estimator.measurement_window + 1
        batch = contract_batch(cfg, b=6)
        fused.tune([batch], [batch])
        assert (fused.process_noise, fused.bias_noise) in fused.tuning_scores
        assert fused.process_noise in cfg.model.estimator.grid_q_v and fused.bias_noise in cfg.model.estimator.grid_q_b
        with torch.no_grad():
            v, P = fused.estimate(batch)
        assert torch.isfinite(v).all() and torch.isfinite(P).all()  # LS's undefined epochs are propagated through
        assert (torch.linalg.eigvalsh(P.double()) > 0).all()
    cfg = compose_cfg("model=ins_fused", f"measurement={measurement}", "variant=II")
    with pytest.raises(VariantError, match="variant II"):
        build_estimator(cfg).check_variant("II")


def test_a_learned_measurement_trains_alone_then_is_fused(compose_cfg):
    """With a variance head the network is what trains (its NLL too) on the last sub-window; (q_v, q_b) are chosen
    after training, and the filter applies from then on."""
    cfg = compose_cfg("model=ins_fused", "measurement=cnn_kf_aug", "variant=III")
    fused = build_estimator(cfg)
    fused.check_variant("III")
    assert fused.learnable and fused.trains_covariance and fused.tuned_after_training and not fused.fusing
    batch = contract_batch(cfg, b=6)
    fused.tune([batch], [batch])
    assert not fused.fusing
    no_runs = {k: v for k, v in batch.items() if k not in ("rotation", "dt")}  # no drift loss: no runs of epochs
    assert "loss_nll" in build_module(cfg, fused).losses(no_runs)
    network = fused.measurement
    with torch.no_grad():
        alone = fused(batch)
        torch.testing.assert_close(alone, network(fused.last_sub_window(batch)))
        tuned = fused.tune_trained([batch], [batch])
        assert fused.fusing and tuned.choice == {"process_noise": fused.process_noise, "bias_noise": fused.bias_noise}
        assert not torch.allclose(fused(batch), alone)
        torch.testing.assert_close(fused({k: batch[k] for k in fused.inputs}), fused(batch), rtol=0, atol=0)
    fresh = build_estimator(cfg)
    fresh.load_weights(fused.state_dict())  # the choice travels in the fitted state
    with torch.no_grad():
        assert fresh.fusing and torch.equal(fresh.eval()(batch), fused.eval()(batch))
