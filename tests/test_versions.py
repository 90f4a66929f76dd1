"""Runs logged by earlier releases, upgraded in one place (tracking.versions): their configs, checkpoints and report
rows gain what this release logs, a run of this release passes unchanged, and a store written by the previous
release (built at test time from its commit) still loads, predicts and reports; only its MLflow models, which hold
the bytecode Python wrote beside their code file, are refused by the checked loader, saying what serves instead."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import SimpleNamespace

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import call_main
from helpers import assert_reloads_its_test_predictions, runs_in
from omegaconf import open_dict

from dvl_deeponet.data.inputs import INPUTS_KEY
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.inference.loading import TrainedEstimator, resolved
from dvl_deeponet.mlflow_model import download_model, load_model
from dvl_deeponet.scoring.predictions import PRED
from dvl_deeponet.tracking.versions import (
    DATA_KEYS,
    SCHEMA_TAG,
    SCHEMA_VERSION,
    upgraded_checkpoint,
    upgraded_config,
    upgraded_runs,
)

REPO = Path(__file__).resolve().parents[1]
# The release before tracking.versions (main when it was written): its runs carry no schema tag.
PREVIOUS = "27c5ef7310c3f49ef37da32bd81e2e0153f9423c"


def run_config(compose_cfg, *overrides: str):
    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return resolved(cfg)


def test_a_config_of_this_release_passes_unchanged(compose_cfg):
    for overrides in [("variant=I",), ("variant=III", "data.attitude.source=ins", "data.checks.ranges.acc=30")]:
        cfg = run_config(compose_cfg, *overrides)
        assert upgraded_config(cfg) == cfg


def test_an_earlier_config_gains_the_yamls_data_keys_and_the_runs_name(compose_cfg):
    cfg = run_config(compose_cfg, "variant=III", "data.outage.every=3", "logger.mlflow.run_name=old-run")
    old = cfg.copy()
    with open_dict(old):
        for key in ("clock", "imu_interval", "outage"):
            del old.data[key]
        del old.data.attitude.sync, old.data.checks.gravity  # keys added to a group later
        old.logger.run_name = old.logger.mlflow.pop("run_name")  # before the loggers became a config group
    upgraded = upgraded_config(old)
    assert upgraded.logger.mlflow.run_name == "old-run"
    assert upgraded.data.outage.every == 2  # a config without data.outage trained with the YAML's
    with open_dict(upgraded):
        upgraded.data.outage.every = 3
        del upgraded.logger.run_name
    assert upgraded == cfg
    assert set(DATA_KEYS) <= set(cfg.data)


def test_an_earlier_checkpoint_keeps_its_inputs_under_the_data_modules_name():
    inputs = {"normalizer": {"mean": [0.0]}}
    assert upgraded_checkpoint({"AkitDataModule": inputs, "state_dict": {}}) == {INPUTS_KEY: inputs, "state_dict": {}}
    current = {INPUTS_KEY: inputs, "AkitDataModule": {"stale": 1}}
    assert upgraded_checkpoint(current) is current


def test_report_rows_without_the_schema_tag_gain_what_this_release_logs():
    history = {"old-trained": [0.3, 0.2, 0.25]}  # the val/vrmse each epoch of a run logged before val/vrmse_best
    client = SimpleNamespace(get_metric_history=lambda run_id, key: [SimpleNamespace(value=v) for v in
                                                                        history.get(run_id, [])])
    runs = pd.DataFrame([
        {"run_id": "old-trained", "metrics.train/loss": 0.5},
        {"run_id": "old-ls", "metrics.val/vrmse_best": 0.4},
        {"run_id": "new", f"tags.{SCHEMA_TAG}": SCHEMA_VERSION, "tags.trained": "True", "metrics.val/vrmse_best": 0.1,
         "tags.estimator_keys": "flavour,attitude,safeguard,protocol", "metrics.test/nav/vrmse": 0.1},
    ])
    up = upgraded_runs(runs, client).set_index("run_id")
    assert list(up["metrics.val/vrmse_best"]) == [0.2, 0.4, 0.1]
    assert list(up["tags.trained"]) == ["True", "False", "True"]
    assert list(up["tags.estimator_keys"]) == ["attitude,safeguard,protocol"] * 2 + [
        "flavour,attitude,safeguard,protocol"]
    assert np.isnan(up.loc["old-ls", "metrics.val/nav/drift_ratio"])  # logged before the drift score
    assert up.loc["new", "metrics.test/nav/vrmse"] == 0.1
    new = upgraded_runs(runs.iloc[2:], client=None)  # a run of this release alone: no history read, no client
    assert new["metrics.val/vrmse_best"].tolist() == [0.1] and new["tags.trained"].tolist() == ["True"]


# ---------------------------------------------------------------- a store of the previous release


def run(cmd: list, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run cmd without PYTHONPATH (nothing of this checkout may leak in) and with Python's default of writing
    bytecode, as on a user's machine; fail with its output unless it exits 0."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONDONTWRITEBYTECODE")}
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def previous_release(tmp_path_factory) -> Path:
    """A venv holding the previous release's wheel, built from its commit in this repository's history (git
    archive); torch & co come from this venv's site-packages through a .pth."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the previous release is built from this repository's history")
    root = tmp_path_factory.mktemp("previous")
    known = subprocess.run(["git", "-C", REPO, "cat-file", "-e", f"{PREVIOUS}^{{commit}}"], capture_output=True)
    assert known.returncode == 0, f"commit {PREVIOUS} (the previous release) is not in this clone's history"
    src = root / "src"
    src.mkdir()
    archive = subprocess.run(["git", "-C", REPO, "archive", "--format=tar", PREVIOUS, "pyproject.toml", "README.md",
                              "dvl_deeponet", "conf"], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", src], input=archive, check=True)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", root / "dist", src],
        cwd=src)
    venv = root / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=root)
    python = venv / "bin" / "python"
    run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q",
         next((root / "dist").glob("dvl_deeponet-*.whl"))], cwd=root)
    site = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=root).stdout.strip())
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    shutil.rmtree(src)
    found = run([python, "-c", "import dvl_deeponet.tracking as t; print(t.__file__)"], cwd=root).stdout.strip()
    assert Path(found) == site / "dvl_deeponet" / "tracking.py", found  # the release's own, flat layout
    return venv


