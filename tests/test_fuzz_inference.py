"""Seeded fuzz of the inference paths: StreamingEstimator.step, TrainedEstimator.predict_table, the MLflow pyfunc
model and the export wrapper.

Every mutated input gets one user error naming its field, or a finite velocity within the data checks' range;
a time shift (UNIX time, a negative or any other clock origin) gets exactly the velocities of the unshifted input.
No case may raise anything else, hang, or run code a string holds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import subset
from mlflow.exceptions import MlflowException

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.layout import DEFAULT_CHECKS
from dvl_deeponet.errors import UserError
from dvl_deeponet.inference.export import ExportedEstimator, as_tensors
from dvl_deeponet.inference.loading import IMU_COLUMNS, TrainedEstimator
from dvl_deeponet.mlflow_model import load_model
from dvl_deeponet.scoring.predictions import BEAMS, PRED

SEED = 25
STREAM_CASES = 150  # per run (RUNS)
TABLE_CASES = 80  # per run
PYFUNC_CASES = 25  # MLflow's schema enforcement costs ~20 ms a call
EXPORT_CASES = 40
EPOCHS = 30  # the prefix of trajectory 4 the cases mutate
RUNS = {"III": "III", "II": "ls-II"}  # the canonical store's runs: DeepONet (reads tau, IMU); LS without IMU
BOUND = DEFAULT_CHECKS["ranges"]["dvl_velocity"]  # a plausible velocity, per axis (the runs keep the default)
MARKER = "PWNED"  # a string that creates this file if anything evaluates it
CODE = f"__import__('pathlib').Path('{MARKER}').touch()"
MAGNITUDES = (1e9, -1e9, -1e6, 1e30, -1e300)
NON_FINITE = (np.inf, -np.inf, np.nan)
NOT_NUMBERS = (CODE, "abc", None, {"a": 1}, [1.0, "x"], b"\x00")
SHIFTS = (1.7e9, 1.7e9 + 0.123456, -1e4, 86400.0 * 365 * 30)
STREAM_TOL = dict(rtol=1e-6, atol=1e-6)  # one epoch alone and in a batch: a few float32 ulps (test_inference)
SHIFT_TOL = dict(rtol=0, atol=1e-5)


@pytest.fixture(scope="module")
def store(canonical_store):
    """The 1-epoch runs of RUNS in the canonical store, which the tests here only read: (uri, {name: run id},
    folder)."""
    return subset(canonical_store, RUNS)


@pytest.fixture(scope="module")
def trained(store):
    uri, runs, _ = store
    return {name: TrainedEstimator.from_run(run_id, uri) for name, run_id in runs.items()}


@pytest.fixture(scope="module")
def traj(akit_root, parse_cache):
    return load_trajectory(akit_root, 4, parse_cache)


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    """Each test in its own folder, which must hold no MARKER file at its end: no string was ever run."""
    monkeypatch.chdir(tmp_path)
    yield
    assert not Path(MARKER).exists(), "a string input was executed"


def assert_refused(err: BaseException, field: str, first: bool = False) -> None:
    """One line naming `field` (`first`: at its start), from the package's user errors (or MLflow's schema check
    in front of the pyfunc model)."""
    message = str(err)
    assert isinstance(err, UserError | MlflowException), f"{type(err).__name__}: {message}"
    if isinstance(err, UserError):
        assert len(message.splitlines()) == 1, message
    else:  # MLflow's message prints the table first: its reason is what follows the last "Error: "
        message = message.rpartition("Error: ")[2]
    assert (message.startswith(field) if first else field in message), f"expected {field!r} in: {message}"


def assert_plausible(v: np.ndarray) -> None:
    """A velocity that may leave the framework: finite and within the data checks' range."""
    assert np.isfinite(v).all() and (np.abs(v) <= BOUND).all(), v


# --- the stream ---------------------------------------------------------------------------------------


