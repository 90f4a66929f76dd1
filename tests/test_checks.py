"""Config values stop before any data is read, a run's numbers are finite or it fails, and loading a run
instantiates nothing but this package's estimators."""

from __future__ import annotations

import math
from pathlib import Path

import mlflow
import pandas as pd
import pytest
import torch
import yaml
from conftest import copy_store, subset
from helpers import assert_clean_failure, only_run
from mlflow.tracking import MlflowClient

from dvl_deeponet.config.checks import check_metrics
from dvl_deeponet.errors import ConfigError, DivergedError
from dvl_deeponet.export import main as export_main
from dvl_deeponet.inference.loading import TrainedEstimator
from dvl_deeponet.predict import main as predict_main


@pytest.mark.parametrize(("override", "message"), [
    ("threads=0", "threads=0: expected a number of CPU threads >= 1"),
    ("flush_denormal=maybe", "flush_denormal=maybe: expected true or false"),  # 1, yes, on: true (OmegaConf's bool)
    ("seeds=0", "seeds=0: expected a number of seeds >= 1"),
    ("trainer.max_epochs=-1", "trainer.max_epochs=-1: expected a whole number of epochs >= 0"),
    ("trainer.max_epochs=2.5", "trainer.max_epochs=2.5: expected a whole number of epochs >= 0"),
    ("+trainer.gradient_clip_val=1", "trainer.gradient_clip_val=1: not supported, a training step here is a whole"),
    ("+trainer.accumulate_grad_batches=2", "trainer.accumulate_grad_batches=2: not supported"),
    ("model.optimizer.lr=-1", "model.optimizer (torch.optim.AdamW): Invalid learning rate: -1"),
    ("model.optimizer.lr=nan", "model.optimizer.lr=nan: expected a finite number"),
    ("model.optimizer.lr=inf", "model.optimizer.lr=inf: expected a finite number"),
    ("+model.optimizer.weight_decay=-0.5", "model.optimizer (torch.optim.AdamW): Invalid weight_decay value: -0.5"),
    ("model.loss.lambda_vel=nan", "model.loss.lambda_vel=nan: expected a finite weight >= 0"),
    ("model.loss.lambda_ls=-1", "model.loss.lambda_ls=-1: expected a finite weight >= 0"),
    ("logger.mlflow.tracking_uri=/nonexistent/dir/x.db", "logger.mlflow.tracking_uri=/nonexistent/dir/x.db: a path "
                                                         "is MLflow's retired file store; give a database file as sqlite:///"),
    ("logger.mlflow.tracking_uri=file:///tmp/store",
     "logger.mlflow.tracking_uri=file:///tmp/store: a path is MLflow's retired"),
    ("logger.mlflow.tracking_uri=sqlite:////proc/x.db",
     "logger.mlflow.tracking_uri=sqlite:////proc/x.db: cannot write in /proc"),
])
def test_bad_config_value_stops_before_any_data_is_read(run_cli, tmp_path, capsys, override, message):
    # data.root does not exist: had the data been read first, its error would be the one shown.
    code, uri = run_cli(override, f"data.root={tmp_path}/no-data")
    assert_clean_failure(code, uri, capsys, message)


@pytest.mark.parametrize("multirun", [False, True], ids=["run", "multirun"])
def test_sqlite_store_under_a_missing_folder_is_not_created(run_cli, tmp_path, capsys, multirun):
    code, _ = run_cli(*(["-m", "seed=0,1"] if multirun else []), f"logger.mlflow.tracking_uri=sqlite:///{tmp_path}/typo/mlflow.db")
    err = capsys.readouterr().err
    assert code != 0 and f"the folder {tmp_path}/typo does not exist (create it first)" in err
    assert code == 2 or multirun  # a multirun's callback error is Hydra's to report (exit 1)
    assert not (tmp_path / "typo").exists()


@pytest.mark.parametrize("damage", ["truncated", "text", "weights_only", "empty"])
def test_resume_from_a_damaged_checkpoint_is_one_line(store, run_cli, tmp_path, capsys, damage):
    good = store[2] / "I" / "checkpoints" / "last.ckpt"
    bad = tmp_path / f"{damage}.ckpt"
    if damage == "truncated":
        bad.write_bytes(good.read_bytes()[:2000])
    elif damage == "text":
        bad.write_text("epoch: 3\n")
    elif damage == "empty":
        bad.write_bytes(b"")
    else:  # a checkpoint of weights alone cannot resume a training
        torch.save({"state_dict": torch.load(good, weights_only=True)["state_dict"]}, bad)
    code, _ = run_cli(f"ckpt_path={bad}", f"data.root={tmp_path}/no-data", epochs=2)
    err = capsys.readouterr().err
    expected = "not a resumable training checkpoint" if damage == "weights_only" else \
        "cannot read it as a Lightning checkpoint"
    assert code == 2 and f"error: ckpt_path={bad}: {expected}" in err and "Traceback" not in err


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_a_non_finite_metric_fails_the_run(value):
    with pytest.raises(DivergedError, match=r"test/T4/r2=.*at epoch 7: not a finite number"):
        check_metrics({"test/vrmse": 0.1, "test/T4/r2": value}, step=7)


