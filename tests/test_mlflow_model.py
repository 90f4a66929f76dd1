"""Every run logs its estimator as an MLflow model that predicts what `dvl_deeponet.predict` does."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import one_epoch_store
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.types import DataType
from mlflow.types.schema import Array
from omegaconf import open_dict

from dvl_deeponet import predict
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.inference.loading import IMU_COLUMNS, TrainedEstimator, identity_normalizer
from dvl_deeponet.mlflow_model import load_model, log_estimator_model, write_model_input
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.scoring.predictions import COV

V_PRED = ["v_pred_x", "v_pred_y", "v_pred_z"]
TRAJECTORY = 2  # a test trajectory of split S2
# A learned estimator (checkpoint) and a model-based one tuned on validation (its choice is in the config).
RUNS = {"deeponet": ["variant=III", "split=S2"], "kf": ["model=kf", "variant=II", "split=S2"]}
TOL = dict(rtol=0, atol=1e-6)  # predict's CSV holds float32 values printed to their shortest repr


@pytest.fixture(scope="module")
def store(akit_root, parse_cache, tmp_path_factory):
    """The 1-epoch runs of RUNS in one MLflow store: (uri, {name: run id}, folder)."""
    return one_epoch_store(akit_root, parse_cache, tmp_path_factory.mktemp("mlflow-model"), RUNS)


@pytest.fixture(scope="module")
def predicted(store, akit_root, parse_cache):
    """predict's CSV and its inputs= file (MLflow's serving JSON) of TRAJECTORY, per run: {name: (csv, json)}."""
    uri, runs, tmp = store
    folder = tmp / "input"
    folder.mkdir()
    (folder / f"Trajectory{TRAJECTORY}").symlink_to(akit_root / f"Trajectory{TRAJECTORY}")
    out = {}
    for name, run_id in runs.items():
        csv, inputs = tmp / f"{name}.csv", tmp / f"{name}-input.json"
        assert predict.main([f"run_id={run_id}", f"tracking_uri={uri}", f"input={folder}", f"output={csv}",
                             f"cache_dir={parse_cache}", f"inputs={inputs}"]) == 0
        out[name] = (pd.read_csv(csv), inputs)
    return out


def model_uri(uri: str, run_id: str) -> str:
    """models:/<id> of the run's one logged model, as MLflow's own loaders take it."""
    [logged] = MlflowClient(uri).search_logged_models(
        [MlflowClient(uri).get_run(run_id).info.experiment_id], filter_string=f"source_run_id = '{run_id}'")
    return f"models:/{logged.model_id}"


@pytest.fixture(autouse=True)
def tracking(store, monkeypatch):
    """runs:/ URIs resolve against the test store."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store[0])
    monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")


@pytest.mark.parametrize("name", list(RUNS))
def test_every_run_logs_its_model(store, name, tmp_path):
    uri, runs, _ = store
    run = MlflowClient(uri).get_run(runs[name])
    [logged] = mlflow.search_logged_models(experiment_ids=[run.info.experiment_id], output_format="list",
                                           filter_string=f"source_run_id = '{run.info.run_id}'")
    assert logged.name == run.info.run_name  # in the UI's list of the experiment's models, and runs:/<id>/<name>
    assert [m.model_id for m in run.outputs.model_outputs] == [logged.model_id]  # the runs table's Models column
    info = mlflow.models.get_model_info(f"runs:/{run.info.run_id}/{run.info.run_name}")
    assert info.model_id == logged.model_id and info.saved_input_example_info["type"] == "dataframe"
    inputs = info.signature.inputs
    assert inputs.input_names()[:6] == ["trajectory", "t", "beam1", "beam2", "beam3", "beam4"]
    assert "imu_raw" not in inputs.input_names()  # neither estimator reads the raw IMU window
    imu_required = {spec.name: spec.required for spec in inputs.inputs if spec.name in IMU_COLUMNS}
    assert imu_required == dict.fromkeys(IMU_COLUMNS, name == "deeponet")  # variant II: no IMU
    # the Kalman filter's posterior covariance (six entries); DeepONet reports none
    assert info.signature.outputs.input_names() == ["trajectory", "t", *V_PRED, *(COV if name == "kf" else [])]
    folder = Path(mlflow.artifacts.download_artifacts(f"models:/{logged.model_id}", dst_path=str(tmp_path)))
    files = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}
    assert {"MLmodel", "requirements.txt", "input_example.json", "serving_input_example.json",
            "artifacts/config.yaml"} <= files
    assert any(f.endswith(".ckpt") for f in files)  # the weights, or what a model-based run fitted (the KF's q)
    assert (folder / "requirements.txt").read_text().split()[:3] == [
        "dvl-deeponet==0.1.0", f"mlflow=={mlflow.__version__}", f"torch=={torch.__version__.split('+')[0]}"]


