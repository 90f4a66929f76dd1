"""End to end: short runs through the real Hydra entry point into a temporary MLflow store."""

from __future__ import annotations

import re
import time

import mlflow
import pandas as pd
import pytest
import torch
from helpers import only_run
from mlflow.tracking import MlflowClient

from dvl_deeponet.data.inputs import INPUTS_KEY
from dvl_deeponet.scoring.predictions import PRED, TRUE
from dvl_deeponet.tracking import sweep as tracking


def test_deeponet_run_logs_everything(run_cli):
    code, uri = run_cli("variant=III", "split=S2")
    assert code == 0
    client, run = MlflowClient(uri), only_run(uri)
    assert run.info.status == "FINISHED"
    assert run.info.run_name == "III-deeponet-S2-W2-s0-max_epochs=2-drift_draws=1"  # what differs from the defaults
    tags = run.data.tags
    assert (tags["variant"], tags["model"], tags["split"], tags["window"], tags["seed"]) == ("III", "deeponet", "S2",
                                                                                            "2", "0")
    assert tags["study"] == "single" and tags["mlflow.source.git.commit"]
    assert tags["mlflow.note.content"].startswith("deeponet in scenario III on split S2: train T[")
    params = run.data.params
    assert params["data/window"] == "2" and params["split/test"] == "[2, 3]" and params["model/optimizer/lr"] == "0.001"
    # MLflow's compare page plots the first three params that differ, by name, against the first metric the runs
    # share, in the order first written: what the run's name says (capitalized: before every config key), against
    # its kept validation score.
    named = {k: v for k, v in params.items() if k[0].isupper()}
    assert named == {"Estimator": "deeponet", "Scenario": "III", "Split": "S2", "Window": "2", "Seed": "0",
                     "Max_epochs": "2", "Drift_draws": "1"}
    assert sorted(params)[:len(named)] == sorted(named)
    metrics = run.data.metrics
    assert list(metrics)[:2] == ["val/vrmse_best", "val/best_epoch"]
    for key in ("test/vrmse", "test/vmae", "test/rmse_x", "test/rmse_y", "test/rmse_z", "test/r2", "test/vaf"):
        assert key in metrics
    assert 0 < metrics["test/vrmse"] < 2.0
    # Each test trajectory's scores are one row of the run's table, not metric keys.
    assert not [k for k in metrics if re.match(r"test/T\d+/", k)]
    table = client.load_table(run.info.experiment_id, "test_trajectories.json", [run.info.run_id])
    assert list(table["trajectory"]) == [2, 3]
    assert {"vrmse", "vmae", "rmse_x", "r2", "vaf", "drift_final_m", "distance_m", "drift_pct"} <= set(table)
    frame = pd.read_csv(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, tracking_uri=uri,
                                                            artifact_path="test_predictions.csv"))
    for _, row in table.iterrows():  # the scores of the logged predictions
        rows = frame[frame["trajectory"] == row["trajectory"]]
        error = rows[PRED].to_numpy() - rows[TRUE].to_numpy()
        assert row["vrmse"] == pytest.approx(float(((error ** 2).sum(axis=1).mean()) ** 0.5), rel=1e-4)
    history = client.get_metric_history(run.info.run_id, "val/vrmse")
    assert [m.step for m in history] == [0, 1]  # the epoch is the step of every curve
    for key in ("train/loss", "val/best_epoch"):
        assert [m.step for m in client.get_metric_history(run.info.run_id, key)] == [0, 1]
    # The kept estimator's scores are logged once more at the step after the last epoch (with its logged model).
    kept = client.get_metric_history(run.info.run_id, "val/vrmse_best")
    assert [m.step for m in kept] == [0, 1, 2] and kept[-1].value == min(m.value for m in kept)
    # The runs table shows the kept checkpoint's score and epoch, not the last epoch's.
    best_epoch = min(range(2), key=lambda e: history[e].value)
    assert metrics["val/vrmse_best"] == pytest.approx(history[best_epoch].value)
    assert metrics["val/best_epoch"] == best_epoch
    inputs = {d.dataset.name: {t.key: t.value for t in d.tags} for d in run.inputs.dataset_inputs}
    assert inputs == {"A-KIT-original-S2-train": {"mlflow.data.context": "training",
                                                  "trajectories": "4,5,6,7,8,9,10,11,12"},
                      "A-KIT-original-S2-val": {"mlflow.data.context": "validation", "trajectories": "1,13"},
                      "A-KIT-original-S2-test": {"mlflow.data.context": "test", "trajectories": "2,3"}}
    for key in ("train/loss", "train/loss_vel", "train/loss_ls", "val/loss"):
        assert len(client.get_metric_history(run.info.run_id, key)) == 2
    # An epoch's validation and training metrics are one write to the store (tracking.RunLogger): one timestamp.
    for epoch in (0, 1):
        assert len({m.timestamp for key in ("train/loss", "train/loss_ls", "val/loss", "val/vrmse", "val/best_epoch")
                    for m in client.get_metric_history(run.info.run_id, key) if m.step == epoch}) == 1
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "test_predictions.csv", "figures", "checkpoints"} <= artifacts
    assert {a.path for a in client.list_artifacts(run.info.run_id, "figures")} == {"figures/vae_T2.png",
                                                                                   "figures/vae_T3.png"}
    [ckpt] = client.list_artifacts(run.info.run_id, "checkpoints")
    assert ckpt.path.endswith(".ckpt")
    state = torch.load(mlflow.artifacts.download_artifacts(run_id=run.info.run_id, artifact_path=ckpt.path,
                                                           tracking_uri=uri), weights_only=False)
    normalizer = state[INPUTS_KEY]["normalizer"]  # the statistics travel with the weights
    assert len(normalizer["branch_mean"]) == 10 and normalizer["tau_std"] > 0
    frame = pd.read_csv(mlflow.artifacts.download_artifacts(run_id=run.info.run_id,
                                                            artifact_path="test_predictions.csv",
                                                            tracking_uri=uri))
    masks = ["mask_beam1", "mask_beam2", "mask_beam3", "mask_beam4"]  # 1/0: not the model input's beam1..4 (m/s)
    assert list(frame.columns) == ["trajectory", "t", "v_true_x", "v_true_y", "v_true_z", "v_pred_x", "v_pred_y",
                                   "v_pred_z", *masks]
    assert sorted(frame.trajectory.unique()) == [2, 3]
    assert len(frame) == 2 * (400 - 19)
    assert (frame[masks].sum(axis=1) < 4).sum() > 0  # variant III has outages