def test_an_absurd_velocity_error_fails_the_run():
    with pytest.raises(DivergedError, match="test/vrmse=6.4e\\+25 m/s: not a plausible velocity error"):
        check_metrics({"test/vrmse": 6.4e25})
    check_metrics({"test/vrmse": 0.12, "test/r2": -40.0, "test/vaf": -300.0, "val/vrmse_best": 0.1})  # plausible


def test_diverged_training_fails_loudly_never_finished(run_cli, capsys):
    code, uri = run_cli("model.optimizer.lr=1e12", epochs=2)
    err = capsys.readouterr().err
    assert code == 2 and "not a finite number (diverged training? try a smaller model.optimizer.lr)" in err
    run = only_run(uri)
    assert run.info.status == "FAILED"
    assert all(math.isfinite(v) for v in run.data.metrics.values())


# ---------------------------------------------------------------- loading a run: only what it may load


@pytest.fixture(scope="module")
def store(canonical_store, tmp_path_factory):
    """DeepONet-I in a copy of the canonical store: the forged runs go into the copy."""
    return copy_store(subset(canonical_store, ["I"]), tmp_path_factory.mktemp("checks"))


def forged_run(store, status: str = "FINISHED", config=None, checkpoint: bytes | None = None) -> str:
    """A run holding the real run's artifacts, its config changed by `config(dict)` or its checkpoint replaced."""
    uri, runs, tmp = store
    client = MlflowClient(uri)
    real = client.get_run(runs["I"])
    folder = Path(mlflow.artifacts.download_artifacts(run_id=runs["I"], tracking_uri=uri,
                                                      dst_path=str(tmp / f"copy-{len(list(tmp.iterdir()))}")))
    if config is not None:
        cfg = yaml.safe_load((folder / "config.yaml").read_text())
        config(cfg)
        (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    if checkpoint is not None:
        [path] = (folder / "checkpoints").glob("*.ckpt")
        path.write_bytes(checkpoint(path.read_bytes()))
    run = client.create_run(real.info.experiment_id)
    for name in ("config.yaml", "checkpoints"):
        if (folder / name).is_dir():
            client.log_artifacts(run.info.run_id, str(folder / name), name)
        else:
            client.log_artifact(run.info.run_id, str(folder / name))
    client.set_terminated(run.info.run_id, status)
    return run.info.run_id


def test_loading_a_run_refuses_a_foreign_target(store, tmp_path, capsys):
    victim = tmp_path / "written-by-the-config"

    def evil(cfg):
        cfg["model"]["estimator"] = {"_target_": "shutil.copyfile", "src": __file__, "dst": str(victim)}

    run_id = forged_run(store, config=evil)
    with pytest.raises(ConfigError, match=f"run_id={run_id}: model.estimator._target_=shutil.copyfile is not an "
                                          "estimator, physics part or optimizer of dvl_deeponet"):
        TrainedEstimator.from_run(run_id, store[0])
    assert export_main([f"run_id={run_id}", f"tracking_uri={store[0]}", f"out={tmp_path}/x"]) == 2
    assert "refusing to instantiate it" in capsys.readouterr().err
    assert not victim.exists()


@pytest.mark.parametrize("status", ["FAILED", "KILLED", "RUNNING"])
def test_predict_on_an_unfinished_run_says_so(store, akit_root, tmp_path, capsys, status):
    run_id = forged_run(store, status=status)
    code = predict_main([f"run_id={run_id}", f"tracking_uri={store[0]}", f"input={akit_root}",
                         f"output={tmp_path}/p.csv"])
    err = capsys.readouterr().err
    assert code == 2 and f"error: run_id={run_id}: the run is {status}, not FINISHED" in err
    assert not (tmp_path / "p.csv").exists()


def test_a_truncated_logged_checkpoint_is_named_by_its_run(store):
    run_id = forged_run(store, checkpoint=lambda data: data[: len(data) // 3])
    with pytest.raises(ConfigError, match=f"ckpt=runs:/{run_id}/checkpoints/best-epoch=0.ckpt: cannot read it"):
        TrainedEstimator.from_run(run_id, store[0])


def test_export_into_an_unwritable_folder_is_one_line(store, capsys):
    uri, runs, _ = store
    assert export_main([f"run_id={runs['I']}", f"tracking_uri={uri}", "out=/proc/exported"]) == 2
    err = capsys.readouterr().err
    assert "error: out=/proc/exported: cannot write in /proc/exported" in err and "Traceback" not in err


@pytest.mark.parametrize(("column", "value"), [("acc_x", float("nan")), ("gyro_z", float("inf")),
                                               ("beam2", -float("inf"))])
def test_model_input_with_a_non_finite_value_is_refused(store, akit_root, parse_cache, column, value):
    from dvl_deeponet.data.akit import load_trajectory

    uri, runs, _ = store
    trained = TrainedEstimator.from_run(runs["I"], uri)
    table = trained.model_input(load_trajectory(akit_root, 4, parse_cache))
    table.loc[30, column] = value
    with pytest.raises(ConfigError, match=f"model input: row 30, column {column}: .* is not a finite number"):
        trained.predict_table(table)
    table.loc[30, column] = pd.NA if column.startswith("beam") else 0.0
    if column.startswith("beam"):  # NaN: a missing beam, which a run trained on four beams never had
        with pytest.raises(ConfigError, match="model input: row 30 .*a beam pattern training never had"):
            trained.predict_table(table.astype({column: float}))
