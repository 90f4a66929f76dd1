"""The IMU-aided velocity filter: exact on its own propagation model, its bias state, outages, the beam calibration,
tuning as fitted state, and a real run that beats LS."""

from __future__ import annotations

import pytest
import torch
from helpers import only_run

from dvl_deeponet.errors import VariantError
from dvl_deeponet.models.inertial import InertialFilter
from dvl_deeponet.models.kalman import KalmanFilter
from dvl_deeponet.physics import beam_matrix, least_squares

H = beam_matrix()


def trajectory(b: int, w: int, seed: int = 0, bias=(0.0, 0.0, 0.0), noise: float = 0.0, dt: float = 1.0):
    """Windows of a constant-acceleration, rotating motion, v_k = v_{k-1} + a dt - (omega x v_{k-1}) dt exactly, with
    its beams H v_k (+ white noise) and IMU [a + bias, omega]; `velocity` holds every epoch's v (B, W, 3)."""
    g = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=g, dtype=torch.float64)  # noqa: E731
    acc = 0.05 * randn(b, 3)
    omega = torch.tensor([0.01, 0.01, 0.05], dtype=torch.float64) * randn(b, 3)
    v = [torch.tensor([1.5, 0.2, 0.05], dtype=torch.float64) + 0.3 * randn(b, 3)]
    for _ in range(1, w):
        v.append(v[-1] + acc * dt - torch.linalg.cross(omega, v[-1]) * dt)
    velocity = torch.stack(v, dim=1)
    beams = velocity @ H.T + noise * randn(b, w, 4)
    imu = torch.cat([acc + torch.tensor(bias, dtype=torch.float64), omega], dim=-1)[:, None].repeat(1, w, 1)
    mask = torch.ones(b, w, 4, dtype=torch.float64)
    return {"beams": beams, "mask": mask, "imu": imu, "y": beams[:, -1], "v": velocity[:, -1], "velocity": velocity}


def with_mask(batch: dict, mask: torch.Tensor) -> dict:
    """The batch with beams outside `mask` removed (y^p = M y, eq. 7)."""
    beams = batch["beams"] * mask
    return batch | {"beams": beams, "mask": mask, "y": beams[:, -1]}


def two_beams_at_the_end(b: int, w: int, last: int = 6) -> torch.Tensor:
    """Full beams, then only beams 0 and 2 over the last `last` epochs: the current beams alone leave v undetermined."""
    mask = torch.ones(b, w, 4, dtype=torch.float64)
    mask[:, -last:, 1] = mask[:, -last:, 3] = 0
    return mask


def test_noise_free_motion_is_recovered_through_an_outage_by_propagation():
    batch = with_mask(trajectory(16, 20), two_beams_at_the_end(16, 20))
    ins = InertialFilter(process_noise=1e-4, bias_noise=1e-6, sigma=1e-3)  # exact beams: the weak priors shrink nothing
    torch.testing.assert_close(ins(batch), batch["v"], atol=1e-7, rtol=0)
    # A random walk (no IMU) lags the same motion by the acceleration of six epochs.
    assert (KalmanFilter(process_noise=0.05)(batch) - batch["v"]).norm(dim=1).max() > 0.01


