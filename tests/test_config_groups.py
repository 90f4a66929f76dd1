"""Module, callbacks and loggers come from config groups: a user adds early stopping or a second logger on the
command line, and a run without its MLflow record or its kept checkpoint stops before any data is read."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from conftest import call_main
from helpers import assert_clean_failure, only_run
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient

from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.training.build import build_callbacks, build_loggers
from dvl_deeponet.training.callbacks import SeedEachEpoch
from dvl_deeponet.training.checkpoints import BestCheckpoint, LastCheckpoint


def test_default_groups_build_the_paper_run(compose_cfg):
    cfg = compose_cfg("ckpt_path=/runs/x/checkpoints/last.ckpt")  # a bare compose has no output folder
    callbacks = build_callbacks(cfg)
    assert callbacks["best"].dirpath == callbacks["last"].dirpath == "/runs/x/checkpoints"  # beside the resumed
    assert list(callbacks) == ["best", "last", "seed_each_epoch"]  # last after best: it holds the best so far
    assert isinstance(callbacks["best"], BestCheckpoint) and callbacks["best"].monitor == "val/vrmse"
    assert isinstance(callbacks["last"], LastCheckpoint) and callbacks["last"].every_n_epochs == 10
    assert callbacks["last"].path == Path("/runs/x/checkpoints/last.ckpt")  # what a stopped run advises
    assert isinstance(callbacks["seed_each_epoch"], SeedEachEpoch)
    assert build_loggers(cfg) == []  # the MLflow run is opened by tracking.open_run, not here
    module = instantiate(cfg.module, estimator=LeastSquares(), _convert_="all")
    assert (module.lambda_vel, module.lambda_ls) == (1.0, 0.1)  # eq. 34 with model.loss of conf/model/deeponet
    tuned = instantiate(compose_cfg("model.loss.lambda_ls=0.3", "model.optimizer.lr=0.01").module,
                        estimator=LeastSquares(), _convert_="all")
    assert tuned.lambda_ls == 0.3
    assert tuned.optimizer_factory.keywords["lr"] == 0.01  # the model's optimizer (a partial) reaches the module


def test_early_stopping_from_the_command_line(run_cli):
    # A threshold every epoch meets: early stopping ends the training after its first validation.
    code, uri = run_cli("callbacks=early_stopping", "+callbacks.early_stopping.stopping_threshold=10", epochs=5)
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED"
    assert run.data.params["callbacks/early_stopping/_target_"] == "lightning.pytorch.callbacks.EarlyStopping"
    assert "callbacks=early_stopping" in run.info.run_name  # it changes the result: the name says so
    assert len(MlflowClient(uri).get_metric_history(run.info.run_id, "val/vrmse")) == 1  # 1 of 5 epochs


def test_second_logger_beside_mlflow(run_cli, tmp_path):
    code, uri = run_cli("logger=[mlflow,csv]")
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED" and "logger" not in run.info.run_name  # a logger changes no result
    logged = pd.read_csv(tmp_path / "outputs" / "csv" / "metrics.csv")
    history = MlflowClient(uri).get_metric_history(run.info.run_id, "val/vrmse")
    # The same epochs and values in both loggers (the CSV holds one row per logging call: keep those with it).
    assert logged["val/vrmse"].dropna().tolist() == pytest.approx([m.value for m in history])


def test_a_run_without_its_mlflow_record_stops(akit_root, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"hydra.run.dir={tmp_path}/out", "logger=csv"])
    assert_clean_failure(code, f"sqlite:///{tmp_path}/mlflow.db", capsys,
                         "logger: the MLflow logger (logger.mlflow) is every run's record")


@pytest.mark.parametrize(("override", "message"), [
    ("~callbacks.best", "callbacks: callbacks.best (the checkpoint of the lowest val/vrmse) is the one a run keeps"),
    ("+callbacks.mine.patience=3", "callbacks.mine: expected a config with a _target_"),
])
def test_a_run_without_its_kept_checkpoint_stops(run_cli, capsys, override, message):
    code, uri = run_cli(override)
    assert_clean_failure(code, uri, capsys, message)
