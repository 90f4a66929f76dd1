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

from dvl_deeponet.data.akit import load_trajectories
from dvl_deeponet.data.attitude import (
    Attitude,
    ahrs_attitude,
    fit_alignment,
    gravity_body,
    ins_attitude,
    previous_velocity,
)
from dvl_deeponet.errors import ConfigError, DataError
from dvl_deeponet.inference import TrainedEstimator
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