def beam_limit(model: TrainedEstimator) -> float:
    return model.ranges["beam"][0]


def mutate_epoch(rng: np.random.Generator, model: TrainedEstimator, epoch: tuple, previous_t: float | None):
    """One mutated (t, beams, imu, mask) and what must happen: a field to name, 'accept' or 'any'."""
    t, beams, imu = epoch
    beams, imu, mask = beams.copy(), imu.copy(), None
    i, c, r = int(rng.integers(4)), int(rng.integers(6)), int(rng.integers(len(imu)))
    limits = {"acc": model.ranges["acc"][0], "gyro": model.ranges["gyro"][0]}
    imu_limit = limits["acc" if c < 3 else "gyro"]
    kind = str(rng.choice(["beam_magnitude", "beam_non_finite", "beam_nan", "all_nan", "beam_shape", "beam_type",
                           "imu_magnitude", "imu_non_finite", "imu_transposed", "imu_shape", "imu_empty", "imu_type",
                           "t_non_finite", "t_type", "t_repeated", "in_range", "mask_bad", "mask_none"]))
    if kind == "beam_magnitude":
        beams[i] = rng.choice([*MAGNITUDES, 1.001 * beam_limit(model), -1.001 * beam_limit(model)])
        return (t, beams, imu, mask), f"beams[{i}]"
    if kind == "beam_non_finite":
        beams[i] = rng.choice([np.inf, -np.inf])
        return (t, beams, imu, mask), f"beams[{i}]"
    if kind == "beam_nan":  # a missing beam: served, if another one is measured
        beams[i] = np.nan
        return (t, beams, imu, mask), "accept" if np.isfinite(beams).any() else "beams"
    if kind == "all_nan":
        return (t, np.full(4, np.nan), imu, mask), "beams"
    if kind == "beam_shape":
        shaped = [beams[:3], np.append(beams, 1.0), np.empty(0), beams.reshape(2, 2), beams[None], beams[:, None],
                  np.float64(beams[0])][int(rng.integers(7))]
        return (t, shaped, imu, mask), "beams"
    if kind == "beam_type":
        return (t, NOT_NUMBERS[int(rng.integers(len(NOT_NUMBERS)))], imu, mask), "beams"
    if kind == "imu_magnitude":
        imu[r, c] = rng.choice([*MAGNITUDES, 1.001 * imu_limit, -1.001 * imu_limit])
        return (t, beams, imu, mask), f"imu[{r}, {c}]"
    if kind == "imu_non_finite":
        imu[r, c] = rng.choice(NON_FINITE)
        return (t, beams, imu, mask), f"imu[{r}, {c}]"
    if kind == "imu_transposed":
        return (t, beams, imu.T, mask), "imu"
    if kind == "imu_shape":
        return (t, beams, [imu[:, :5], imu.ravel(), imu[None], imu[0]][int(rng.integers(4))], mask), "imu"
    if kind == "imu_empty":
        return (t, beams, np.empty((0, 6)), mask), "imu" if model.use_imu else "accept"
    if kind == "imu_type":
        return (t, beams, [CODE, "abc", [[1.0] * 5 + ["x"]], {"acc": 1}][int(rng.integers(4))], mask), "imu"
    if kind == "t_non_finite":
        return (rng.choice(NON_FINITE), beams, imu, mask), "t"
    if kind == "t_type":
        return ([CODE, "abc", None, [t, t + 1], np.array([t, t])][int(rng.integers(5))], beams, imu, mask), "t"
    if kind == "t_repeated":
        if previous_t is None:
            return (t, beams, imu, mask), "accept"
        return (previous_t - rng.choice([0.0, 1.0, 1e9]), beams, imu, mask), "t"
    if kind == "in_range":  # any values the checks let through: a plausible velocity, or a refused v_hat
        beams = rng.uniform(-1, 1, 4) * beam_limit(model)
        imu = rng.uniform(-1, 1, imu.shape) * np.array([limits["acc"]] * 3 + [limits["gyro"]] * 3)
        return (t, beams, imu, mask), "any"
    if kind == "mask_bad":
        return (t, beams, imu, [CODE, [1.0, 1.0, 1.0], [np.nan] * 4, np.ones((2, 2))][int(rng.integers(4))]), "mask"
    # mask_none: a mask removing every beam
    return (t, beams, imu, np.zeros(4)), "beams"


