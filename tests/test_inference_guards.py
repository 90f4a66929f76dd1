"""Inference refuses what training never saw, and reads time on no particular clock.

No training here: LS needs no weights, and a DeepONet with its initial weights and a normalizer of realistic
time statistics reads tau as a trained one does, which is all the time tests need.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import epoch_inputs
from omegaconf import open_dict

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.batch import elapsed
from dvl_deeponet.data.inputs import Normalizer, make_samples
from dvl_deeponet.errors import InputError, UserError
from dvl_deeponet.inference.export import ExportedEstimator, as_tensors, signature
from dvl_deeponet.inference.loading import TrainedEstimator, resolved
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.scoring.predictions import PRED

UNIX = 1.7e9  # a UNIX time of 2023, as a vehicle's clock may stamp its epochs
SHIFT_TOL = dict(rtol=0, atol=1e-5)
EPOCHS = 40


def run_config(compose_cfg, *overrides: str):
    """A run's config (Hydra's own node removed, interpolations resolved), as a run logs it."""
    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return resolved(cfg)


@pytest.fixture(scope="module")
def traj(akit_root, parse_cache):
    return load_trajectory(akit_root, 4, parse_cache)


@pytest.fixture
def deeponet(compose_cfg):
    """DeepONet (variant III: IMU and outages) with its initial weights, time statistics of A-KIT's trajectories."""
    cfg = run_config(compose_cfg, "variant=III")
    torch.manual_seed(0)
    normalizer = Normalizer(np.zeros(10), np.ones(10), tau_mean=300.0, tau_std=170.0)
    return TrainedEstimator(build_estimator(cfg), normalizer, cfg)


def shifted(traj, shift: float):
    """The trajectory with every time column (DVL, IMU, GT) on a clock `shift` seconds later."""
    arrays = {name: getattr(traj, name).copy() for name in ("dvl", "imu", "gt")}
    for values in arrays.values():
        values[:, 0] += shift
    return replace(traj, **arrays)


# --- class 4: the time the estimator sees ----------------------------------------------------------


def test_training_windows_see_the_time_since_the_first_epoch():
    n = 30
    x = epoch_inputs(n)
    norm = Normalizer(np.zeros(10), np.ones(10), 15.0, 8.0)
    recorded = make_samples({1: x}, norm, 2, 1, True)
    unix = make_samples({1: x | {"t": x["t"] + UNIX}}, norm, 2, 1, True)
    torch.testing.assert_close(unix["tau"], recorded["tau"])
    assert recorded["tau"][0, 0] == pytest.approx((1.0025 - 15.0) / 8.0)  # A-KIT starts at 0 s: tau as before
    np.testing.assert_array_equal(elapsed(x["t"] + UNIX, UNIX), x["t"] + UNIX - UNIX)


@pytest.mark.parametrize("shift", [UNIX, -1e4, 12345.678])
def test_a_shifted_clock_gives_the_same_velocities_on_every_path(deeponet, traj, shift):
    """predict_trajectory, predict_table (per trajectory), the stream and the export wrapper."""
    reference = deeponet.predict_trajectory(traj)[PRED].to_numpy()
    assert np.abs(np.diff(reference[:EPOCHS], axis=0)).max() > 0  # the velocities vary: a real comparison
    later = shifted(traj, shift)
    np.testing.assert_allclose(deeponet.predict_trajectory(later)[PRED].to_numpy(), reference, **SHIFT_TOL)
    table = deeponet.model_input(traj)
    table["t"] += shift
    np.testing.assert_allclose(deeponet.predict_table(table)[PRED].to_numpy(), reference, **SHIFT_TOL)
    stream, pushed = deeponet.stream(), deeponet.stream()
    wrapper = ExportedEstimator(deeponet).eval()
    for k, (t, beams, imu) in enumerate(list(deeponet.replay(later))[:EPOCHS]):
        np.testing.assert_allclose(stream.step(t, beams, imu), reference[k], **SHIFT_TOL)
        inputs = pushed.push(t, beams, imu)
        assert inputs["t"][0, 0] == pytest.approx(traj.t[k], abs=1e-6)  # the exported model gets elapsed time
        with torch.inference_mode():
            np.testing.assert_allclose(wrapper(*as_tensors(inputs)).numpy()[0], reference[k], rtol=0, atol=1e-4)


def test_the_table_time_starts_at_each_trajectorys_first_row(deeponet, traj, akit_root, parse_cache):
    """Two trajectories on different clocks in one table: each is timed from its own first epoch."""
    other = load_trajectory(akit_root, 5, parse_cache)
    tables = [deeponet.model_input(traj).iloc[:EPOCHS], deeponet.model_input(other).iloc[:EPOCHS]]
    apart = [deeponet.predict_table(table)[PRED].to_numpy() for table in tables]
    tables[0]["t"] += UNIX
    tables[1]["t"] -= 500.0
    joined = deeponet.predict_table(pd.concat(tables[::-1], ignore_index=True))[PRED].to_numpy()
    np.testing.assert_allclose(joined, np.concatenate(apart[::-1]), **SHIFT_TOL)


# --- class 3: plausibility of the inputs and of v_hat ----------------------------------------------


