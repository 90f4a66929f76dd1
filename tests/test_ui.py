"""What the MLflow UI opens on: the experiments' descriptions, the runs view on the numbers to compare, the links."""

from __future__ import annotations

import json

import pytest
from mlflow.tracking import MlflowClient
from omegaconf import open_dict

from dvl_deeponet.config import runspec
from dvl_deeponet.tracking import ui
from dvl_deeponet.tracking.logger import flat_params
from dvl_deeponet.tracking.runs import logged_config
from dvl_deeponet.tracking.store import prepare_store


def test_a_new_training_experiment_holds_its_description_and_the_runs_view(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    experiment = MlflowClient(uri).get_experiment(prepare_store(uri, "dvl-deeponet", ui.training_tags()))
    assert "val/vrmse_best" in experiment.tags[ui.NOTE_TAG]
    view = json.loads(experiment.tags[ui.VIEW_TAG])  # MLflow's shared view: search facets and the table's state
    assert view["orderByKey"] == "metrics.`val/vrmse_best`" and view["orderByAsc"] is True
    # what each run is beside its scores: several splits or estimators in one table
    assert view["selectedColumns"][:5] == ["params.`Estimator`", "params.`Scenario`", "params.`Split`",
                                           "metrics.`val/vrmse_best`", "metrics.`test/vrmse`"]
    assert view["columnOrder"][:4] == ["attributes.`Run Name`", "attributes.`Created`", "params.`Estimator`",
                                       "params.`Scenario`"]
    assert experiment.tags["mlflow.experimentKind"] == "custom_model_development"


def test_an_older_experiment_gets_what_it_lacks_and_keeps_an_edited_description(tmp_path):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    client = MlflowClient(uri)
    experiment_id = client.create_experiment("dvl-deeponet")
    client.set_experiment_tag(experiment_id, ui.NOTE_TAG, "my notes")
    assert prepare_store(uri, "dvl-deeponet", ui.training_tags()) == experiment_id
    tags = client.get_experiment(experiment_id).tags
    assert tags[ui.NOTE_TAG] == "my notes" and ui.VIEW_TAG in tags


def test_the_links_point_at_the_server_or_at_where_mlflow_ui_serves(tmp_path):
    local = f"sqlite:///{tmp_path}/mlflow.db"
    # ... in MLflow's model-training mode (its menus: runs, models, the registry), not its GenAI one
    assert ui.runs_view_url(local, "7") == (f"http://127.0.0.1:5000/#/experiments/7/runs?viewStateShareKey="
                                            f"{ui.VIEW_KEY}&workflowType=machine_learning")
    assert ui.run_url("http://host:5001/", "7", "abc") == ("http://host:5001/#/experiments/7/runs/abc"
                                                           "?workflowType=machine_learning")
    assert ui.ui_hint("http://host:5001", "7") == f"Open the runs table: {ui.runs_view_url('http://host:5001', '7')}"
    hint = ui.ui_hint(local, "7")
    assert f"mlflow ui --backend-store-uri {local} --workers 1" in hint
    assert "MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false" in hint


@pytest.mark.parametrize(("first", "second", "opens_on"), [
    (["seed=0"], ["seed=1"], "Seed"),  # the README's pair: not callbacks/seed_each_epoch/seed nor the run name
    (["data.window=2"], ["data.window=4"], "Window"),
    (["model=ls"], ["model=kf"], "Estimator"),
    (["trainer.max_epochs=10"], ["trainer.max_epochs=20"], "Max_epochs"),
])
def test_compared_runs_open_on_what_their_names_differ_in(compose_cfg, first, second, opens_on):
    """MLflow's compare page plots the first three params, by name, that the compared runs differ in."""
    def params(overrides):
        cfg = compose_cfg(*overrides)
        with open_dict(cfg):
            del cfg.hydra
        return {k: str(v) for k, v in flat_params(ui.compare_params(cfg, runspec.name_parts(cfg, overrides))
                                                  | logged_config(cfg)).items()}

    one, other = params(first), params(second)
    differ = sorted(k for k in one.keys() | other.keys() if one.get(k) != other.get(k))
    assert differ[0] == opens_on, differ
    assert "seeds" not in one  # a single run is not one of several


def test_a_run_s_model_is_named_as_mlflow_accepts():
    assert ui.model_name("III-deeponet-S2-W2-s0") == "III-deeponet-S2-W2-s0"
    assert ui.model_name("I-deeponet-S1-W2-s0-lr=0.001-uri=a/b:c") == "I-deeponet-S1-W2-s0-lr=0_001-uri=a_b_c"
