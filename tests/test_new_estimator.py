"""A new estimator is two files: models/<name>.py and conf/model/<name>.yaml. A toy one, written by this test into
a module of dvl_deeponet.models and a config folder of its own (hydra.searchpath), goes through training, loading
and predicting, the MLflow model, the export and the report, with no other edit to the framework."""

from __future__ import annotations

import importlib.util
import sys
import textwrap

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main
from helpers import assert_reloads_its_test_predictions, only_run

import dvl_deeponet.models
from dvl_deeponet.inference.export import export
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.mlflow_model import load_model
from dvl_deeponet.scoring.predictions import PRED

MODULE = "dvl_deeponet.models.toy"
# models/toy.py: v_hat = a linear map of the flattened normalized window (eq. 15's rows B_k), nothing else.
SOURCE = '''
"""A toy estimator: v_hat = A vec(B_k) + b."""

import torch
from torch import nn

from .base import Estimator


class Toy(Estimator):
    """A linear map of the whole branch window."""

    name = "toy"
    inputs = frozenset({"branch"})

    def __init__(self, in_channels: int, window: int):
        super().__init__()
        self.linear = nn.Linear(in_channels * window, 3)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.linear(batch["branch"].flatten(1))
'''
# conf/model/toy.yaml: what the run, its tags and the report read of it.
CONFIG = '''
name: toy
display: Toy linear map
order: {paper: 0.5, beyond: 0.5}
estimator:
  _target_: dvl_deeponet.models.toy.Toy
  in_channels: ${variant.branch_dim}
  window: ${data.window}
loss:
  lambda_vel: 1.0
  lambda_ls: 0.1
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
'''


@pytest.fixture
def toy(tmp_path, monkeypatch):
    """models/toy.py importable as dvl_deeponet.models.toy, and a config folder holding model/toy.yaml."""
    source = tmp_path / "toy.py"
    source.write_text(SOURCE)
    spec = importlib.util.spec_from_file_location(MODULE, source)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, MODULE, module)
    spec.loader.exec_module(module)
    monkeypatch.setattr(dvl_deeponet.models, "toy", module, raising=False)
    (tmp_path / "conf" / "model").mkdir(parents=True)
    (tmp_path / "conf" / "model" / "toy.yaml").write_text(textwrap.dedent(CONFIG))
    return tmp_path / "conf"


def test_a_new_estimator_is_two_files(toy, run_cli, akit_root, tmp_path):
    code, uri = run_cli("model=toy", f"hydra.searchpath=[file://{toy}]", "study=beyond",
                        epochs=1)
    assert code == 0
    run = only_run(uri)
    assert run.info.status == "FINISHED" and run.data.tags["display"] == "Toy linear map"
    run_id = run.info.run_id

    trained = TrainedEstimator.from_run(run_id, uri)  # loading and predicting: its own test predictions again
    traj = assert_reloads_its_test_predictions(trained, run_id, uri, akit_root)
    expected = trained.predict_trajectory(traj)[PRED].to_numpy()

    model = load_model(f"runs:/{run_id}/model", uri)  # the MLflow model on its input table
    table = model.predict(trained.model_input(traj))
    assert np.array_equal(table[PRED].to_numpy(), expected)

    files = export(trained, tmp_path / "export")  # TorchScript and ONNX, self-checked against the estimator
    assert all(path.is_file() for path in files.values())

    from dvl_deeponet.report import main  # the report names and ranks it from its config alone

    out = tmp_path / "report"
    assert call_main(["dvl_deeponet.report", f"tracking_uri={uri}", "study=beyond", f"out_dir={out}",
                      f"data_root={akit_root}", f"cache_dir={tmp_path}/cache"], main) == 0
    rows = pd.read_csv(out / "beyond" / "table.csv")
    assert "Toy linear map" in set(rows["estimator"])
    mlflow.set_tracking_uri(None)
