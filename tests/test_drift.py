"""Dead-reckoning drift (drift.py): known answers, the frames against the real data, and real LS runs."""

from __future__ import annotations

import math
import re

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main, quick_drift
from helpers import runs_in
from mlflow.tracking import MlflowClient

from dvl_deeponet.config.checks import check_metrics
from dvl_deeponet.data.akit import load_trajectories
from dvl_deeponet.data.ground_truth import body_to_ned, gt_at
from dvl_deeponet.errors import DataError, DivergedError
from dvl_deeponet.scoring.drift import drift_metrics, drift_table, trajectory_drift
from dvl_deeponet.scoring.predictions import PRED, TRUE

TEST_IDS = [2, 3, 4, 5, 9, 10]  # the test trajectories of S1-S3


def still_gt(t: np.ndarray, v_ned=(1.0, 0.0, 0.0), roll=0.0, pitch=0.0, yaw=0.0) -> np.ndarray:
    """A GT array (t, lon, lat, alt, v_N, v_E, v_D, roll, pitch, yaw) of constant velocity and attitude."""
    gt = np.zeros((len(t), 10))
    gt[:, 0], gt[:, 4:7], gt[:, 7:10] = t, v_ned, (roll, pitch, yaw)
    return gt


def elementary(axis: int, angle: float) -> np.ndarray:
    """The rotation by angle about one coordinate axis (0: x, 1: y, 2: z), body to navigation."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = [k for k in range(3) if k != axis]
    matrix = np.eye(3)
    matrix[i, i], matrix[i, j], matrix[j, i], matrix[j, j] = c, -s, s, c
    return matrix if axis != 1 else matrix.T  # about y the sine terms sit the other way round


def test_a_constant_error_drifts_linearly():
    t = np.cumsum(np.r_[0.0, np.full(100, 1.0025)]) + 19.0  # DVL spacing, starting at the first scored epoch
    v = np.tile([1.5, 0.2, 0.0], (101, 1))
    drift = trajectory_drift(t, v, v + [0.1, 0.0, 0.0], still_gt(t, v_ned=(1.5, 0.2, 0.0)))
    assert drift.drift[:, 0] == pytest.approx(0.1 * (t - t[0]))  # north, from 0 at the first epoch
    assert drift.drift[:, 1] == pytest.approx(0.0, abs=1e-12)
    summary = drift.summary()
    assert summary["drift_final_m"] == pytest.approx(0.1 * (t[-1] - t[0])) == summary["drift_max_m"]
    assert summary["distance_m"] == pytest.approx(math.hypot(1.5, 0.2) * (t[-1] - t[0]))
    assert summary["drift_pct"] == pytest.approx(100 * 0.1 / math.hypot(1.5, 0.2))
    # An error that turns back halfway ends where it started: the largest drift is halfway.
    back = np.where((np.arange(101) <= 50)[:, None], [0.1, 0.0, 0.0], [-0.1, 0.0, 0.0])
    summary = trajectory_drift(t, v, v + back, still_gt(t)).summary()
    assert summary["drift_final_m"] == pytest.approx(0.0, abs=1e-12)
    assert summary["drift_max_m"] == pytest.approx(0.1 * (t[50] - t[0]))


def test_the_rotation_is_body_to_ned_zyx():
    rng = np.random.default_rng(0)
    roll, pitch, yaw = rng.uniform(-np.pi, np.pi, (3, 20))
    matrices = body_to_ned(roll, pitch, yaw)
    for matrix, r, p, y in zip(matrices, roll, pitch, yaw, strict=True):
        assert matrix == pytest.approx(elementary(2, y) @ elementary(1, p) @ elementary(0, r))
    # Heading east (yaw 90 deg), a forward error drifts east; nose up 90 deg, it points up (-D); right wing
    # down 90 deg (roll), a starboard error points down.
    assert body_to_ned(*np.array([[0.0], [0.0], [np.pi / 2]]))[0] @ [1, 0, 0] == pytest.approx([0, 1, 0], abs=1e-12)
    assert body_to_ned(*np.array([[0.0], [np.pi / 2], [0.0]]))[0] @ [1, 0, 0] == pytest.approx([0, 0, -1], abs=1e-12)
    assert body_to_ned(*np.array([[np.pi / 2], [0.0], [0.0]]))[0] @ [0, 1, 0] == pytest.approx([0, 0, 1], abs=1e-12)
    # Yaw is given in [0, 2 pi): between 6.2 and 0.05 rad the heading is near north, not south.
    gt = still_gt(np.array([0.0, 1.0]))
    gt[:, 9] = [6.2, 0.05]
    rotation, _ = gt_at(gt, np.array([0.5]))
    heading = (6.2 - 2 * math.pi + 0.05) / 2
    assert rotation[0] @ [1, 0, 0] == pytest.approx([math.cos(heading), math.sin(heading), 0.0])


def test_overall_drift_metrics():
    t = np.arange(19.0, 120.0)
    frames, gts = [], {}
    for traj, (error, speed) in {4: (0.1, 1.0), 5: (0.3, 2.0)}.items():
        v = np.tile([speed, 0.0, 0.0], (len(t), 1))
        frames.append(pd.DataFrame({"trajectory": traj, "t": t, **dict(zip(TRUE, v.T, strict=True)),
                                    **dict(zip(PRED, (v + [0.0, error, 0.0]).T, strict=True))}))
        gts[traj] = still_gt(t, v_ned=(speed, 0.0, 0.0), yaw=0.3)
    table = drift_table(pd.concat(frames).sample(frac=1.0, random_state=0), gts)  # row order does not matter
    assert table.loc[4, "drift_final_m"] == pytest.approx(10.0) and table.loc[5, "distance_m"] == pytest.approx(200.0)
    metrics = drift_metrics(table)
    assert metrics["test/drift_final_m"] == pytest.approx((10.0 + 30.0) / 2)
    assert metrics["test/drift_max_m"] == pytest.approx(30.0)
    assert metrics["test/drift_pct"] == pytest.approx(100 * 40.0 / 300.0)  # sum of finals over sum of distances
    assert metrics["test/T4/drift_pct"] == pytest.approx(10.0) and metrics["test/T5/distance_m"] == pytest.approx(200)


def test_a_large_drift_is_a_result_a_non_finite_one_is_not():
    check_metrics({"test/drift_max_m": 5e4, "test/T9/drift_final_m": 5e4, "test/T9/distance_m": 900.0})
    for name in ("test/drift_final_m", "test/T4/drift_pct"):
        with pytest.raises(DivergedError, match=f"{name}=nan"):
            check_metrics({name: float("nan")})


@pytest.mark.parametrize("pitch_sign", [1.0, -1.0])
def test_rotated_dvl_velocity_matches_the_gt_velocity(akit_root, parse_cache, pitch_sign):
    """R(GT attitude) v_DVL against the GT NED velocity; the loader's pitch sign (corrected release) fits best."""
    horizontal, vertical = {}, {}
    for i, traj in load_trajectories(akit_root, range(1, 14), parse_cache).items():
        gt = traj.gt.copy()
        gt[:, 8] *= pitch_sign
        rotation, velocity = gt_at(gt, traj.t)
        residual = np.einsum("kij,kj->ki", rotation, traj.velocity) - velocity
        horizontal[i] = float(np.sqrt(np.mean(np.sum(residual[:, :2] ** 2, axis=1))))
        vertical[i] = float(np.sqrt(np.mean(residual[:, 2] ** 2)))
    # Measured: horizontal rms 0.024 (T12) to 0.239 m/s (T8), median 0.13 m/s, about 7 % of the 1.6-2.2 m/s
    # speed, with no constant mounting rotation (the best-fit heading offset per trajectory ranges -2.0..+1.6 deg).
    assert max(horizontal.values()) < 0.25 and np.median(list(horizontal.values())) < 0.15
    if pitch_sign == 1.0:
        assert max(vertical.values()) < 0.18  # T11 0.174
    else:  # the original release's pitch sign: T9 (pitch -0.3..0.3 rad) goes wrong vertically
        assert vertical[9] > 1.0


