"""One VRMSE (eq. 47) and one VMAE (eq. 46): scoring.metrics' functions over arrays are the torchmetrics classes'
numbers bit for bit, and predict's scores and the drift score's VRMSE columns are those functions."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from dvl_deeponet.predict import scores
from dvl_deeponet.scoring.batched import VMAE, VRMSE
from dvl_deeponet.scoring.metrics import squared_errors, vector_errors, vmae, vrmse
from dvl_deeponet.scoring.navigation import LS, frame_vrmse, navigation_metrics
from dvl_deeponet.scoring.predictions import PRED, TRUE


def velocities(n: int, dtype, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    v = rng.normal(0.0, 1.0, (n, 3))
    return (v + rng.normal(0.0, 0.05, (n, 3))).astype(dtype), v.astype(dtype)


def metric(kind, v_hat, v, batch: int | None = None) -> float:
    m = kind()
    step = batch or len(v)
    for i in range(0, len(v), step):
        m.update(torch.as_tensor(v_hat[i:i + step]), torch.as_tensor(v[i:i + step]))
    return float(m.compute())


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("n", [1, 7, 700, 5000])
def test_the_functions_are_the_metrics_bit_for_bit(dtype, n):
    v_hat, v = velocities(n, dtype, seed=n)
    assert vrmse(v_hat, v) == metric(VRMSE, v_hat, v)
    assert vmae(v_hat, v) == metric(VMAE, v_hat, v)
    assert vrmse(torch.as_tensor(v_hat), torch.as_tensor(v)) == vrmse(v_hat, v)  # tensors or arrays alike
    # batches accumulate the same per-sample errors: equal up to the order of the sum
    assert metric(VRMSE, v_hat, v, batch=64) == pytest.approx(vrmse(v_hat, v), rel=1e-12)


def test_the_definition_is_eq_45_to_47():
    v_hat, v = np.array([[1.0, 2.0, 2.0], [0.0, 0.0, 0.0]]), np.zeros((2, 3))
    assert vector_errors(v_hat, v).tolist() == [3.0, 0.0]
    assert squared_errors(v_hat, v).tolist() == [9.0, 0.0]
    assert vrmse(v_hat, v) == pytest.approx(np.sqrt(4.5)) and vmae(v_hat, v) == 1.5
    assert np.isnan(vrmse(np.zeros((0, 3)), np.zeros((0, 3))))


def test_the_difference_is_taken_in_the_inputs_dtype():
    """float32 estimates and targets (a batch) are subtracted in float32, as a run's metrics always did."""
    v_hat, v = velocities(100, np.float32)
    expected = np.linalg.norm((v_hat - v).astype(np.float64), axis=1)
    np.testing.assert_allclose(vector_errors(v_hat, v).numpy(), expected, rtol=1e-15)
    assert vector_errors(v_hat, v).dtype == torch.float64


def test_predicts_scores_are_the_functions():
    v_hat, v = velocities(60, np.float64)
    frame = pd.DataFrame({"trajectory": np.repeat([4, 5], 30), "t": np.tile(np.arange(30.0), 2)})
    frame[TRUE], frame[PRED] = v, v_hat
    table = scores(frame, 10, {4: "test", 5: "val"})
    scored = frame[frame.groupby("trajectory").cumcount() >= 10]
    for name, rows in [("T4", scored[scored.trajectory == 4]), ("T5", scored[scored.trajectory == 5]),
                       ("all", scored)]:
        assert table.loc[name, "vrmse"] == vrmse(rows[PRED].to_numpy(), rows[TRUE].to_numpy())
        assert table.loc[name, "vmae"] == vmae(rows[PRED].to_numpy(), rows[TRUE].to_numpy())
        assert table.loc[name, "epochs"] == 20 * (2 if name == "all" else 1)
    assert table.loc["all", "role"] == "mixed" and table.loc["T4", "role"] == "test"


def test_the_drift_scores_vrmse_is_the_function():
    v_hat, v = velocities(40, np.float64)
    draws = pd.DataFrame({"subset": "test", "draw": np.repeat([0, 1], 20), "trajectory": 4,
                          "t": np.tile(np.arange(20.0), 2)})
    draws[TRUE], draws[PRED], draws[LS] = v, v_hat, v + 0.01
    assert frame_vrmse(draws, PRED) == vrmse(v_hat, v)
    assert frame_vrmse(draws, LS) == vrmse(v + 0.01, v)
    table = pd.DataFrame({"drift_final_m": [1.0], "drift_max_m": [2.0], "drift_pct": [0.1], "ls_drift_final_m": [1.0],
                          "drift_ratio": [1.0]}, index=pd.MultiIndex.from_tuples([("test", 4)],
                                                                               names=["subset", "trajectory"]))
    metrics = navigation_metrics(table, draws)
    assert metrics["test/nav/vrmse"] == vrmse(v_hat, v) and metrics["test/nav/ls_vrmse"] == vrmse(v + 0.01, v)