def test_the_bias_state_absorbs_an_accelerometer_bias():
    bias = (0.02, -0.015, 0.01)
    batch = with_mask(trajectory(16, 20, seed=1, bias=bias), two_beams_at_the_end(16, 20))
    ins = InertialFilter(process_noise=1e-4, bias_noise=1e-6, sigma=1e-3, bias_std=0.05)
    state, _ = ins.posterior(batch["beams"], batch["mask"], batch["imu"], 1e-4, 1e-6)
    torch.testing.assert_close(state[:, 3:], torch.tensor(bias, dtype=torch.float64).expand(16, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(ins(batch), batch["v"], atol=1e-5, rtol=0)
    without = InertialFilter(process_noise=1e-4, bias_noise=1e-9, sigma=1e-3, bias_std=1e-9)  # no room for a bias
    assert (without(batch) - batch["v"]).norm(dim=1).min() > 0.05  # six epochs of an uncorrected bias


def test_the_imu_averages_the_beam_noise_down():
    batch = trajectory(500, 20, seed=2, noise=0.042)
    ls_err = (least_squares(batch["y"], H) - batch["v"]).norm(dim=1).pow(2).mean().sqrt()
    ins_err = (InertialFilter(process_noise=1e-3, bias_noise=1e-5)(batch) - batch["v"]).norm(dim=1).pow(2).mean().sqrt()
    assert ins_err < 0.5 * ls_err  # 0.42: the bias state costs a little of the averaging


def test_missing_beams_give_finite_velocities_and_full_beams_with_large_q_are_least_squares():
    batch = trajectory(64, 20, seed=3, noise=0.042)
    g = torch.Generator().manual_seed(3)
    mask = torch.ones(64, 20, 4, dtype=torch.float64)
    for k in range(1, 20, 2):  # 1-2 beams missing at every second epoch (variant III)
        for i in range(64):
            drop = torch.randperm(4, generator=g)[: 1 + int(torch.randint(2, (1,), generator=g))]
            mask[i, k, drop] = 0
    mask[:, -1, :3] = 0  # a single beam at the current epoch
    v = InertialFilter()(with_mask(batch, mask))
    assert v.shape == (64, 3) and v.dtype == torch.float64 and torch.isfinite(v).all()
    assert (v - batch["v"]).norm(dim=1).pow(2).mean().sqrt() < 0.2
    # Four beams at every epoch and a process noise far above the beams': the filter forgets all but the current epoch.
    loose = InertialFilter(process_noise=100.0, bias_noise=1.0)
    torch.testing.assert_close(loose(batch), least_squares(batch["y"], H), atol=1e-3, rtol=0)


def test_it_serves_the_variants_with_an_imu_and_reads_its_declared_inputs():
    ins = InertialFilter()
    ins.check_variant("I"), ins.check_variant("III")
    with pytest.raises(VariantError, match="variant II .*IMU|IMU.*variant II"):
        ins.check_variant("II")
    batch = trajectory(4, 5)
    inputs = {k: batch[k] for k in ins.inputs}
    torch.testing.assert_close(ins(inputs), ins(batch))
    for key in ins.inputs:
        with pytest.raises(KeyError):
            ins({k: v for k, v in inputs.items() if k != key})
    assert not ins.learnable


def calibration_batches(scale, bias, n: int = 4, b: int = 2000, w: int = 3, seed: int = 4) -> list[dict]:
    """Training batches of beams (1 + s) (H v)_i + b + 0.005 noise, velocities varied enough to separate s and b."""
    g = torch.Generator().manual_seed(seed)
    batches = []
    for _ in range(n):
        v = torch.tensor([1.0, 0.0, 0.2], dtype=torch.float64) + torch.randn(b, w, 3, generator=g, dtype=torch.float64)
        clean = v @ H.T
        beams = (1 + torch.tensor(scale)) * clean + torch.tensor(bias) + 0.005 * torch.randn(
            b, w, 4, generator=g, dtype=torch.float64)
        mask = torch.ones(b, w, 4, dtype=torch.float64)
        mask[: b // 4, -1, 1] = 0  # a missing beam is left out of its fit
        beams = beams * mask
        batches.append({"beams": beams, "mask": mask, "y": beams[:, -1], "v": v[:, -1],
                        "imu": torch.zeros(b, w, 6, dtype=torch.float64)})
    return batches


def test_the_calibration_recovers_the_beams_scale_and_bias_and_removes_them():
    scale, bias = 0.02, 0.01
    training = calibration_batches(scale, bias)
    calibrated, plain = InertialFilter(), InertialFilter(calibrate=False)
    assert calibrated.tune([], training) == {"process_noise": 0.05, "bias_noise": 0.001}  # no grid: no choice
    assert float(calibrated.fitted_beam_scale) == pytest.approx(1 + scale, abs=1e-3)
    assert float(calibrated.fitted_beam_bias) == pytest.approx(bias, abs=1e-3)

    # The same beam errors on a held constant-velocity window: removed by the calibrated filter only.
    v = torch.tensor([[1.8, 0.3, 0.1]], dtype=torch.float64).repeat(8, 1)
    clean = (v @ H.T)[:, None].repeat(1, 10, 1)
    beams = (1 + scale) * clean + bias
    window = {"beams": beams, "mask": torch.ones_like(beams), "imu": torch.zeros(8, 10, 6, dtype=torch.float64),
              "y": beams[:, -1], "v": v}
    plain.tune([], training)
    assert float(plain.fitted_beam_scale) == 1.0  # calibrate=false
    assert (calibrated(window) - v).norm(dim=1).max() < 2e-3 < 1e-2 < (plain(window) - v).norm(dim=1).max()


def test_tune_picks_from_the_grid_on_validation_and_its_choice_is_fitted_state():
    validation = [trajectory(200, 20, seed=5, noise=0.042), trajectory(100, 20, seed=6, noise=0.042)]
    training = calibration_batches(0.01, 0.005, n=1)
    ins = InertialFilter(grid_q_v=[1e-3, 0.05, 1.0], grid_q_b=[1e-5, 0.01])
    chosen = ins.tune(validation, training)
    assert set(ins.tuning_scores) == {(q_v, q_b) for q_v in (1e-3, 0.05, 1.0) for q_b in (1e-5, 0.01)}
    best = min(ins.tuning_scores, key=ins.tuning_scores.get)
    assert chosen == {"process_noise": best[0], "bias_noise": best[1]} and best[0] < 1.0  # the IMU is exact here
    assert (ins.process_noise, ins.bias_noise) == best
    fitted = ins.fitted_state()
    assert set(fitted) == {"fitted_q_v", "fitted_q_b", "fitted_beam_scale", "fitted_beam_bias"}
    assert float(fitted["fitted_beam_scale"]) != 1.0
    fresh = InertialFilter()  # the config's values, untuned
    fresh.load_weights(ins.state_dict())
    assert (fresh.process_noise, fresh.bias_noise) == best
    torch.testing.assert_close(fresh.fitted_beam_bias, ins.fitted_beam_bias, rtol=0, atol=0)
    assert torch.equal(fresh(validation[0]), ins(validation[0]))


def test_a_run_on_s1_is_tuned_on_validation_and_beats_least_squares(run_cli):
    code, uri = run_cli("model=ins", "split=S1", draws=None)  # the drift score of the config's K draws
    assert code == 0
    run = only_run(uri)
    assert run.info.run_name == "I-ins-S1-W20-s0" and run.info.status == "FINISHED"
    assert run.data.tags["attitude"] == "ins"
    assert float(run.data.params["fitted/q_v"]) in [0.005, 0.01, 0.02, 0.04, 0.08, 0.15]  # conf/model/ins.yaml
    assert float(run.data.params["fitted/q_b"]) in [0.0003, 0.001, 0.003, 0.01]
    metrics = run.data.metrics
    # Measured: 0.116 (LS 0.124 on this draw); over the five draws of the drift score 0.118 against LS's 0.126.
    assert metrics["test/vrmse"] < 0.124
    assert metrics["test/nav/vrmse"] < metrics["test/nav/ls_vrmse"]