@pytest.mark.parametrize("name", list(RUNS))
def test_pyfunc_predicts_what_predict_writes(store, predicted, akit_root, parse_cache, name):
    uri, runs, _ = store
    reference, _ = predicted[name]
    model = mlflow.pyfunc.load_model(model_uri(uri, runs[name]))
    trained = TrainedEstimator.from_run(runs[name], uri)
    table = trained.model_input(load_trajectory(akit_root, TRAJECTORY, parse_cache))
    assert len(table) == len(reference) == 400
    if name == "deeponet":
        assert table[["beam1", "beam2", "beam3", "beam4"]].isna().any(axis=None)  # variant III: outages as NaN
    out = model.predict(table)
    assert list(out.columns) == ["trajectory", "t", *V_PRED, *(COV if name == "kf" else [])]
    assert (out.trajectory == TRAJECTORY).all()
    np.testing.assert_allclose(out.t, reference.t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[V_PRED], reference[V_PRED], **TOL)
    if name == "kf":  # the filter's covariance, ~1e-3 (m/s)^2: what predict's CSV holds
        np.testing.assert_allclose(out[COV], reference[COV], rtol=1e-6, atol=1e-9)
    shuffled = table.sample(frac=1.0, random_state=0)  # rows in any order: grouped and ordered by t inside
    again = model.predict(shuffled)
    np.testing.assert_array_equal(again[V_PRED].to_numpy(), out[V_PRED].to_numpy()[shuffled.index])


def test_mlflow_models_predict_cli_gives_predicts_velocities(store, predicted):
    uri, runs, tmp = store
    reference, inputs = predicted["deeponet"]
    output = tmp / "cli-output.json"
    mlflow_cli = Path(sys.executable).with_name("mlflow")
    proc = subprocess.run([str(mlflow_cli), "models", "predict", "-m", model_uri(uri, runs["deeponet"]),
                           "-i", str(inputs), "-t", "json", "-o", str(output), "--env-manager", "local"],
                          capture_output=True, text=True, timeout=300, cwd=tmp,
                          env=os.environ | {"MLFLOW_TRACKING_URI": uri})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = pd.DataFrame(json.loads(output.read_text())["predictions"])
    assert len(out) == len(reference) and (out.trajectory == TRAJECTORY).all()
    np.testing.assert_allclose(out[V_PRED], reference[V_PRED], **TOL)


def test_csv_input_optional_imu_and_input_errors(store, predicted, tmp_path):
    uri, runs, _ = store
    reference, inputs = predicted["deeponet"]
    served = json.loads(inputs.read_text())["dataframe_split"]  # MLflow's own serving format, NaN beams included
    table = pd.DataFrame(served["data"], columns=served["columns"])
    table.to_csv(tmp_path / "input.csv", index=False)  # as `mlflow models predict -t csv` reads it: NaN = empty
    from_csv = pd.read_csv(tmp_path / "input.csv")
    assert from_csv[["beam1", "beam2", "beam3", "beam4"]].isna().any(axis=None)
    model = mlflow.pyfunc.load_model(model_uri(uri, runs["deeponet"]))
    np.testing.assert_allclose(model.predict(from_csv)[V_PRED], reference[V_PRED], **TOL)
    dvl_only = mlflow.pyfunc.load_model(model_uri(uri, runs["kf"]))  # variant II: the IMU columns are optional
    kf_table = json.loads(predicted["kf"][1].read_text())["dataframe_split"]
    kf_table = pd.DataFrame(kf_table["data"], columns=kf_table["columns"]).drop(columns=IMU_COLUMNS)
    np.testing.assert_allclose(dvl_only.predict(kf_table)[V_PRED], predicted["kf"][0][V_PRED], **TOL)
    trained = TrainedEstimator.from_run(runs["deeponet"], uri)
    with pytest.raises(ConfigError, match="missing columns acc_x"):
        trained.predict_table(table.drop(columns="acc_x"))
    with pytest.raises(ConfigError, match="two rows with the same t"):
        trained.predict_table(pd.concat([table, table.iloc[:1]]))


