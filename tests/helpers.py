"""Helpers the tests share: the runs of a store, and what a clean failure of the entry point looks like."""

from __future__ import annotations

import http.client

import mlflow
import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from dvl_deeponet.data.akit import load_trajectories
from dvl_deeponet.scoring.predictions import PRED


def runs_in(uri: str, filter_string: str = "", jobs_only: bool = False) -> list:
    """Every run of every experiment of the store, oldest first (the members of a job start together: first ended
    first); jobs_only: without sweeps' parent runs."""
    client = MlflowClient(uri)
    found = client.search_runs([e.experiment_id for e in client.search_experiments()], filter_string=filter_string,
                               order_by=["attributes.start_time ASC", "attributes.end_time ASC"], max_results=50000)
    return [r for r in found if not jobs_only or r.data.tags.get("role") != "sweep"]


def only_run(uri: str):
    """The one run of the store (fails if there are none or several)."""
    [run] = runs_in(uri)
    return run


def assert_clean_failure(code: int, uri: str, capsys, message: str) -> None:
    """Exit 2 with one `error: <message>` line on stderr, no traceback, and no MLflow run left behind."""
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"error: {message}" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert runs_in(uri) == []


def assert_reloads_its_test_predictions(trained, run_id: str, uri: str, akit_root):
    """A loaded run predicts its own test_predictions.csv again on every test trajectory; returns the last one."""
    logged = pd.read_csv(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="test_predictions.csv",
                                                             tracking_uri=uri))
    for traj_id, rows in logged.groupby("trajectory"):
        [traj] = load_trajectories(akit_root, [traj_id]).values()
        again = trained.predict_trajectory(traj).iloc[trained.eval_from:]
        assert again[PRED].to_numpy() == pytest.approx(rows[PRED].to_numpy(), abs=1e-5)
    return traj


def predictions(store, run_id: str, split: str, tmp_path) -> pd.DataFrame:
    """A run's logged `<split>_predictions.csv` from the store {"uri": ...}, indexed by (trajectory, t)."""
    local = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=f"{split}_predictions.csv",
                                                dst_path=str(tmp_path / split / run_id), tracking_uri=store["uri"])
    return pd.read_csv(local).set_index(["trajectory", "t"]).sort_index()


def vrmse_of_mean(frames: list[pd.DataFrame]) -> float:
    """sqrt of the mean squared norm of (mean v_pred - v_true), from the frames' columns by hand."""
    true, pred = [f"v_true_{x}" for x in "xyz"], [f"v_pred_{x}" for x in "xyz"]
    first = frames[0]
    assert all(f.index.equals(first.index) and np.array_equal(f[true].to_numpy(), first[true].to_numpy())
               for f in frames)
    error = np.mean([f[pred].to_numpy() for f in frames], axis=0) - first[true].to_numpy()
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def epoch_inputs(n: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    """Random epoch inputs of one trajectory (as datamodule.epoch_inputs returns them), DVL epochs 1.0025 s apart."""
    rng = np.random.default_rng(seed)
    return {"t": np.arange(n) * 1.0025, "v": rng.normal(size=(n, 3)), "y_full": rng.normal(size=(n, 4)),
            "beams": rng.normal(size=(n, 4)), "mask": np.ones((n, 4)), "imu": rng.normal(size=(n, 6)),
            "imu_raw": rng.normal(size=(n, 100, 6))}


def forward(handler, target: str, body: bytes, timeout: float) -> None:
    """Answer an http.server request `handler` (its body `body` read) with what `target` (host:port) answers it."""
    upstream = http.client.HTTPConnection(target, timeout=timeout)
    headers = {k: v for k, v in handler.headers.items() if k.lower() not in ("host", "connection")}
    upstream.request(handler.command, handler.path, body=body, headers=headers)
    answer = upstream.getresponse()
    data = answer.read()
    handler.send_response(answer.status)
    for key, value in answer.getheaders():
        if key.lower() not in ("transfer-encoding", "connection", "content-length"):
            handler.send_header(key, value)
    handler.send_header("Content-Length", str(len(data)))
    handler.end_headers()
    handler.wfile.write(data)
    upstream.close()