@pytest.fixture(scope="module")
def ls_store(akit_root, parse_cache, tmp_path_factory):
    """A store with real model=ls runs on S1, S2, S3 (test T4, T5 / T2, T3 / T9, T10), and a way to add runs."""
    tmp = tmp_path_factory.mktemp("drift")
    uri = f"sqlite:///{tmp}/mlflow.db"

    def run(*overrides: str) -> int:
        with pytest.MonkeyPatch.context() as mp:
            mp.chdir(tmp)  # MLflow puts a SQLite store's artifacts in ./mlruns
            return call_main(["dvl_deeponet.run", *[o for o in overrides if o.startswith("-")],
                              f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                              f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp}/outputs",
                              f"hydra.sweep.dir={tmp}/multirun", "trainer.enable_progress_bar=false",
                              *quick_drift(1),  # the drift here is the test noise's, not the drift score's draws
                              *[o for o in overrides if not o.startswith("-")]])

    assert run("-m", "model=ls", "split=S1,S2,S3") == 0
    return run, uri, tmp


def test_least_squares_drift_on_the_test_trajectories(ls_store):
    """The real LS runs log the drift the issue measured, overall as defined, and from their logged predictions."""
    _, uri, tmp = ls_store
    runs = runs_in(uri, "attributes.status = 'FINISHED'", jobs_only=True)
    assert len(runs) == 3
    per_trajectory = {}
    for run in runs:
        metrics = run.data.metrics
        trajectories = MlflowClient(uri).load_table(run.info.experiment_id, "test_trajectories.json", [run.info.run_id])
        table = trajectories.set_index("trajectory")[["drift_final_m", "drift_max_m", "distance_m", "drift_pct"]]
        ids = list(table.index)
        per_trajectory |= table.to_dict("index")
        assert metrics["test/drift_final_m"] == pytest.approx(table["drift_final_m"].mean())
        assert metrics["test/drift_max_m"] == pytest.approx(table["drift_max_m"].max())
        overall = 100 * table["drift_final_m"].sum() / table["distance_m"].sum()
        assert metrics["test/drift_pct"] == pytest.approx(overall)
        # The logged metrics are those of the logged predictions (what the report's tracks are drawn from).
        frame = pd.read_csv(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, tracking_uri=uri,
                                                                artifact_path="test_predictions.csv"))
        gts = {i: t.gt for i, t in load_trajectories(run.data.params["data/root"], ids,
                                                     run.data.params["data/cache_dir"]).items()}
        again = drift_table(frame, gts).loc[table.index, table.columns]
        np.testing.assert_allclose(again.to_numpy(float), table.to_numpy(float), rtol=1e-5)
    table = pd.DataFrame(per_trajectory).T.sort_index()
    assert list(table.index) == TEST_IDS
    # The issue (LS, the paper's noise): 0.7-4.3 m final horizontal drift on T2-T5, T9, T10.
    assert table["drift_final_m"].between(0.7, 4.3).all()
    # Its 669-893 m are the whole 400 s (T9's 893 m with the vertical speed); the scored epochs k >= 19 cover
    # 630-835 m of horizontal travel.
    assert table["distance_m"].between(620.0, 893.0).all()
    # Its 0.15-0.42 % cannot all hold with 0.7 m over >= 669 m (<= 0.105 %); measured 0.125 (T9) - 0.39 (T4) %.
    assert table["drift_pct"].between(0.7 / 893 * 100, 0.42).all()
    measured = {2: (1.653, 3.537, 629.7), 3: (2.020, 3.028, 644.0), 4: (2.770, 2.814, 709.0),
                5: (2.185, 3.571, 780.1), 9: (1.048, 2.252, 835.4), 10: (1.417, 3.047, 683.0)}
    for i, values in measured.items():
        assert tuple(table.loc[i, ["drift_final_m", "drift_max_m", "distance_m"]]) == pytest.approx(values, rel=2e-3)
    log = "\n".join(p.read_text() for p in (tmp / "multirun").rglob("*.log"))
    assert "drift_final_m" in log and "distance_m" in log  # the run's printed summary table