def stream_state(stream) -> tuple:
    """Everything a step may change, copied."""
    rows = stream.rows or {}  # the window's beams, mask and IMU means
    return tuple(None if x is None else np.copy(x)
                 for x in (*(rows.get(k) for k in ("beams", "mask", "imu")), stream.imu_raw, stream.t, stream.t0))


def assert_same_state(a: tuple, b: tuple) -> None:
    for x, y in zip(a, b, strict=True):
        assert (x is None and y is None) or np.array_equal(x, y)


@pytest.mark.parametrize("name", list(RUNS))
def test_fuzz_stream_step(trained, traj, name):
    """A stream fed k valid epochs, then one mutated epoch: refused (history unchanged) or plausible; the next valid
    epoch still gives the batch prediction."""
    model = trained[name]
    feed = list(model.replay(traj))[:EPOCHS]
    batch = model.predict_trajectory(traj)[PRED].to_numpy()[:EPOCHS]
    rng = np.random.default_rng([SEED, len(name)])
    outcomes = {"refused": 0, "served": 0}
    for _ in range(STREAM_CASES):
        k = int(rng.integers(0, EPOCHS - 1))
        stream = model.stream()
        for epoch in feed[:k]:
            stream.step(*epoch)
        mutated, expect = mutate_epoch(rng, model, feed[k], feed[k - 1][0] if k else None)
        before = stream_state(stream)
        try:
            v = stream.step(*mutated[:3], mask=mutated[3])
        except Exception as err:
            assert expect != "accept", f"refused an epoch it must serve: {err}"
            assert_refused(err, "" if expect == "any" else expect, first=True)
            if "v_hat" not in str(err):  # an input refused before the history changed
                assert_same_state(before, stream_state(stream))
                np.testing.assert_allclose(stream.step(*feed[k]), batch[k], **STREAM_TOL)
            outcomes["refused"] += 1
            continue
        assert expect in ("accept", "any"), f"accepted an input that must be refused ({expect}): {mutated}"
        assert_plausible(v)
        outcomes["served"] += 1
    assert outcomes["refused"] > STREAM_CASES // 2 and outcomes["served"] > 0, outcomes


@pytest.mark.parametrize("name", list(RUNS))
def test_a_shifted_clock_gives_the_streams_velocities(trained, traj, name):
    """Class 4: a stream stamped with UNIX time (or any other origin) gives the velocities of the recorded one."""
    model = trained[name]
    feed = list(model.replay(traj))[:EPOCHS]
    batch = model.predict_trajectory(traj)[PRED].to_numpy()[:EPOCHS]
    rng = np.random.default_rng([SEED, 4])
    for shift in (*SHIFTS, *rng.uniform(-2e9, 2e9, 2)):
        stream = model.stream()
        shifted = np.array([stream.step(t + shift, beams, imu) for t, beams, imu in feed])
        np.testing.assert_allclose(shifted, batch, **SHIFT_TOL, err_msg=f"shift {shift}")


# --- the table, as predict_table and the MLflow model take it ------------------------------------------


