"""What training never saw is refused or answered by a declared fallback, never scored silently: the envelope of the
training inputs travels in the checkpoint, and predict, the model-input table, the MLflow model and the stream hold
every input to it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from conftest import subset

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.envelope import TOLERANCE, Envelope, partial_runs, patterns_of
from dvl_deeponet.errors import InputError
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.mlflow_model import load_model
from dvl_deeponet.scoring.predictions import BEAMS, PRED

DT = 1.0025  # A-KIT's DVL interval
EPOCHS = 60


def alternating(n: int) -> np.ndarray:
    """Variant III's outages: beam 1 missing every second epoch."""
    mask = np.ones((n, 4))
    mask[1::2, 0] = 0
    return mask


@pytest.fixture
def envelope() -> Envelope:
    t = np.arange(400) * DT
    imu_t = np.arange(0, 400 * DT + 0.005, 0.01)
    return Envelope.fit([{"t": t, "mask": alternating(400)}], [imu_t])


def test_the_envelope_is_what_training_had(envelope):
    assert envelope.spacing_s == pytest.approx((DT, DT))
    assert envelope.span_s == pytest.approx(399 * DT)
    assert envelope.patterns == (14, 15) and envelope.partial_run == 1
    assert envelope.imu_rate_hz[0] == pytest.approx(100, rel=0.01) and envelope.imu_rate_hz[1] == pytest.approx(
        100, rel=0.01)
    assert Envelope.from_state(envelope.state()) == envelope and Envelope.from_state(None) is None


def test_patterns_and_runs():
    mask = np.array([[1, 1, 1, 1], [0, 1, 1, 1], [0, 0, 1, 1], [1, 1, 1, 1], [1, 1, 1, 0]])
    assert patterns_of(mask).tolist() == [15, 14, 12, 15, 7]
    assert partial_runs(mask).tolist() == [0, 1, 2, 0, 1]


@pytest.mark.parametrize(("t", "mask", "reads_time", "epoch", "words"), [
    (np.arange(50) * DT * 10, alternating(50), False, 1, "s after the previous epoch"),  # 0.1 Hz
    (np.r_[np.arange(20) * DT, 3600 + np.arange(20) * DT], alternating(40), False, 20, "s after the previous"),
    (np.arange(50) * DT / 3, alternating(50), False, 1, "s after the previous epoch"),  # 3 Hz
    (np.arange(86400) * DT, alternating(86400), True, int(399 * DT * (1 + TOLERANCE) / DT) + 1, "since the first"),
    (np.arange(50) * DT, np.tile([0, 1, 1, 1], (50, 1)), False, 1, "2 consecutive epochs"),  # beam 1 always missing
    (np.arange(50) * DT, np.tile([0, 0, 1, 1], (50, 1)), False, 0, "a beam pattern training never had"),
    (np.arange(50) * DT, np.tile([0, 0, 0, 1], (50, 1)), False, 0, "beam 4 measured"),
])
def test_inputs_outside_are_found_at_their_first_epoch(envelope, t, mask, reads_time, epoch, words):
    found = envelope.outside(t, mask, reads_time)
    assert found is not None and words in found[1] and found[0] == epoch, found


