"""A run logs through one object, its record (tracking.runs.RunRecord): its test result in one place, in the order
the store and UI show it, and its MLflow model from the objects the run built, which are what its files load."""

from __future__ import annotations

import ast
import time
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

import dvl_deeponet.training.fit as fit
import dvl_deeponet.training.job as job
from dvl_deeponet.data.inputs import checkpoint_inputs
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.mlflow_model import run_model, signature
from dvl_deeponet.models.base import Tuned
from dvl_deeponet.scoring.predictions import prediction_table
from dvl_deeponet.tracking.runs import RunResult, open_run
from dvl_deeponet.training.build import build


def run_config(compose_cfg, *overrides: str):
    """A run's config, without Hydra's own node (as a run logs it)."""
    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return cfg


# A learned estimator (a checkpoint of its weights), a model-based one whose choice tuned on validation is kept in a
# checkpoint (the KF's q) and one that keeps none (LS).
BUILT = {"deeponet": (["variant=III", "split=S2"], True), "kf": (["model=kf", "variant=II", "split=S2"], True),
         "ls": (["model=ls"], False)}


@pytest.mark.parametrize("name", list(BUILT))
def test_the_model_served_from_the_runs_objects_is_the_one_its_files_load(compose_cfg, tmp_path, name):
    overrides, kept = BUILT[name]
    cfg = run_config(compose_cfg, *overrides)
    torch.manual_seed(0)
    datamodule, module = build(cfg)
    checkpoint = None
    if kept:  # what a run keeps: the module's weights and fitted state with the data module's input state
        checkpoint = str(tmp_path / "best-epoch=0.ckpt")
        torch.save({"state_dict": module.state_dict()} | checkpoint_inputs(datamodule), checkpoint)
    served = run_model(cfg, module.estimator, datamodule, checkpoint)
    loaded = TrainedEstimator.from_config(cfg, checkpoint)
    assert served.config is cfg and served.checkpoint == checkpoint
    assert served.example is datamodule.trajectories[cfg.split.test[0]]
    assert served.trained.estimator is module.estimator and not module.estimator.training  # served in eval mode
    example = served.trained.model_input(served.example)
    pd.testing.assert_frame_equal(example, loaded.model_input(served.example))
    raw = "imu_raw" in example
    assert signature(served.trained, raw).to_dict() == signature(loaded, raw).to_dict()
    assert served.trained.normalizer.state_dict() == loaded.normalizer.state_dict()
    assert (served.trained.attitude, served.trained.envelope) == (loaded.attitude, loaded.envelope)
    np.testing.assert_array_equal(served.trained.predict_trajectory(served.example)[["v_pred_x", "v_pred_y"]],
                                  loaded.predict_trajectory(served.example)[["v_pred_x", "v_pred_y"]])


class StubModel:
    """A run's model that records when it was logged: the step, and what the run held by then."""

    def __init__(self, client: MlflowClient):
        self.client, self.logged = client, []

    def log(self, step: int, name: str, description: str) -> str | None:
        run = self.client.get_run(mlflow.active_run().info.run_id)
        self.logged.append((step, {a.path for a in self.client.list_artifacts(run.info.run_id)}, set(run.data.metrics),
                            name, description))
        return None


def result(tuned: Tuned | None) -> RunResult:
    """A test result of trajectory 2 (five epochs), its scores one overall, one of the trajectory's, the kept ones."""
    rng = np.random.default_rng(0)
    frame = prediction_table(np.full(5, 2), np.arange(5.0), rng.normal(size=(5, 3)), rng.normal(size=(5, 3)),
                             np.ones((5, 4)))
    scores = {"test/vrmse": 0.2, "test/T2/vrmse": 0.21, "val/vrmse_best": 0.25, "best_epoch": 1}
    if tuned is not None:
        scores |= {"val/vrmse_best": tuned.validation_vrmse, "val/vrmse_network": 0.25}
    return RunResult(scores, frame, frame, 1, None, {"fitted_q": torch.tensor(0.5), "weights": torch.zeros(3)},
                     tuned)