def mutate_table(rng: np.random.Generator, model: TrainedEstimator, table: pd.DataFrame):
    """One mutated model-input table and what must happen: a text to name, 'same' (the reference velocities in
    the table's row order) or 'any'."""
    table = table.copy()
    row = int(rng.integers(len(table)))
    columns = [*BEAMS, *(IMU_COLUMNS if model.use_imu else [])]
    column = columns[int(rng.integers(len(columns)))]
    group = "beam" if column in BEAMS else "acc" if column.startswith("acc") else "gyro"
    limit = model.ranges[group][0]
    kind = str(rng.choice(["magnitude", "non_finite", "not_a_number", "t_non_finite", "t_not_a_number",
                           "t_repeated", "trajectory", "missing_column", "empty", "shuffled", "shifted", "in_range"]))
    if kind == "magnitude":
        table[column] = table[column].astype(float)
        table.loc[row, column] = rng.choice([*MAGNITUDES, 1.001 * limit, -1.001 * limit])
        return table, f"column {column}"
    if kind == "non_finite":
        value = rng.choice([np.inf, -np.inf] if column in BEAMS else NON_FINITE)
        table.loc[row, column] = value
        return table, f"column {column}"
    if kind == "not_a_number":
        table[column] = table[column].astype(object)
        table.loc[row, column] = [CODE, "abc", "1,5"][int(rng.integers(3))]
        return table, column
    if kind == "t_non_finite":
        table.loc[row, "t"] = rng.choice(NON_FINITE)
        return table, "column t"
    if kind == "t_not_a_number":
        table["t"] = table["t"].astype(object)
        table.loc[row, "t"] = [CODE, "abc"][int(rng.integers(2))]
        return table, "t"
    if kind == "t_repeated":
        other = (row + 1 + int(rng.integers(len(table) - 1))) % len(table)
        table.loc[row, "t"] = table.loc[other, "t"]
        return table, "same t"
    if kind == "trajectory":
        table["trajectory"] = table["trajectory"].astype(object)
        table.loc[row, "trajectory"] = [np.nan, 1.5, CODE][int(rng.integers(3))]
        return table, "trajectory"
    if kind == "missing_column":
        return table.drop(columns=["trajectory", "t", *columns][int(rng.integers(2 + len(columns)))]), "missing"
    if kind == "empty":
        return table.iloc[:0], "no rows"
    if kind == "shuffled":  # rows in any order: each gets the velocity of its epoch
        return table.sample(frac=1.0, random_state=int(rng.integers(1 << 31))), "same"
    if kind == "shifted":  # class 4: UNIX time, or any other clock origin
        table["t"] = table["t"] + rng.choice([*SHIFTS, rng.uniform(-2e9, 2e9)])
        return table, "same"
    # in_range: a row of values the checks let through: a plausible velocity, or a refused v_hat
    table[columns] = table[columns].astype(float)
    table.loc[row, columns] = rng.uniform(-1, 1, len(columns)) * np.array(
        [model.ranges["beam" if c in BEAMS else "acc" if c.startswith("acc") else "gyro"][0] for c in columns])
    return table, "any"


def fuzz_table(model: TrainedEstimator, predict, base: pd.DataFrame, cases: int, seed: int) -> dict[str, int]:
    """Run `cases` mutations of `base` through `predict` (a table -> velocities); the outcome counts."""
    reference = model.predict_table(base)
    rng = np.random.default_rng(seed)
    outcomes = {"refused": 0, "served": 0}
    for _ in range(cases):
        table, expect = mutate_table(rng, model, base)
        try:
            out = pd.DataFrame(predict(table))
        except Exception as err:
            assert expect != "same", f"refused a shifted or reordered table: {err}"
            assert_refused(err, "v_hat" if expect == "any" else expect)
            outcomes["refused"] += 1
            continue
        assert expect in ("same", "any"), f"accepted a table that must be refused ({expect})"
        assert len(out) == len(table)
        assert_plausible(out[PRED].to_numpy())
        if expect == "same":  # row for row: the velocity of the epoch each row holds
            np.testing.assert_allclose(out[PRED].to_numpy(), reference.loc[table.index, PRED].to_numpy(),
                                       **SHIFT_TOL)
        outcomes["served"] += 1
    return outcomes