def test_a_non_finite_drift_fails_the_run(ls_store, monkeypatch, capsys):
    import dvl_deeponet.training.job as train_module

    run, uri, _ = ls_store
    real = train_module.drift_table
    monkeypatch.setattr(train_module, "drift_table", lambda *args: real(*args).assign(drift_final_m=np.nan))
    capsys.readouterr()
    assert run("model=ls", "split=S3") == 2
    # The first score checked names it: a test trajectory's (its table) or the overall one.
    assert re.search(r"error: test/(T\d+/)?drift_final_m=nan: not a finite number", capsys.readouterr().err)
    assert runs_in(uri)[-1].info.status == "FAILED"


def test_drift_never_holds_the_gt_ends():
    """A GT that stops (or starts) more than half a DVL interval from the scored epochs: a DataError, no drift."""
    t = 19.0 + 1.0025 * np.arange(200)
    v = np.tile([1.5, 0.2, 0.0], (200, 1))
    predictions = pd.DataFrame({"trajectory": 7, "t": t, **dict(zip(TRUE, v.T, strict=True)),
                                **dict(zip(PRED, (v + 0.1).T, strict=True))})
    for gt_t in (t[:-1], t[1:], t + 0.6, t - 0.6):
        with pytest.raises(DataError, match=rf"^the GT of trajectory 7 spans {gt_t[0]:.3f}-{gt_t[-1]:.3f} s, "
                                            rf"expected it to cover the scored DVL epochs 19.000-{t[-1]:.3f} s"):
            drift_table(predictions, {7: still_gt(gt_t)})
    for gt_t in (t + 0.4, t - 0.4):  # within half a DVL interval: the same constant GT, the same drift
        assert drift_table(predictions, {7: still_gt(gt_t)}).equals(drift_table(predictions, {7: still_gt(t)}))