@pytest.mark.parametrize("epochs", [True, False], ids=["validated", "no-validation"])
def test_the_record_logs_a_result_in_one_place_in_order(compose_cfg, tmp_path, monkeypatch, epochs):
    monkeypatch.chdir(tmp_path)  # a SQLite store's artifacts go to ./mlruns
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    cfg = run_config(compose_cfg, f"logger.mlflow.tracking_uri={uri}", "trainer.max_epochs=3")
    client = MlflowClient(uri)
    model = StubModel(client)
    tuned = Tuned({"k": 2}, 0.24, {"gate_k": "2"})
    with open_run(cfg, True, started=time.time() - 5.0) as record:
        if epochs:
            record.log_epochs([{"val/vrmse_best": 0.3, "val/best_epoch": 0.0, "val/vrmse": 0.3},
                               {"val/vrmse_best": 0.25, "val/best_epoch": 1.0, "val/vrmse": 0.25}])
        record.log_result(result(tuned), model)
    run = client.get_run(record.run_id)
    assert run.info.status == "FINISHED"
    [(step, artifacts, metrics, name, description)] = model.logged
    assert step == 1  # the kept epoch
    assert name == run.info.run_name
    assert description.startswith(f"{cfg.model.name} (scenario I, split S1), kept epoch 1: ")
    assert {"test_predictions.csv", "val_predictions.csv", "figures"} <= artifacts  # logged before the model...
    assert "test/vrmse" not in metrics  # ...and the kept scores after it, linked to it
    assert run.data.tags["gate_k"] == "2" and run.data.params["fitted/q"] == "0.5" and "fitted/weights" not in [
        *run.data.params]
    history = {key: [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, key)]
               for key in run.data.metrics}
    # Each score once: the test ones at the kept epoch; the kept value of what every epoch logs at the last step
    assert history["val/vrmse_best"] == ([(0, 0.3), (1, 0.25), (3, 0.24)] if epochs else [(1, 0.24)])
    assert history["val/vrmse_network"] == [(1, 0.25)] and history["test/vrmse"] == [(1, 0.2)]
    assert history["val/best_epoch"] == ([(0, 0.0), (1, 1.0)] if epochs else [(3, 1.0)])
    assert "test/T2/vrmse" not in history and "best_epoch" not in history  # a table of the run; the console's
    table = client.load_table(run.info.experiment_id, "test_trajectories.json", [run.info.run_id])
    assert list(table["trajectory"]) == [2] and table["vrmse"].tolist() == [0.21]
    [(time_step, duration)] = history["time/run_s"]
    assert time_step == 0 and duration >= 5.0
    if not epochs:  # the compared ones first (ui.COMPARED: MLflow's compare page plots the first the runs share)
        # (the two written after them go out as separate asynchronous writes: their order is the writer's)
        keys = list(run.data.metrics)
        assert keys[:3] == ["val/vrmse_best", "test/vrmse", "val/vrmse_network"]
        assert set(keys[3:]) == {"val/best_epoch", "time/run_s"}


@pytest.mark.parametrize("part", [job, fit])
def test_the_job_logs_only_through_its_record(part):
    """Between a run's start and end the job calls no MLflow and no tracking helper: its record logs."""
    tree = ast.parse(Path(part.__file__).read_text())
    modules = {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    names = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import | ast.ImportFrom)
             for alias in node.names}
    assert "mlflow" not in names and not any(m == "mlflow" or m.startswith("mlflow.") for m in modules)
    assert "tracking.artifacts" not in modules and "tracking.logger" not in modules
    runs = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module == "tracking.runs"
            for alias in node.names}
    assert runs <= {"RunRecord", "RunResult", "open_run"} and "open_run" in runs
