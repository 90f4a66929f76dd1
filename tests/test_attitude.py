"""Gravity-compensated IMU inputs (data.attitude): the physics on known cases, the alignment and the AHRS on the
real trajectories, and a run that trains, logs and reloads with them."""

from __future__ import annotations

import re
from dataclasses import replace

import mlflow
import numpy as np
import pytest
from helpers import assert_clean_failure, assert_reloads_its_test_predictions, only_run
from omegaconf import OmegaConf

from dvl_deeponet.data.akit import Trajectory, interpolate, load_trajectories
from dvl_deeponet.data.attitude import (
    Attitude,
    ahrs_attitude,
    attitude_offset,
    fit_alignment,
    gravity_body,
    ins_attitude,
    previous_velocity,
)
from dvl_deeponet.errors import ConfigError, DataError
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.physics import beam_matrix

S1_TRAIN = [1, 6, 7, 8, 9, 10, 11, 12, 13]


@pytest.fixture(scope="module")
def trajectories(akit_root, tmp_path_factory):
    return load_trajectories(akit_root, range(1, 14), tmp_path_factory.mktemp("cache"))


def test_gravity_on_the_body_axes():
    assert gravity_body(np.zeros(1), np.zeros(1)) == pytest.approx(np.array([[0.0, 0.0, 9.81]]))
    nose_up = gravity_body(np.zeros(1), np.array([0.3]))[0]
    assert nose_up == pytest.approx([-9.81 * np.sin(0.3), 0.0, 9.81 * np.cos(0.3)])
    assert np.linalg.norm(gravity_body(np.array([0.2, -0.4]), np.array([0.1, 0.3])), axis=1) == pytest.approx(9.81)


def test_alignment_recovers_a_known_mounting(trajectories):
    # A mounting with a mirrored y axis and a 0.1 rad yaw, and biases: the fit on the trajectories undoes it.
    c, s = np.cos(0.1), np.sin(0.1)
    mounting = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, 1.0])
    bias = np.array([0.05, -0.2, 0.1])
    mounted = []
    for i in (1, 6, 7):
        t = trajectories[i]
        imu = t.imu.copy()
        imu[:, 1:4] = (-gravity_body(*ins_attitude(t)) - bias) @ mounting  # f = C^T (-g - b): C f + b = -g
        mounted.append(replace(t, imu=imu))
    rotation, fitted_bias = fit_alignment(mounted)
    assert rotation == pytest.approx(mounting.T, abs=1e-6)
    assert fitted_bias == pytest.approx(bias, abs=1e-6)


def test_alignment_and_ahrs_on_the_real_data(trajectories):
    rotation, _ = fit_alignment([trajectories[i] for i in S1_TRAIN])
    # The recorded IMU y axis points opposite to the attitude's: a reflection, close to diag(1, -1, 1).
    assert np.linalg.det(rotation) == pytest.approx(-1.0)
    assert np.abs(rotation - np.diag([1.0, -1.0, 1.0])).max() < 0.06
    attitude = Attitude("ahrs").fitted([trajectories[i] for i in S1_TRAIN])
    for i in (2, 3, 4, 5):  # validation and test trajectories of S1: not fitted on
        aligned = attitude.aligned(trajectories[i])
        roll, pitch = ahrs_attitude(aligned.imu, attitude.ahrs_time_constant_s)
        gt_roll, gt_pitch = ins_attitude(trajectories[i])
        assert np.sqrt(np.mean((roll - gt_roll) ** 2)) < 0.03, i
        assert np.sqrt(np.mean((pitch - gt_pitch) ** 2)) < 0.06, i
    # T9, the aggressive manoeuvre: gravity read as acceleration on x is gone once compensated.
    raw = trajectories[9].imu[:, 1].std()
    compensated = Attitude("ins").fitted([trajectories[i] for i in S1_TRAIN]).compensate(trajectories[9]).imu[:, 1]
    assert raw > 2.0 and compensated.std() < 0.3