@pytest.mark.parametrize("name", list(RUNS))
def test_fuzz_predict_table(trained, traj, name):
    model = trained[name]
    base = model.model_input(traj).iloc[:EPOCHS]
    outcomes = fuzz_table(model, model.predict_table, base, TABLE_CASES, SEED + len(name))
    assert outcomes["refused"] > TABLE_CASES // 2 and outcomes["served"] > 0, outcomes


@pytest.fixture(scope="module")
def pyfunc(store):
    """The logged MLflow model of run III (runs:/<id>/model), loaded through the checked loader."""
    uri, runs, _ = store
    return load_model(f"runs:/{runs['III']}/model", uri)


def test_fuzz_mlflow_pyfunc_model(trained, pyfunc, traj):
    """The logged model (runs:/<id>/model): MLflow's schema check or predict_table's refuses, or it serves."""
    model = trained["III"]
    base = model.model_input(traj).iloc[:EPOCHS]
    outcomes = fuzz_table(model, pyfunc.predict, base, PYFUNC_CASES, SEED + 7)
    assert outcomes["refused"] > 0 and outcomes["served"] > 0, outcomes


# --- the export wrapper, fed what StreamingEstimator.push returns -------------------------------------


@pytest.mark.parametrize("name", list(RUNS))
def test_fuzz_export_wrapper(trained, traj, name):
    """push refuses what step refuses; what it passes, the exported model (eager wrapper) maps to step's velocity,
    for shifted clocks too (push hands the model the time since the first epoch)."""
    model = trained[name]
    wrapper = ExportedEstimator(model).eval()
    feed = list(model.replay(traj))[:EPOCHS]
    rng = np.random.default_rng([SEED, 9, len(name)])
    for _ in range(EXPORT_CASES):
        k = int(rng.integers(0, EPOCHS - 1))
        shift = rng.choice([0.0, *SHIFTS])
        pushed, stepped = model.stream(), model.stream()
        for t, beams, imu in feed[:k]:
            pushed.push(t + shift, beams, imu)
            stepped.step(t + shift, beams, imu)
        t, beams, imu = feed[k]
        (t, beams, imu, mask), expect = mutate_epoch(rng, model, (t + shift, beams, imu), None)
        try:
            inputs = pushed.push(t, beams, imu, mask)
        except Exception as err:
            assert_refused(err, "" if expect == "any" else expect, first=True)
            with pytest.raises(UserError):
                stepped.step(t, beams, imu, mask)
            continue
        with torch.inference_mode():
            out = wrapper(*as_tensors(inputs))
            v = (out[0] if wrapper.reports_covariance else out).numpy()[0]  # LS: (v, covariance)
        try:
            expected = stepped.step(t, beams, imu, mask)
        except UserError as err:  # the stream refuses the velocity: the exported model's is as implausible
            assert "v_hat" in str(err) and not (np.abs(v) <= BOUND).all(), (err, v)
            continue
        if stepped.fallback:  # an epoch unlike training's: the stream's fallback answered, the model has none
            assert stepped.fallback_reason and np.isfinite(expected).all()
            continue
        np.testing.assert_allclose(v, expected, rtol=1e-5, atol=1e-5)


def test_the_mlflow_model_on_unix_time_gives_the_recorded_velocities(trained, pyfunc, traj):
    """Class 4 through the logged model: a table stamped with UNIX time, two trajectories on different clocks."""
    model = trained["III"]
    table = model.model_input(traj).iloc[:EPOCHS]
    reference = pyfunc.predict(table)[PRED].to_numpy()
    later = table.assign(t=table.t + SHIFTS[0])
    np.testing.assert_allclose(pyfunc.predict(later)[PRED].to_numpy(), reference, **SHIFT_TOL)
    other = table.assign(trajectory=99, t=table.t - 1e4)
    both = pyfunc.predict(pd.concat([later, other], ignore_index=True))[PRED].to_numpy()
    np.testing.assert_allclose(both, np.concatenate([reference, reference]), **SHIFT_TOL)