def test_an_estimator_reading_the_raw_imu_takes_it_as_an_array_column(store, compose_cfg, akit_root, parse_cache,
                                                                      tmp_path):
    """BeamsNetV1 with initial weights (no training: cheap), logged by log_estimator_model in a run of its own."""
    cfg = compose_cfg("model=beamsnet_v1", "split=S2")
    with open_dict(cfg):
        del cfg.hydra  # a run's config: Hydra's own node is not part of it
    torch.manual_seed(0)
    weights = {f"estimator.{k}": v for k, v in build_estimator(cfg).state_dict().items()}
    checkpoint = tmp_path / "best-epoch=0.ckpt"
    torch.save({"state_dict": weights, "AkitDataModule": {"normalizer": identity_normalizer(10).state_dict()}},
               checkpoint)
    traj = load_trajectory(akit_root, TRAJECTORY, parse_cache)
    trained = TrainedEstimator.from_config(cfg, checkpoint)
    with mlflow.start_run(experiment_id=mlflow.set_experiment("dvl-deeponet").experiment_id) as run:
        log_estimator_model(cfg, trained, str(checkpoint), traj)
    model = mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/model")
    [raw] = [spec for spec in model.metadata.signature.inputs.inputs if spec.name == "imu_raw"]
    assert raw.type == Array(Array(DataType.double))
    table = trained.model_input(traj)
    assert np.asarray(table.imu_raw.iloc[0]).shape == (100, 6)
    np.testing.assert_array_equal(model.predict(table)[V_PRED], trained.predict_trajectory(traj)[V_PRED])
    with pytest.raises(MlflowException, match="imu_raw"):
        model.predict(table.drop(columns="imu_raw"))
    with pytest.raises(ConfigError, match="reads the raw IMU window of every epoch: give the column imu_raw"):
        trained.predict_table(table.drop(columns="imu_raw"))
    with pytest.raises(ConfigError, match="no CSV form"):
        write_model_input(table, tmp_path / "input.csv")


def test_a_model_logged_where_python_writes_bytecode_holds_no_pycache(store, compose_cfg, akit_root, parse_cache,
                                                                      monkeypatch):
    """MLflow imports the saved code file while logging; Python's default (no PYTHONDONTWRITEBYTECODE) would leave
    a __pycache__ in the model, which the checked loader refuses as a file of no logged model."""
    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    cfg = compose_cfg("model=ls", "split=S2")
    with open_dict(cfg):
        del cfg.hydra
    trained = TrainedEstimator.from_config(cfg)
    with mlflow.start_run(experiment_id=mlflow.set_experiment("dvl-deeponet").experiment_id) as run:
        log_estimator_model(cfg, trained, None, load_trajectory(akit_root, TRAJECTORY, parse_cache))
    files = {Path(f.path).name for f in MlflowClient().list_artifacts(run.info.run_id, "model")}
    assert "__pycache__" not in files and "velocity_model.py" in files
    assert sys.dont_write_bytecode is False  # restored
    load_model(f"runs:/{run.info.run_id}/model", store[0])


def test_the_logged_model_is_named_after_its_run_described_and_holds_the_kept_epochs_scores(run_cli):
    """The model's page (MLflow's client reads what the UI shows): the run's name, a description of what it is and
    scores, the kept epoch as its step; its metrics the kept epoch's and the test and drift scores, each logged
    once, with the dataset it was computed on; a single run has no `seeds` param."""
    code, uri = run_cli("data.drift_draws=1", epochs=4)
    assert code == 0
    client = MlflowClient(uri)
    [run] = client.search_runs([e.experiment_id for e in client.search_experiments()])
    [logged] = client.search_logged_models([run.info.experiment_id])
    kept = int(run.data.metrics["val/best_epoch"])
    assert logged.name == run.info.run_name
    scores = run.data.metrics
    assert logged.tags["mlflow.note.content"] == (
        f"deeponet (scenario I, split S1), kept epoch {kept}: validation VRMSE {scores['val/vrmse_best']:.4f} m/s; "
        f"test VRMSE {scores['test/vrmse']:.4f} m/s, final drift {scores['test/nav/drift_ratio']:.2f} × least "
        "squares' on trajectories 4, 5")
    [output] = run.outputs.model_outputs
    assert (output.model_id, output.step) == (logged.model_id, kept)  # the runs table's Models column, its step
    for key in [k for k in scores if k.startswith("test/")]:  # each test score once, at the kept epoch
        assert [m.step for m in client.get_metric_history(run.info.run_id, key)] == [kept], key
    metrics = {m.key: m for m in logged.metrics}
    assert len(metrics) == len(logged.metrics)  # one value per key
    assert {m.step for m in metrics.values()} == {kept}
    history = client.get_metric_history(run.info.run_id, "val/vrmse")
    assert metrics["val/vrmse"].value == min(m.value for m in history) == pytest.approx(scores["val/vrmse_best"],
                                                                                        rel=1e-6)
    assert {"test/vrmse", "test/r2", "test/drift_final_m", "test/nav/drift_ratio", "val/nav/drift_ratio",
            "train/loss"} <= {*metrics}
    assert all(m.value == scores[k] for k, m in metrics.items() if not k.startswith(("train/", "val/v", "val/l")))
    assert {k.split("/")[0]: m.dataset_name for k, m in metrics.items() if k.startswith(("test/", "val/nav/"))} == {
        "val": "A-KIT-original-S1-val", "test": "A-KIT-original-S1-test"}
    digests = {d.dataset.name: d.dataset.digest for d in run.inputs.dataset_inputs}
    assert all(m.dataset_digest == digests[m.dataset_name] for m in metrics.values() if m.dataset_name)
    assert "seeds" not in run.data.params and run.data.params["Seed"] == "0"