def test_ahrs_is_causal(trajectories):
    imu = trajectories[4].imu
    roll, pitch = ahrs_attitude(imu, 10.0)
    changed = imu.copy()
    changed[5000:, 1:] += 1.0
    roll2, pitch2 = ahrs_attitude(changed, 10.0)
    assert np.array_equal(roll[:5000], roll2[:5000]) and np.array_equal(pitch[:5000], pitch2[:5000])
    assert not np.allclose(roll[5000:], roll2[5000:])


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"source": "gps"}, "data.attitude.source=gps: expected one of none, ins, ahrs"),
    ({"source": "ahrs", "ahrs_time_constant_s": 0.0}, "data.attitude.ahrs_time_constant_s=0.0: expected a finite"),
    ({"rotation": [[1, 0, 0], [0, 2, 0], [0, 0, 1]], "bias": [0, 0, 0]}, "expected an orthogonal 3 x 3 matrix"),
    ({"rotation": np.eye(3).tolist()}, "give both or neither"),
])
def test_bad_attitude_settings(kwargs, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        Attitude(**kwargs)


def test_unknown_attitude_option_stops_the_run(run_cli, capsys):
    code, uri = run_cli("+data.attitude.sorce=ins")
    assert_clean_failure(code, uri, capsys, "data.attitude.sorce: unknown option")


def test_a_run_with_ins_attitude_trains_logs_and_reloads(run_cli, akit_root):
    code, uri = run_cli("data.attitude.source=ins")
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED" and run.data.tags["attitude"] == "ins"
    assert "attitude=ins" in run.info.run_name  # a scenario of its own, never one of the paper's rows
    assert "not logged" in run.data.tags["mlflow_model"]  # its model input would need the attitude too
    config = OmegaConf.create(mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/config.yaml"))
    assert config.data.attitude.rotation is None  # the config is the run's input
    trained = TrainedEstimator.from_run(run.info.run_id, uri)
    assert trained.attitude.rotation is not None  # the alignment fitted on training travels in the checkpoint
    traj = assert_reloads_its_test_predictions(trained, run.info.run_id, uri, akit_root)
    with pytest.raises(ConfigError, match="gravity-compensated"):
        trained.model_input(traj)
    with pytest.raises(ConfigError, match="streaming: this run's IMU inputs are gravity-compensated"):
        trained.stream()


def test_transport_term_uses_the_previous_causal_estimate():
    H = beam_matrix(20.0, [45.0, 135.0, 225.0, 315.0]).numpy()
    v = np.array([[1.0, 0.1, 0.0], [1.2, 0.0, 0.1], [0.8, -0.1, 0.0], [0.5, 0.2, 0.0]])
    mask = np.ones((4, 4))
    mask[2, :2] = 0.0  # two beams missing at epoch 2: LS undefined, epoch 1's estimate is held
    previous = previous_velocity(v @ H.T * mask, mask, H)
    assert previous == pytest.approx(np.array([[0.0, 0.0, 0.0], v[0], v[1], v[1]]))
    imu = np.hstack([np.zeros((4, 3)), np.tile([0.0, 0.0, 0.1], (4, 1))])  # yaw rate 0.1 rad/s
    corrected = Attitude("ins", transport=True).without_transport(imu, v @ H.T * mask, mask, H)
    assert corrected[:, :3] == pytest.approx(-np.cross(imu[:, 3:], previous))
    assert Attitude("ins").without_transport(imu, v @ H.T, mask, H) is imu  # off by default
    with pytest.raises(ConfigError, match="transport=true: expected data.attitude.source=ins or ahrs"):
        Attitude(transport=True)


def with_imu_beyond(traj, before_s: float, after_s: float):
    """The trajectory with IMU samples (copies of its own, re-timed) before_s seconds before and after_s after it."""
    imu, dt = traj.imu, 0.01
    n_before, n_after = round(before_s / dt), round(after_s / dt)
    pre, post = imu[:n_before].copy(), imu[-n_after:].copy() if n_after else imu[:0]
    pre[:, 0] = imu[0, 0] - dt * np.arange(n_before, 0, -1)
    post[:, 0] = imu[-1, 0] + dt * np.arange(1, n_after + 1)
    return replace(traj, imu=np.concatenate([pre, imu, post]))


def test_ins_attitude_reads_only_the_imu_samples_the_inputs_read(trajectories):
    """IMU samples after the last DVL epoch are never read: they need no GT, and change no input or alignment."""
    traj = trajectories[4]
    longer = with_imu_beyond(traj, 0.0, 30.0)
    assert np.array_equal(longer.read_imu().imu, traj.imu)
    early = with_imu_beyond(traj, 3.0, 5.0)  # reads 1 s before the first epoch: its first interval and raw window
    np.testing.assert_allclose(early.read_imu().imu_mean(), early.imu_mean(), rtol=1e-12, atol=1e-12)  # cumsums
    assert np.array_equal(early.read_imu().imu_raw(), early.imu_raw())
    attitude = Attitude("ins").fitted([trajectories[i] for i in S1_TRAIN])
    assert Attitude("ins").fitted([longer, *[trajectories[i] for i in S1_TRAIN[1:]]]) == Attitude("ins").fitted(
        [traj, *[trajectories[i] for i in S1_TRAIN[1:]]])
    np.testing.assert_array_equal(attitude.compensate(longer).imu_mean(), attitude.compensate(traj).imu_mean())


def test_ins_attitude_never_holds_the_gt_ends(trajectories):
    """IMU samples the inputs read that the GT does not cover: a DataError naming the GT file, not a held attitude."""
    early = with_imu_beyond(trajectories[6], 3.0, 0.0)  # the first interval reads from -1.0 s on, GT starts at 0
    for attitude in (Attitude("ins"), Attitude("ins", rotation=np.eye(3).tolist(), bias=[0.0, 0.0, 0.0])):
        with pytest.raises(DataError, match=(
                rf"^{re.escape(str(trajectories[6].files['GT']))}: GT spans 0.000-400.000 s, expected it to cover "
                r"the IMU samples that data.attitude.source=ins compensates with its attitude, -1.000-400.000 s "
                r"\(to within 0.5 s at either end\)$")):
            attitude.fitted([early]) if attitude.fits else attitude.compensate(early)
    assert np.isfinite(Attitude("ahrs").compensate(early).imu_mean()).all()  # the AHRS needs no GT


def delayed_attitude(delay_s: float, seed: int = 0) -> Trajectory:
    """A 400 s trajectory turning and rocking smoothly; its GT attitude (1 Hz) is that of delay_s seconds earlier."""
    rng = np.random.default_rng(seed)
    t_imu, t_gt = np.arange(0.0, 400.0, 0.01), np.arange(0.0, 401.0)
    freqs, phases = rng.uniform(0.02, 0.2, 6), rng.uniform(0, 2 * np.pi, 6)

    def yaw(t):
        return sum(0.5 * np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, phases, strict=True))

    def roll(t):
        return 0.1 * np.sin(2 * np.pi * freqs[0] * t + phases[1])

    yaw_rate = sum(np.pi * f * np.cos(2 * np.pi * f * t_imu + p) for f, p in zip(freqs, phases, strict=True))
    imu = np.zeros((len(t_imu), 7))
    imu[:, 0], imu[:, 3] = t_imu, -9.81
    imu[:, 6] = yaw_rate + rng.normal(0.0, 0.01, len(t_imu))  # a gyro's white noise
    gt = np.zeros((len(t_gt), 10))
    gt[:, 0], gt[:, 7], gt[:, 9] = t_gt, roll(t_gt - delay_s), np.mod(yaw(t_gt - delay_s), 2 * np.pi)
    dvl = np.column_stack([t_gt[1:-1], np.ones((len(t_gt) - 2, 3))])
    return Trajectory(0, dvl, imu, gt)


def test_attitude_offset_finds_a_known_delay():
    for delay in (0.8, 0.0, -0.35, 1.7):
        traj = delayed_attitude(delay, seed=int(10 * abs(delay)))
        assert attitude_offset(traj) == pytest.approx(delay, abs=0.05), delay
    # Compensated with the synchronized attitude, the IMU reads as with the undelayed one (up to the offset's error).
    delayed, in_sync = delayed_attitude(0.8), Attitude("ins").compensate(delayed_attitude(0.0)).imu[:, 1:4]
    synced = Attitude("ins", sync=True).compensate(delayed).imu[:, 1:4]
    unsynced = Attitude("ins").compensate(delayed).imu[:, 1:4]
    assert np.abs(synced - in_sync).mean() < 0.1 * np.abs(unsynced - in_sync).mean()

def test_attitude_offset_on_the_real_trajectories(trajectories):
    attitude = Attitude("ins", sync=True)
    offsets = {i: attitude.offset(traj.read_imu()) for i, traj in trajectories.items()}
    print("attitude offsets (s):", {i: round(d, 3) for i, d in offsets.items()})
    assert all(abs(d) < 2.0 for d in offsets.values())
    assert all(offsets[i] > 0.5 for i in (1, 2, 3, 4, 7, 8, 9, 10, 13))  # the GT attitude lags the IMU by 0.7-1 s
    assert all(abs(offsets[i]) < 0.3 for i in (5, 6, 11, 12))
    assert len(attitude.offsets) == 13  # estimated once per trajectory, then reused
    assert {i: attitude.offset(traj.read_imu()) for i, traj in trajectories.items()} == offsets
    assert len(attitude.offsets) == 13
    assert attitude_offset(trajectories[1].read_imu()) == offsets[1]  # the estimate is deterministic
    assert Attitude("ins", sync=True) == Attitude("ins", sync=True)  # the cache is no part of the setting


def test_without_sync_the_attitude_is_as_before(trajectories):
    training = [trajectories[i] for i in S1_TRAIN]
    assert Attitude("ins") == Attitude("ins", sync=False) and not Attitude().sync  # the default
    rotation, bias = fit_alignment(training)
    plain = Attitude("ins").fitted(training)
    assert plain.rotation == rotation.tolist() and plain.bias == bias.tolist()
    traj = trajectories[4]
    aligned = plain.aligned(traj.read_imu())
    angles = interpolate(aligned.imu[:, 0], traj.gt[:, 0], traj.gt[:, 7:9], "GT", "the IMU")
    expected = aligned.imu[:, 1:4] + gravity_body(angles[:, 0], angles[:, 1])
    assert np.array_equal(plain.compensate(traj).imu[:, 1:4], expected)
    assert not plain.offsets  # nothing estimated
    synced = Attitude("ins", sync=True).fitted(training)
    assert synced.rotation != plain.rotation  # fitted on the synchronized attitude
    assert not np.allclose(synced.compensate(traj).imu[:, 1:4], expected)
    # The AHRS runs on the IMU's own clock: sync changes nothing there.
    ahrs = Attitude("ahrs").fitted(training)
    assert np.array_equal(replace(ahrs, sync=True).compensate(traj).imu, ahrs.compensate(traj).imu)


def test_synced_ins_attitude_still_needs_the_gt_to_cover_the_imu(trajectories):
    early = with_imu_beyond(trajectories[6], 3.0, 0.0)
    with pytest.raises(DataError, match="expected it to cover the IMU samples that data.attitude.source=ins"):
        Attitude("ins", sync=True, rotation=np.eye(3).tolist(), bias=[0.0, 0.0, 0.0]).compensate(early)