def test_inputs_like_training_are_inside(envelope):
    t = 1.7e9 + np.arange(400) * DT * 1.2  # another clock and a 20 % slower DVL: within the tolerance
    assert envelope.outside(t, alternating(400), True) is None
    assert envelope.outside(np.arange(86400) * DT, alternating(86400), False) is None  # no trunk: time is not read
    counts = np.full(400, 100)
    assert envelope.outside(np.arange(400) * DT, alternating(400), False, counts) is None
    found = envelope.outside(np.arange(400) * DT, alternating(400), False, counts // 10)  # a 10 Hz IMU
    assert found is not None and found[0] == 1 and "IMU at" in found[1]


# ---------------------------------------------------------------- through the loaders of a trained run


@pytest.fixture(scope="module")
def store(canonical_store):
    """DeepONet-I and -III and LS of the canonical store, which the tests here only read."""
    return subset(canonical_store, ["I", "III", "ls"])


@pytest.fixture(scope="module")
def trained(store):
    uri, runs, _ = store
    return {name: TrainedEstimator.from_run(run_id, uri) for name, run_id in runs.items()}


@pytest.fixture(scope="module")
def traj(akit_root):
    return load_trajectory(akit_root, 4)


def test_a_trained_run_holds_its_envelope_and_serves_its_own_test_trajectories(trained, traj):
    envelope = trained["I"].envelope
    assert envelope is not None and envelope.patterns == (15,) and envelope.partial_run == 0
    assert trained["III"].envelope.partial_run == 1 and len(trained["III"].envelope.patterns) == 11
    assert trained["ls"].envelope is None  # nothing trained: no envelope, every input its checks pass
    for name in ("I", "III"):
        assert np.isfinite(trained[name].predict_trajectory(traj)[PRED].to_numpy()).all()


def slowed(frame: pd.DataFrame, factor: float) -> pd.DataFrame:
    frame = frame.copy()
    frame["t"] = frame["t"] * factor
    return frame


def without_beam(frame: pd.DataFrame, beam: str) -> pd.DataFrame:
    frame = frame.copy()
    frame[beam] = np.nan
    return frame


@pytest.mark.parametrize(("name", "change", "words"), [
    ("I", lambda f: slowed(f, 10), "s after the previous epoch"),  # a table at 0.1 Hz
    ("I", lambda f: without_beam(f, "beam1"), "a beam pattern training never had"),  # three beams to a four-beam model
    ("I", lambda f: without_beam(without_beam(without_beam(f, "beam1"), "beam2"), "beam3"), "beam 4 measured"),
    ("III", lambda f: without_beam(f, "beam1"), "(consecutive epochs with a beam missing|pattern training never)"),
    ("I", lambda f: slowed(f, 400), "s after the previous epoch"),
])
def test_the_table_and_the_mlflow_model_refuse_what_training_never_saw(store, trained, traj, name, change, words):
    uri, runs, _ = store
    model = trained[name]
    frame = change(model.model_input(traj).iloc[:EPOCHS])
    with pytest.raises(InputError, match=f"model input: row \\d+ \\(trajectory 4\\): .*{words}.*; model="):
        model.predict_table(frame)
    with pytest.raises(InputError, match=words):
        load_model(f"runs:/{runs[name]}/model", uri).predict(frame)


def test_a_model_based_run_serves_what_its_checks_pass(trained, traj):
    model = trained["ls"]
    frame = without_beam(slowed(model.model_input(traj).iloc[:EPOCHS], 10), "beam1")
    assert np.isfinite(model.predict_table(frame)[PRED].to_numpy()).all()


def test_the_stream_falls_back_to_least_squares_and_says_so(trained, traj):
    model = trained["I"]
    stream, reference = model.stream(), model.stream()
    feed = list(model.replay(traj))[:EPOCHS]
    for k, (t, beams, imu) in enumerate(feed):
        expected = reference.step(t, beams, imu)
        three = beams.copy()
        if k >= 30:
            three[0] = np.nan  # beam 1 lost: a pattern the four-beam training never had
        v = stream.step(t, three, imu)
        if k < 30:
            assert stream.fallback == "" and np.array_equal(v, expected)
        else:
            assert stream.fallback == "least squares" and "never had" in stream.fallback_reason
            h = model.H[1:]
            assert v == pytest.approx(np.linalg.solve(h.astype(np.float64), three[1:]), abs=1e-9)


def test_the_stream_holds_its_last_velocity_where_least_squares_is_undefined(trained, traj):
    model = trained["I"]
    stream = model.stream()
    feed = list(model.replay(traj))[:5]
    for t, beams, imu in feed[:4]:
        last = stream.step(t, beams, imu)
    t, beams, imu = feed[4]
    v = stream.step(t, np.array([np.nan, np.nan, beams[2], beams[3]]), imu)
    assert stream.fallback == "last velocity held" and np.array_equal(v, last)
    fresh = model.stream()
    with pytest.raises(InputError, match="least squares is undefined, and there is no earlier velocity to hold"):
        fresh.step(t, np.array([np.nan, np.nan, beams[2], beams[3]]), imu)


def test_a_gap_starts_the_window_again(trained, traj):
    """After an hour without epochs the stream answers as at a trajectory's first epoch: its window is not filled
    across the gap, and a trunk reads the time since the epoch after the gap."""
    model = trained["I"]
    feed = list(model.replay(traj))[:40]
    stream, fresh = model.stream(), model.stream()
    for t, beams, imu in feed[:20]:
        stream.step(t, beams, imu)
    for t, beams, imu in feed[20:]:
        v = stream.step(t + 3600, beams, imu)
        assert stream.fallback == ""
        np.testing.assert_allclose(v, fresh.step(t, beams, imu), atol=1e-6)


def test_the_stream_falls_back_where_the_trunk_would_extrapolate(trained, traj):
    model = trained["I"]
    assert model.reads_time
    span = model.envelope.span_s * (1 + TOLERANCE)
    stream = model.stream()
    [(t, beams, imu)] = list(model.replay(traj))[1:2]  # an interval's 100 IMU samples, fed at every epoch
    stream.step(0.0, beams, imu)
    k, fallbacks = 1, []
    while k * DT <= span + 5:
        stream.step(k * DT, beams, imu)
        fallbacks.append(stream.fallback)
        k += 1
    inside = int(span // DT)  # the steps k = 1 .. inside are within the span, fallbacks[k - 1]
    assert set(fallbacks[:inside]) == {""} and set(fallbacks[inside:]) == {"least squares"}


def test_beams_of_a_table_are_read_as_given(trained, traj):
    """The columns the envelope reads are the table's own: a table with every beam gives variant I's velocities."""
    model = trained["I"]
    frame = model.model_input(traj).iloc[:EPOCHS]
    assert frame[BEAMS].notna().all().all()
    np.testing.assert_allclose(model.predict_table(frame)[PRED].to_numpy(),
                               model.predict_trajectory(traj)[PRED].to_numpy()[:EPOCHS], atol=1e-6)


# ---------------------------------------------------------------- an accelerometer in another unit


def in_g(frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.copy()
    frame[["acc_x", "acc_y", "acc_z"]] = frame[["acc_x", "acc_y", "acc_z"]] / 9.80665
    return frame


def test_the_table_and_the_mlflow_model_refuse_an_accelerometer_in_g(store, trained, traj):
    uri, runs, _ = store
    frame = in_g(trained["I"].model_input(traj).iloc[:EPOCHS])
    for predict in (trained["I"].predict_table, load_model(f"runs:/{runs['I']}/model", uri).predict):
        with pytest.raises(InputError, match="model input: trajectory 4, columns acc_x, acc_y, acc_z: median "
                                             r"\|acc\| 0.99.* looks like g: multiply by 9.80665"):
            predict(frame)


def test_the_stream_falls_back_when_its_accelerometer_is_in_g(trained, traj):
    """Too short to tell, the stream answers; once the samples span data.checks.gravity.min_span_s, its fallback."""
    model = trained["I"]
    stream = model.stream()
    for k, (t, beams, imu) in enumerate(list(model.replay(traj))[:EPOCHS]):
        imu = imu.copy()
        imu[:, :3] /= 9.80665
        stream.step(t, beams, imu)
        if t < model.gravity["min_span_s"]:
            assert stream.fallback == "", k
        else:
            assert stream.fallback == "least squares" and "looks like g" in stream.fallback_reason, k


def test_the_stream_of_variant_iii_falls_back_when_a_beam_stays_missing(trained, traj):
    model = trained["III"]
    stream = model.stream()
    answered = []
    for t, beams, imu in list(model.replay(traj))[:EPOCHS]:
        beams = beams.copy()
        beams[0] = np.nan
        stream.step(t, beams, imu)
        answered.append(stream.fallback)
    # from the second epoch on the run of epochs with a beam missing is longer than training's; where an outage
    # took another beam too, least squares is undefined and the last velocity is held
    assert answered[0] == "" and set(answered[1:]) == {"least squares", "last velocity held"}
