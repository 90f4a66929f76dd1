"""The run spec: a model config's metadata (display, order, tags) is all the report needs to name, group and order
an estimator's rows; runs logged before the tags still report under their model's name, after the ranked rows."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from hydra import compose, initialize_config_dir

from dvl_deeponet.config import runspec
from dvl_deeponet.report.aggregate import aggregate
from dvl_deeponet.report.specs import estimator_keys, merged, trained
from dvl_deeponet.report.studies.beyond import beyond_label
from dvl_deeponet.report.writers import tidy
from dvl_deeponet.tracking.versions import upgraded_runs

CONF = str(Path(__file__).resolve().parents[1] / "conf")
# A toy estimator as a new model config would declare it: its name, display, ranks and a tag of its own.
TOY = ["model=cnn", "model.name=toy", "model.display=Toy estimator", "+model.order.beyond=0.5",
       "model.order.paper=0.5", "+model.tags.flavour=sweet"]


def config(*overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base=None):
        return compose("config", overrides=list(overrides))


def run_row(cfg, vrmse: float) -> dict:
    """One run as mlflow.search_runs returns it: its tags (runspec.tags) and a test metric."""
    tags = runspec.tags(cfg, trained=runspec.learnable(cfg))
    return {"run_id": f"{cfg.model.name}-{vrmse}", **{f"tags.{k}": v for k, v in tags.items()},
            "metrics.test/vrmse": vrmse}


@pytest.fixture(scope="module")
def runs() -> pd.DataFrame:
    cfgs = [(config("model=ls"), 0.2), (config("model=kf"), 0.15), (config("model=deeponet", "variant=I"), 0.1),
            (config(*TOY), 0.12), (config(*TOY[:-1], "+model.tags.flavour=sour"), 0.13)]
    return pd.DataFrame([run_row(cfg, v) for cfg, v in cfgs])


def test_the_tags_carry_the_model_configs_metadata():
    tags = runspec.tags(config(*TOY), trained=True)
    assert tags["display"] == "Toy estimator" and tags["order/paper"] == "0.5" and tags["order/beyond"] == "0.5"
    assert tags["estimator_keys"] == "flavour,attitude,safeguard,protocol" and tags["trained"] == "True"
    deeponet = runspec.tags(config("model=deeponet", "variant=III"), trained=True)
    assert deeponet["display"] == "DVL-DeepONet-III" and "order/paper" in deeponet
    assert runspec.tags(config("model=elc", "elc.assumption=last_velocity"), False)["display"] == "ELC (last velocity)"
    assert not runspec.learnable(config("model=ls")) and runspec.learnable(config("model=cnn"))


def test_a_new_model_config_is_named_grouped_and_ordered_without_a_code_edit(runs):
    table = aggregate(runs, ["vrmse"])
    # Paper order: LS (0), the toy (0.5), KF (1), DVL-DeepONet (9); its own tag tells its two runs apart.
    assert list(table["estimator"]) == ["Classical LS", "Toy estimator flavour=sour", "Toy estimator flavour=sweet",
                                        "Kalman filter", "DVL-DeepONet-I"]
    keys = estimator_keys(runs)
    assert keys == ["model", "variant", "split", "window", "flavour"]  # attitude, safeguard: no run has them
    assert list(tidy(table, keys).columns[:6]) == ["split", "estimator", "model", "variant", "window", "flavour"]
    assert "display" not in tidy(table, keys)
    assert beyond_label(table.iloc[1], table, keys) == "Toy estimator flavour=sour"
    assert list(trained(runs)) == [False, False, True, True, True]


def test_runs_logged_before_the_tags_fall_back_to_the_model_name_and_the_end():
    old = pd.DataFrame([{"tags.model": m, "tags.variant": "I", "tags.split": "S1", "tags.window": "2",
                         "metrics.test/vrmse": 0.1, **extra} for m, extra in
                        [("mystery", {}), ("ls", {}), ("deeponet", {"metrics.train/loss": 0.5})]])
    old = upgraded_runs(old.assign(**{"metrics.val/vrmse_best": 0.1}), client=None)  # as the report reads them
    table = aggregate(old, ["vrmse"])
    assert list(table["estimator"]) == ["Classical LS", "deeponet", "mystery"]  # LS from conf/model/ls.yaml
    assert list(trained(old)) == [False, False, True]  # the one that trained logged a training loss


def test_the_estimator_keys_keep_every_runs_order():
    lists = [["attitude", "safeguard"], ["pretrained", "frozen", "attitude", "safeguard"], ["clip", "attitude",
             "safeguard"]]
    assert merged(lists) == ["pretrained", "frozen", "clip", "attitude", "safeguard"]
