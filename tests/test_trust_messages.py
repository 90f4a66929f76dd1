"""A fault the user can fix is one line that names what to change: exactly one `error:` line, exit 2, no traceback,
no warning or Hydra line before it, and advice that names the right option (never one that would not help)."""

from __future__ import annotations

import os
import pickle
import signal
import stat
import subprocess
import threading
import warnings
from pathlib import Path

import hydra
import pytest
import torch
from conftest import REPO, call_main
from helpers import runs_in
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from dvl_deeponet.cli.edge import one_line_errors, run_entry
from dvl_deeponet.config.checks import check_optimizer
from dvl_deeponet.config.files import load_checkpoint
from dvl_deeponet.config.targets import check_targets
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.beamsnet import released_state_dict
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.report.command import main as report_main


def one_error_line(code: int, capsys, *parts: str) -> str:
    """Exit 2 and stderr exactly one `error:` line holding every part (no traceback, no line before it); that line."""
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


# ---------------------------------------------------------------- a store that cannot be written: its own option


@pytest.fixture
def immutable():
    """Make a folder immutable (chattr +i: not even root may write in it), undone after the test; or skip."""
    made = []

    def _make(folder: Path) -> Path:
        done = subprocess.run(["chattr", "+i", str(folder)], capture_output=True)
        if done.returncode != 0:
            pytest.skip(f"cannot make a folder immutable here ({done.stderr.decode().strip()})")
        made.append(folder)
        return folder

    yield _make
    for folder in made:
        subprocess.run(["chattr", "-i", str(folder)], check=False)


def test_a_store_whose_artifact_folder_cannot_be_written_names_the_store_option(run_cli, tmp_path, capsys,
                                                                               immutable):
    uri = f"sqlite:///{tmp_path}/mlflow.db"  # run_cli's store, made first with its experiment's artifact folder
    (tmp_path / "artifacts").mkdir()
    MlflowClient(uri).create_experiment("dvl-deeponet", artifact_location=str(tmp_path / "artifacts"))
    immutable(tmp_path / "artifacts")
    capsys.readouterr()  # MLflow's note on the new store's tables
    code, _ = run_cli("model=ls", epochs=0)
    line = one_error_line(code, capsys, f"error: MLflow store {uri}: ", "Operation not permitted",
                          "or log to another store with logger.mlflow.tracking_uri")
    assert "hydra.run.dir" not in line  # the outputs' option would not help
    assert {r.info.status for r in runs_in(uri)} == {"FAILED"}


# ---------------------------------------------------------------- a stop signal: advice on what exists only


@pytest.mark.parametrize("model", ["ls", "kf"])
def test_a_stopped_run_that_trains_nothing_advises_no_checkpoint(run_cli, tmp_path, capsys, monkeypatch, model):
    out = stopped_run(run_cli, capsys, monkeypatch, f"model={model}", epochs=0)
    assert "it trains nothing, so there is nothing to resume: run it again with the same overrides" in out
    assert "last.ckpt" not in out and not list(tmp_path.rglob("last.ckpt"))  # named only where it exists


def test_a_stopped_training_advises_the_checkpoint_it_wrote(run_cli, tmp_path, capsys, monkeypatch):
    out = stopped_run(run_cli, capsys, monkeypatch, epochs=1)
    last = tmp_path / "outputs" / "checkpoints" / "last.ckpt"
    assert last.is_file()
    assert f"its last whole epoch is in {last}: resume with the same overrides and ckpt_path={last}" in out


