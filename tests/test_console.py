"""The console a newcomer reads: a bar over epochs with the loss and the validation score, no noise before the
first epoch, the MLflow UI hint once a command, and a --help that says what the commands do."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
import rich
from conftest import call_main, copy_store
from mlflow.tracking import MlflowClient

from dvl_deeponet.tracking.ui import run_url, runs_view_url
from dvl_deeponet.training.console import EpochLines, EpochProgressBar, trainer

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


def test_the_trainer_has_the_epoch_bar_where_it_shows_one_and_lines_elsewhere():
    def kinds(trainer):
        return [type(c) for c in trainer.callbacks if isinstance(c, (EpochProgressBar, EpochLines))]

    shown = trainer(enable_progress_bar=True, logger=False, enable_checkpointing=False)
    assert kinds(shown) == [EpochProgressBar] and shown.progress_bar_callback is None  # Lightning's counts batches
    assert kinds(trainer(enable_progress_bar=False, logger=False, enable_checkpointing=False)) == [EpochLines]


@pytest.mark.slow
def test_the_main_command_into_a_file_says_each_stage_and_a_line_every_tenth_of_the_epochs(akit_root, tmp_path):
    """The README's main command (20 epochs), its output a file: a line at once, one per stage before the first
    epoch, a progress line every 2 epochs, and a summary no wider than 120 characters with a legend in words."""
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    log_file = tmp_path / "out.txt"
    argv = [sys.executable, "-m", "dvl_deeponet.run", "variant=III", "split=S2", "trainer.max_epochs=20",
            "data.drift_draws=1", f"data.root={akit_root}", f"logger.mlflow.tracking_uri={uri}",
            f"hydra.run.dir={tmp_path}/outputs"]
    with log_file.open("w") as out:
        assert subprocess.run(argv, cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT, timeout=600).returncode == 0
    lines = log_file.read_text().splitlines()
    assert re.match(r"run III-deeponet-S2-W2-s0-\S+ \(\d\.\d s\): output in ", lines[0]), lines
    stages = [next(i for i, line in enumerate(lines) if line.startswith(f"{stage}: ")) for stage in
              ("start", "data", "build", "store")]
    epochs = [(i, line) for i, line in enumerate(lines) if line.startswith("epoch ")]
    assert stages == sorted(stages) and stages[-1] < epochs[0][0], lines
    assert all(re.search(r" \(\d+\.\d s\)$", lines[i]) for i in stages), lines  # each with its time
    assert [line.split()[1] for _, line in epochs] == [f"{e}/20" for e in range(2, 21, 2)], lines
    assert all(re.fullmatch(r"epoch \d+/20  train loss \d+\.\d{4}  val VRMSE \d+\.\d{4}  \d+\.\d s", line)
               for _, line in epochs), epochs
    summary = lines[lines.index(next(line for line in lines if line.startswith("Test scores of the kept epoch"))):]
    table = summary[:summary.index(next(line for line in summary if line.startswith("Validation VRMSE")))]
    assert max(map(len, table)) <= 120, table
    for column in ("vrmse", "drift_final_m", "×LS", "rows"):
        assert any(line.split()[:1] == [column] and len(line.split()) > 3 for line in table), (column, table)
    assert any("multiple of least squares'" in line for line in table), table
    for noise in ("Validating input example", "Running upgrade", "alembic"):
        assert not any(noise in line for line in lines), (noise, lines)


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
    assert out.count("Test scores") == 2 and out.count(UI_HINT) == 1, out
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


def test_a_report_of_a_store_of_single_runs_says_which_command_makes_a_study_in_one_line(canonical_store, tmp_path):
    uri, _, _ = copy_store(canonical_store, tmp_path / "store")
    done = subprocess.run([sys.executable, "-m", "dvl_deeponet.report", f"tracking_uri={uri}",
                           f"out_dir={tmp_path}/report"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stdout == "", done.stdout
    [line] = done.stderr.splitlines()  # no Hydra "Error executing job" line, no note per study
    assert line.startswith("error: no FINISHED runs of any study") and (
        "`python -m dvl_deeponet.run -m experiment=noise_resilient`" in line and "`make reproduce`" in line), line
    assert not (tmp_path / "report").exists()