def test_least_squares_on_s1(run_cli, monkeypatch):
    # A single run's MLflow duration is its command's: what comes before the task counts too (Hydra builds its
    # callbacks first; in a fresh process they import MLflow and Lightning, ~7 s), here made 2 s slower.
    def slow_callback(self, *args, **kwargs):
        time.sleep(2.0)

    monkeypatch.setattr(tracking.SweepRun, "__init__", slow_callback, raising=False)
    called = time.time()
    code, uri = run_cli("model=ls")
    assert code == 0
    run = only_run(uri)
    assert run.data.tags["model"] == "ls"
    assert 0.11 < run.data.metrics["test/vrmse"] < 0.14
    assert run.info.start_time / 1000 - called < 1.0 and run.info.end_time - run.info.start_time > 2000


def test_vanilla_cnn_run(run_cli):
    code, uri = run_cli("model=cnn", "variant=II", epochs=1)
    assert code == 0
    run = only_run(uri)
    assert run.info.run_name == "II-cnn-S1-W2-s0-max_epochs=1-drift_draws=1" and run.info.status == "FINISHED"
    assert run.data.params["model/loss/lambda_ls"] == "0.0"
    assert "test/vrmse" in run.data.metrics


def test_negative_epochs_stop_with_one_line(run_cli, capsys):
    code, _ = run_cli(epochs=-1)
    assert code == 2
    assert capsys.readouterr().err.strip() == ("error: trainer.max_epochs=-1: expected a whole number of epochs >= 0 "
                                               "(0 scores the estimator as built, e.g. released weights, "
                                               "without training)")