def stopped_run(run_cli, capsys, monkeypatch, *overrides: str, epochs: int) -> str:
    """A run that receives SIGINT while it logs its test artifacts (after every trainer stage): it exits 130 and
    ends KILLED; its console output."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("only the main thread takes signals")

    def interrupted(*args, **kwargs):
        signal.raise_signal(signal.SIGINT)  # the run's handler stops it here, as a Ctrl+C would

    monkeypatch.setattr("dvl_deeponet.tracking.runs.log_test_artifacts", interrupted)
    monkeypatch.setattr("dvl_deeponet.cli.signals._Stop.signal", None)  # None again after: no later test stops
    code, uri = run_cli(*overrides, epochs=epochs)
    out = capsys.readouterr().out
    assert code == 128 + signal.SIGINT, out[-2000:]
    [run] = runs_in(uri)
    assert run.info.status == "KILLED" and "Stopped by SIGINT" in out
    return out


# ---------------------------------------------------------------- a store file that is no regular file


def special_file(tmp_path: Path, kind: str) -> Path:
    path = tmp_path / "store" / "mlflow.db"
    path.parent.mkdir()
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    else:
        path.symlink_to("/dev/zero")
    return path


KINDS = {"fifo": "a FIFO (named pipe)", "folder": "a folder", "dev_zero": "a character device (it links to /dev/zero)"}


@pytest.mark.parametrize("kind", KINDS)
def test_a_store_file_that_is_no_regular_file_is_one_line_for_a_run(run_cli, tmp_path, capsys, kind):
    path = special_file(tmp_path, kind)
    code, _ = run_cli("model=ls", f"logger.mlflow.tracking_uri=sqlite:///{path}", epochs=0)
    one_error_line(code, capsys, f"logger.mlflow.tracking_uri=sqlite:///{path}: {path} is {KINDS[kind]}, not a "
                                 "regular file; give a SQLite database file")
    assert stat.S_ISFIFO(path.lstat().st_mode) == (kind == "fifo")  # left as it was


@pytest.mark.parametrize("kind", KINDS)
def test_a_store_file_that_is_no_regular_file_is_one_line_for_the_report(tmp_path, capsys, monkeypatch, kind):
    path = special_file(tmp_path, kind)
    monkeypatch.chdir(tmp_path)
    code = call_main(["dvl_deeponet.report", f"tracking_uri=sqlite:///{path}", f"hydra.run.dir={tmp_path}/report"],
                     report_main)
    one_error_line(code, capsys, f"tracking_uri=sqlite:///{path}: no MLflow store there ({path} is {KINDS[kind]}, "
                                 "not a store file")


# ---------------------------------------------------------------- Hydra's own line before the error


def test_the_report_prints_no_hydra_line_before_its_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = call_main(["dvl_deeponet.report", f"tracking_uri=sqlite:///{tmp_path}/nonexist/x.db",
                      f"hydra.run.dir={tmp_path}/report"], report_main)
    one_error_line(code, capsys, "no MLflow store there", "does not exist")


@pytest.mark.parametrize("user", [True, False], ids=["user_error", "bug"])
def test_a_task_s_user_error_is_its_one_line_and_a_bug_keeps_hydra_s_report(tmp_path, capsys, monkeypatch, user):
    """Hydra writes "Error executing job with overrides: [...]" when a task raises: a task's one_line_errors ends the
    process before that for a user's error; a bug's traceback comes with it, saying which job failed."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "conf.yaml").write_text("x: 1\n")
    error = ConfigError("x=1: expected 2") if user else RuntimeError("a bug")

    def failing(cfg) -> None:
        with one_line_errors():
            raise error

    task = hydra.main(version_base="1.3", config_path=str(tmp_path), config_name="conf")(failing)
    try:
        code = call_main(["failing", f"hydra.run.dir={tmp_path}/out"], lambda: run_entry(task))
    except RuntimeError:
        code = None
    if user:
        one_error_line(code, capsys, "error: x=1: expected 2")
    else:
        assert code is None and "Error executing job with overrides: [" in capsys.readouterr().err


# ---------------------------------------------------------------- the optimizer: refused before it is built


BUILT: list[tuple] = []  # the calls of built()


def built(*args, **kwargs) -> None:
    """An optimizer target outside the allow-list that Hydra's own blocklist lets through: it says when it is built."""
    BUILT.append(args)


@pytest.mark.parametrize("target", ["os.system", f"{__name__}.built"])
def test_a_refused_optimizer_target_is_never_built_and_its_message_is_whole(run_cli, capsys, target):
    BUILT.clear()
    code, uri = run_cli(f"model.optimizer._target_={target}", epochs=1)
    line = one_error_line(code, capsys, f"error: config: model.optimizer._target_={target} is not an estimator")
    assert line.endswith("; refusing to instantiate it") and BUILT == [] and runs_in(uri) == []


def test_an_optimizers_refusal_by_hydra_or_torch_is_whole_on_one_line():
    with pytest.raises(ConfigError) as refused:
        check_optimizer(OmegaConf.create({"_target_": "os.system", "_partial_": True}))
    message = str(refused.value)
    assert "\n" not in message and "blocklisted because it allows config data to control executable" in message


# ---------------------------------------------------------------- Hydra's instantiation keys under model.*