def test_the_runs_own_ranges_guard_its_inputs(compose_cfg, traj):
    """A run trained with data.checks.ranges.acc=12 refuses an acceleration of 13 m/s^2 that the default allows."""
    cfg = run_config(compose_cfg, "model=ls", "data.checks.ranges.acc=12")
    tight = TrainedEstimator.from_config(cfg)
    t, beams, imu = next(tight.replay(traj))
    imu = imu.copy()
    imu[0, 2] = -13.0
    with pytest.raises(InputError, match=r"^imu\[0, 2\] \(acc_z\): -13 is implausible, expected a finite value "
                                         r"within ±12 m/s\^2 \(data.checks.ranges.acc\)$"):
        tight.stream().step(t, beams, imu)
    default = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    assert np.isfinite(default.stream().step(t, beams, imu)).all()
    # the exported model checks nothing: its signature.json hands the vehicle the run's ranges
    assert signature(tight)["plausible_ranges"]["acc"] == {"max_abs": 12.0, "unit": "m/s^2 (data.checks.ranges.acc)"}


def test_a_refused_epoch_leaves_the_stream_as_it_was(compose_cfg, traj):
    model = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    feed = list(model.replay(traj))[:5]
    clean, fed = model.stream(), model.stream()
    for epoch in feed[:3]:
        clean.step(*epoch)
        fed.step(*epoch)
    t, beams, imu = feed[3]
    for bad in [(t, beams, imu.T), (t, np.array([1e9, *beams[1:]]), imu), (np.inf, beams, imu),
                (t, beams, np.where(np.arange(6) == 5, np.nan, imu)), ("1e9", beams, imu)]:
        with pytest.raises(InputError):
            fed.step(*bad)
    np.testing.assert_array_equal(fed.step(*feed[3]), clean.step(*feed[3]))


@pytest.mark.parametrize(("epoch", "message"), [
    (lambda t, b, imu: (t, b, imu.T), r"^imu: shape \(6, \d+\), expected \(n, 6\)"),
    (lambda t, b, imu: (t, b, imu[0]), r"^imu: shape \(6,\), expected \(n, 6\)"),
    (lambda t, b, imu: (t, b[None], imu), r"^beams: expected 4 values .*got shape \(1, 4\)"),
    (lambda t, b, imu: (t, np.append(b, 0.0), imu), r"^beams: expected 4 values .*got shape \(5,\)"),
    (lambda t, b, imu: (t, np.full(4, np.nan), imu), r"^beams: all four beams are missing"),
    (lambda t, b, imu: (t, np.array([b[0], 2e9, b[2], b[3]]), imu),
     r"^beams\[1\]: 2e\+09 is implausible, expected a finite value within ±14.\d+ m/s \(data.checks.ranges."
     r"dvl_velocity=10 m/s projected onto the beams\) or NaN for a missing beam$"),
    (lambda t, b, imu: (t, b, imu + np.array([1e6, 0, 0, 0, 0, 0])), r"^imu\[0, 0\] \(acc_x\): 1e\+06 is implausible"),
    (lambda t, b, imu: (t, b, np.where(np.arange(6) == 4, np.inf, imu)), r"^imu\[0, 4\] \(gyro_y\): inf is not a "
                                                                          r"finite number"),
    (lambda t, b, imu: (np.inf, b, imu), r"^t=inf: expected one finite time in s$"),
    (lambda t, b, imu: (np.nan, b, imu), r"^t=nan: expected one finite time in s$"),
    (lambda t, b, imu: ("now", b, imu), r"^t: expected numbers, got 'now'$"),
])
def test_the_stream_refuses_an_implausible_epoch_in_one_line(compose_cfg, traj, epoch, message):
    model = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    t, beams, imu = next(model.replay(traj))
    with pytest.raises(InputError, match=message) as err:
        model.stream().step(*epoch(t, beams, imu))
    assert isinstance(err.value, UserError) and isinstance(err.value, ValueError)
    assert len(str(err.value).splitlines()) == 1


def test_an_implausible_velocity_never_leaves(compose_cfg, traj):
    """Beams inside their range that LS turns into 15 m/s downwards: refused at the stream and the table."""
    model = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    t, _, imu = next(model.replay(traj))
    with pytest.raises(InputError, match=r"v_hat_z: the estimator gives 1\d\.\d+, not a velocity within ±10 m/s"):
        model.stream().step(t, np.full(4, 14.0), imu)
    table = model.model_input(traj).iloc[:5]
    table.loc[2, ["beam1", "beam2", "beam3", "beam4"]] = 14.0
    with pytest.raises(InputError, match=r"^model input: row 2: v_hat_z: the estimator gives 1\d"):
        model.predict_table(table)


@pytest.mark.parametrize(("change", "message"), [
    (lambda f: f.astype({"beam3": object}).assign(beam3=["fast", *f.beam3[1:]]),
     "model input: row 0, column beam3: 'fast' is not a number"),  # was a missing beam, silently
    (lambda f: f.astype({"trajectory": float}).assign(trajectory=[np.nan, *f.trajectory[1:]]),
     "model input: row 0, column trajectory: nan, expected a whole number"),  # its rows were left unset
    (lambda f: f.assign(acc_z=f.acc_z * 1e3), "model input: row 0, column acc_z: -9"),
    (lambda f: f.assign(t=f.t.where(f.index != 3, np.inf)), "model input: row 3, column t: inf, expected a finite"),
    (lambda f: f.iloc[:0], "model input: the table has no rows"),
    (lambda f: f.assign(beam1=np.nan, beam2=np.nan, beam3=np.nan, beam4=np.nan),
     "model input: row 0: all four beams are missing"),
])
def test_the_table_refuses_what_the_stream_refuses(compose_cfg, traj, change, message):
    model = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    with pytest.raises(InputError) as err:
        model.predict_table(change(model.model_input(traj).iloc[:5]))
    assert str(err.value).startswith(message) and len(str(err.value).splitlines()) == 1, str(err.value)
