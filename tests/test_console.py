"""The console a newcomer reads: a bar over epochs with the loss and the validation score, no noise before the
first epoch, the MLflow UI hint once a command, and a --help that says what the commands do."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import rich
from conftest import call_main
from mlflow.tracking import MlflowClient

from dvl_deeponet.tracking.ui import run_url, runs_view_url
from dvl_deeponet.training.console import EpochProgressBar, trainer

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")
UI_HINT = "mlflow ui --backend-store-uri"
# `python -m MODULE ARGS` with matplotlib's font-cache warning at once instead of after 5 s of building: the
# line a first run on a machine with many fonts prints.
SLOW_FONTS = """
import runpy, sys, threading
class Prompt(threading.Timer):
    def __init__(self, interval, *args, **kwargs):
        super().__init__(0 if interval == 5 else interval, *args, **kwargs)
threading.Timer = Prompt
sys.argv = sys.argv[1:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


@pytest.fixture
def terminal(monkeypatch):
    """A terminal 200 columns wide as rich sees it; rich's global console (the bar reconfigures it) as it was after."""
    for key, value in {"FORCE_COLOR": "1", "TERM": "xterm-256color", "COLUMNS": "200"}.items():
        monkeypatch.setenv(key, value)
    console = rich.get_console()
    state = dict(console.__dict__)
    yield
    console.__dict__ = state


def test_the_bar_counts_epochs_and_shows_the_loss_and_validation_score(run_cli, terminal, capsys):
    code, _ = run_cli("trainer.enable_progress_bar=true", "data.drift_draws=0", epochs=3)
    assert code == 0
    out = ANSI.sub("", capsys.readouterr().out)
    assert re.search(r"Epoch \S+ 3/3 .*train/loss: \d+\.\d{3} val/vrmse: \d+\.\d{3}", out), out
    assert "it/s" not in out and "29/29" not in out  # no per-batch bar: a training step is an epoch
    assert not re.search(r"(Testing|Predicting|Validation) +━", out)  # one batch each: no bar


def test_the_trainer_has_the_epoch_bar_only_where_it_shows_one():
    def bars(trainer):
        return [c for c in trainer.callbacks if isinstance(c, EpochProgressBar)]

    shown = trainer(enable_progress_bar=True, logger=False, enable_checkpointing=False)
    assert len(bars(shown)) == 1 and shown.progress_bar_callback is None  # Lightning's own bar counts batches
    assert not bars(trainer(enable_progress_bar=False, logger=False, enable_checkpointing=False))


def test_a_first_run_says_only_what_it_did(akit_root, parse_cache, tmp_path):
    """model=ls in a fresh process whose font cache is being built: no font-cache or device lines, no kept epoch
    for what trained nothing, the UI hint once, at the end."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    env = os.environ | {"MPLCONFIGDIR": str(tmp_path / "matplotlib")}
    argv = ["dvl_deeponet.run", "model=ls", "data.drift_draws=0", f"data.root={akit_root}",
            f"data.cache_dir={parse_cache}", f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp_path}/outputs"]
    done = subprocess.run([sys.executable, "-c", SLOW_FONTS, *argv], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    said = done.stdout + done.stderr
    assert done.returncode == 0, said
    assert list((tmp_path / "matplotlib").glob("fontlist*.json"))  # this run built the font cache
    for noise in ("font cache", "fontManager", "GPU available", "TPU available", "kept epoch"):
        assert noise not in said, said
    assert re.search(r"Validation VRMSE \(nothing trained: the estimator as built\): \d\.\d{4}", said), said
    assert said.count(UI_HINT) == 1 and f"{UI_HINT} {uri} --workers 1" in said, said
    # The run's page, then at the end the runs table opened on the numbers to compare (ui.py).
    experiment = MlflowClient(uri).get_experiment_by_name("dvl-deeponet").experiment_id
    run_id = MlflowClient(uri).search_runs([experiment])[0].info.run_id
    assert f"its page: {run_url(uri, experiment, run_id)}" in said
    assert said.strip().splitlines()[-1] == f"  then the runs table: {runs_view_url(uri, experiment)}", said


def test_a_multirun_gives_the_ui_hint_once_after_its_jobs(run_cli, capsys):
    code, uri = run_cli("-m", "model=ls", "seed=0,1", "data.drift_draws=0")
    assert code == 0
    out = capsys.readouterr().out
    assert out.count("Test metrics") == 2 and out.count(UI_HINT) == 1, out
    assert out.index("Jobs of this multirun") < out.index(UI_HINT)


@pytest.mark.parametrize(("module", "options"), [
    ("dvl_deeponet.run", ("variant=I|II|III", "split=S1|S2|S3", "model=", "data.window=", "trainer.max_epochs=",
                          "seed=", "members=", "-m experiment=STUDY", "logger.mlflow.tracking_uri=", "--cfg job",
                          "docs/guide.md", "model: beamsnet_v1")),
    ("dvl_deeponet.report", ("study=", "tracking_uri=", "out_dir=", "sweep=", "select=", "--cfg job", "docs/guide.md")),
])
def test_help_says_what_the_command_does_and_its_main_options(module, options, capsys):
    main = __import__(module, fromlist=["main"]).main
    assert call_main([module, "--help"], main) == 0
    out = capsys.readouterr().out
    assert all(option in out for option in options), out
    assert len(out.splitlines()) < 80 and "_target_" not in out  # not the whole config