HYDRA_KEYS = [("model.estimator._partial_", True), ("model.estimator._args_", [1]),
              ("model.estimator._convert_", "all"), ("model.estimator._recursive_", False),
              ("model.estimator.branch_channels._target_x_", 1), ("model.optimizer._args_", [0.1]),
              ("model.optimizer._convert_", "all"), ("model.optimizer._recursive_", False),
              ("model.optimizer._partial_", False), ("model.safeguard._partial_", True)]


@pytest.mark.parametrize(("key", "value"), HYDRA_KEYS, ids=[k for k, _ in HYDRA_KEYS])
def test_a_hydra_key_under_model_is_refused_on_load(compose_cfg, key, value):
    cfg = compose_cfg("safeguard=gate") if key.startswith("model.safeguard") else compose_cfg()
    if key.endswith("branch_channels._target_x_"):  # a node deeper down, as a list's entry would be
        cfg.model.estimator.branch_channels = [{"_target_x_": value}]
        key = "model.estimator.branch_channels[0]._target_x_"
    else:
        OmegaConf.update(cfg, key, value, force_add=True)
    name = key.rsplit(".", 1)[-1]
    with pytest.raises(ConfigError) as refused:
        build_estimator(cfg, "run 123's config")  # what predict, export and the MLflow model load through
    assert str(refused.value).startswith(f"run 123's config: {key}=")
    assert f"Hydra's instantiation key {name} is not taken under model.*" in str(refused.value)
    assert "\n" not in str(refused.value)


SHIPPED = [(f"model={p.stem}",) for p in sorted((REPO / "conf" / "model").glob("*.yaml"))] + [
    ("protocol=authors",), ("safeguard=gate",), ("safeguard=beam_gate",)]


@pytest.mark.parametrize("overrides", SHIPPED, ids=[" ".join(o) for o in SHIPPED])
def test_every_shipped_model_config_passes(compose_cfg, overrides):
    """Every conf/model option, with the optimizer's _partial_: true where it trains."""
    cfg = compose_cfg(*overrides)
    check_targets(cfg, "config")
    if "optimizer" in cfg.model:
        assert cfg.model.optimizer._partial_ is True


def test_a_partial_estimator_is_one_line_at_the_start_of_a_run(run_cli, capsys):
    code, uri = run_cli("+model.estimator._partial_=true", epochs=1)
    one_error_line(code, capsys, "error: config: model.estimator._partial_=True: Hydra's instantiation key")
    assert runs_in(uri) == []


# ---------------------------------------------------------------- torch files: one line, no warning before it


@pytest.fixture
def not_tensors(tmp_path) -> Path:
    """A pickle (protocol 4, on which torch warns) of a function: what a weights-only load must refuse."""
    path = tmp_path / "not_tensors.pkl"
    path.write_bytes(pickle.dumps(os.getcwd, protocol=4))
    return path


def test_a_checkpoint_that_holds_no_tensors_is_one_line_without_a_warning(not_tensors, run_cli, capsys):
    with warnings.catch_warnings(record=True) as caught, pytest.raises(ConfigError) as refused:
        warnings.simplefilter("always")
        load_checkpoint(not_tensors, option="ckpt_path")
    assert [str(w.message) for w in caught] == []
    message = str(refused.value)
    assert message.startswith(f"ckpt_path={not_tensors}: cannot read it as a Lightning checkpoint (UnpicklingError: "
                              "it holds objects other than tensors: ") and "\n" not in message
    code, _ = run_cli(f"ckpt_path={not_tensors}", epochs=1)
    one_error_line(code, capsys, f"error: ckpt_path={not_tensors}: cannot read it as a Lightning checkpoint")


def test_a_bad_pretrained_file_is_one_line_without_a_warning(not_tensors, tmp_path, run_cli, capsys):
    module = tmp_path / "module.pt"
    torch.save(torch.nn.Linear(2, 2), module)  # a whole module, not a state_dict: refused by weights_only
    for path in (not_tensors, module):
        with warnings.catch_warnings(record=True) as caught, pytest.raises(ConfigError) as refused:
            warnings.simplefilter("always")
            released_state_dict(path, {}, {}, "BeamsNetV1")
        assert [str(w.message) for w in caught] == []
        message = str(refused.value)
        assert message.startswith(f"model.pretrained={path}: cannot read it as a PyTorch state_dict of BeamsNetV1 "
                                  "(UnpicklingError: it holds objects other than tensors: ") and "\n" not in message
    code, _ = run_cli("model=beamsnet_v1", f"model.pretrained={module}", epochs=0)
    one_error_line(code, capsys, f"error: model.pretrained={module}: cannot read it as a PyTorch state_dict")