@pytest.fixture(scope="module")
def previous_store(previous_release, akit_root, tmp_path_factory) -> dict:
    """A store the previous release wrote: least squares and a one-epoch DVL-DeepONet-I on S1 (study=beyond)."""
    tmp = tmp_path_factory.mktemp("previous-store")
    uri = f"sqlite:///{tmp}/mlflow.db"
    run([previous_release / "bin" / "python", "-m", "dvl_deeponet.run", "-m", "model=ls,deeponet", "variant=I",
         "split=S1", "study=beyond", "trainer.max_epochs=1", "hydra/launcher=basic", f"data.root={akit_root}",
         f"data.cache_dir={tmp}/cache", f"logger.mlflow.tracking_uri={uri}", f"hydra.sweep.dir={tmp}/multirun",
         "trainer.enable_progress_bar=false"], cwd=tmp)
    runs = {r.data.tags["model"]: r for r in runs_in(uri, jobs_only=True)}
    assert set(runs) == {"ls", "deeponet"} and all(r.info.status == "FINISHED" for r in runs.values())
    assert not any(SCHEMA_TAG in r.data.tags for r in runs.values())  # written before the tag
    for model, logged in runs.items():  # that release left the bytecode of the model's code file in the model
        folder = download_model(f"runs:/{logged.info.run_id}/model", uri, tmp / "models" / model)
        assert list(folder.glob("__pycache__/velocity_model.cpython-*.pyc")), model
    return {"uri": uri, "tmp": tmp, "runs": runs}


@pytest.mark.slow
@pytest.mark.data
def test_a_previous_release_run_loads_and_predicts(previous_store, akit_root, tmp_path):
    uri = previous_store["uri"]
    for model, logged in previous_store["runs"].items():
        run_id = logged.info.run_id
        trained = TrainedEstimator.from_run(run_id, uri)
        traj = assert_reloads_its_test_predictions(trained, run_id, uri, akit_root)
        # Its MLflow model holds bytecode Python wrote (see previous_store): refused, one line saying what serves.
        with pytest.raises(ConfigError, match=r"other files \['__pycache__/velocity_model\.cpython-\d+\.pyc'\]\); "
                           r"refusing to load it; an earlier release left that bytecode .*\(predict run_id=<id>"):
            load_model(f"runs:/{run_id}/model", uri)
        table = trained.model_input(traj)  # the run's files serve the model-input table as the model would
        assert np.array_equal(trained.predict_table(table)[PRED].to_numpy(),
                              trained.predict_trajectory(traj)[PRED].to_numpy()), model
    mlflow.set_tracking_uri(None)


@pytest.mark.slow
@pytest.mark.data
def test_a_previous_release_store_reports(previous_store, akit_root, tmp_path):
    from dvl_deeponet.report import main

    out = tmp_path / "report"
    assert call_main(["dvl_deeponet.report", f"tracking_uri={previous_store['uri']}", "study=beyond",
                      f"out_dir={out}", f"data_root={akit_root}", f"cache_dir={previous_store['tmp']}/cache"],
                     main) == 0
    rows = pd.read_csv(out / "beyond" / "table.csv").set_index("estimator")
    for logged in previous_store["runs"].values():
        name = logged.data.tags["display"]
        assert rows.loc[name, "vrmse_mean"] == pytest.approx(logged.data.metrics["test/vrmse"], rel=1e-12), name
    mlflow.set_tracking_uri(None)


def test_the_runtime_defaults_are_the_yamls():
    """conf/data/akit.yaml is the one source of data.*'s defaults: the checks and outages are read from it, and the
    defaults a library caller gets without a config (the data module's arguments, the noise model, the attitude) are
    its values."""
    import inspect

    from dvl_deeponet.data.attitude import Attitude
    from dvl_deeponet.data.datamodule import AkitDataModule
    from dvl_deeponet.data.layout import packaged_data
    from dvl_deeponet.physics import NoiseModel

    yaml = packaged_data()
    noise = {k: v for k, v in yaml["noise"].items() if k in ("scale", "bias", "sigma")}
    assert NoiseModel() == NoiseModel(**noise) and Attitude() == Attitude(**yaml["attitude"])
    plain = {k: v for k, v in yaml.items() if not isinstance(v, dict | list) and not str(v).startswith("${")}
    signature = inspect.signature(AkitDataModule).parameters
    given = {k: signature[k].default for k in plain if k in signature}
    assert len(given) >= 10 and given == {k: plain[k] for k in given}
