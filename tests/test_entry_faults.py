"""Faults at the entry point: each is one `error:` line and exit 2, never a traceback,
never a FINISHED run, and nothing of an earlier run replaced: an earlier run's folder as hydra.run.dir, output
folders that cannot be made, names too long for a file name, a full disk, another model's checkpoint, a monitor
no metric has, a broken or shared Optuna study file, and Hydra's own composition errors."""

from __future__ import annotations

import copy
import json
import random
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import torch
from helpers import runs_in

from dvl_deeponet.cli.folders import close_file_logs
from dvl_deeponet.config.files import check_resumes
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.training.build import build_module
from dvl_deeponet.training.search import JsonStorage, ResumableTPESampler

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

STUDY = "deeponet_optuna-I-S1"
TINY_SEARCH = ("-m", "hparams_search=deeponet_optuna", "model.estimator.branch_channels=[8,8,8]",
               "model.estimator.trunk_hidden=[8,8]", "model.estimator.p=8", "hydra.sweeper.n_trials=1")


def one_line(code: int, capsys, *parts: str) -> str:
    """The command ended with exit 2 and one `error:` line holding every part; that line."""
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.strip().splitlines() if not line.startswith("Error executing job")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]


def no_finished_run(uri: str) -> None:
    assert "FINISHED" not in {r.info.status for r in runs_in(uri)}


def tmpfs(path: Path, *options: str):
    """A small tmpfs at `path` (root only), or skip: a real full or read-only file system, not a simulated one."""
    path.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(path)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()})")
    return path


@pytest.fixture
def mounts():
    mounted = []
    yield lambda path, *options: mounted.append(tmpfs(path, *options)) or path
    for path in mounted:
        close_file_logs(path)  # the run's run.log, which Hydra's logging keeps open in this process
        subprocess.run(["umount", "--lazy", str(path)], check=False)


# ---------------------------------------------------------------- class 5: an earlier run's folder


def earlier_run(folder: Path, layout: str) -> dict[Path, bytes]:
    """A folder as an earlier run (or sweep) left it; the bytes of its files."""
    files = {"hydra": [".hydra/config.yaml", ".hydra/overrides.yaml"], "checkpoints": ["checkpoints/last.ckpt"],
             "sweep": ["multirun.yaml", "0-run/.hydra/config.yaml"], "job": ["3-I-ls/.hydra/overrides.yaml"]}[layout]
    for name in files:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(f"written by the earlier run: {name}\n")
    return {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize(("layout", "flags", "option"), [
    ("hydra", (), "hydra.run.dir"), ("checkpoints", (), "hydra.run.dir"), ("sweep", (), "hydra.run.dir"),
    ("hydra", ("-m",), "hydra.sweep.dir"), ("sweep", ("-m",), "hydra.sweep.dir"), ("job", ("-m",), "hydra.sweep.dir"),
])
def test_an_earlier_runs_folder_is_refused_untouched(run_cli, tmp_path, capsys, layout, flags, option):
    folder = tmp_path / f"earlier-{layout}"
    before = earlier_run(folder, layout)
    code, uri = run_cli(*flags, "model=ls", f"{option}={folder}", epochs=0)
    one_line(code, capsys, f"{option}={folder}", "holds an earlier run", "give a new folder")
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before
    assert runs_in(uri) == []


def test_an_empty_existing_folder_is_a_fine_run_folder(run_cli, tmp_path):
    (tmp_path / "empty").mkdir()
    code, uri = run_cli("model=ls", f"hydra.run.dir={tmp_path}/empty", epochs=0)
    assert code == 0 and (tmp_path / "empty" / ".hydra" / "config.yaml").is_file()
    assert [r.info.status for r in runs_in(uri)] == ["FINISHED"]


# ---------------------------------------------------------------- class 7: folders that cannot be made, long names


@pytest.mark.parametrize("where", ["under_a_file", "a_file", "proc", "sys"])
def test_an_output_folder_that_cannot_be_made_is_one_line(run_cli, tmp_path, capsys, where):
    (tmp_path / "plain.txt").write_text("a file")
    folder = {"under_a_file": tmp_path / "plain.txt" / "run", "a_file": tmp_path / "plain.txt",
              "proc": Path("/proc/dvl-run"), "sys": Path("/sys/dvl-run")}[where]
    code, uri = run_cli("model=ls", f"hydra.run.dir={folder}", epochs=0)
    one_line(code, capsys, f"hydra.run.dir={folder}: cannot create or write that folder")
    assert runs_in(uri) == []
    assert (tmp_path / "plain.txt").read_text() == "a file"


def test_a_read_only_file_system_is_one_line(run_cli, tmp_path, capsys, mounts):
    mounts(tmp_path / "ro", "ro", "size=64k")
    code, uri = run_cli("model=ls", f"hydra.run.dir={tmp_path}/ro/run", epochs=0)
    one_line(code, capsys, f"hydra.run.dir={tmp_path}/ro/run: cannot create or write that folder (Read-only")


NAMED_RUN_DIR = "hydra.run.dir={tmp}/outputs/12-00-00-${{oc.select:logger.mlflow.run_name,run}}"  # as the default


@pytest.mark.parametrize(("flags", "overrides", "option"), [
    ((), [NAMED_RUN_DIR, "logger.mlflow.run_name=" + "r" * 300], "hydra.run.dir"),
    ((), [NAMED_RUN_DIR, "model.name=" + "m" * 250], "hydra.run.dir"),  # the run name is made of the model's
    ((), ["hydra.run.dir={tmp}/" + "d" * 256 + "/run"], "hydra.run.dir"),
    (("-m",), ["logger.mlflow.run_name=" + "r" * 260], "hydra.sweep.dir"),  # a job's folder: <num>-<run name>
])
def test_a_name_too_long_for_a_file_name_is_one_line(run_cli, tmp_path, capsys, flags, overrides, option):
    code, uri = run_cli(*flags, "model=ls", *[o.format(tmp=tmp_path) for o in overrides], epochs=0)
    one_line(code, capsys, f"{option}: the folder name", "more than the 255 a file name may have")
    assert runs_in(uri) == []


@pytest.mark.parametrize("name", ["", "   ", "e" * 257])
def test_an_empty_or_too_long_experiment_name_is_one_line(run_cli, capsys, name):
    code, uri = run_cli("model=ls", f"logger.mlflow.experiment_name='{name}'", epochs=0)
    one_line(code, capsys, "logger.mlflow.experiment_name=", "expected a name of 1 to 256 characters")
    assert runs_in(uri) == []


# ---------------------------------------------------------------- class 7: a full disk under the outputs


@pytest.mark.parametrize(("size", "fails_at"), [("8k", "Hydra's record"), ("1500k", "last.ckpt")])
def test_a_full_disk_under_the_outputs_is_one_line_and_truncates_no_checkpoint(run_cli, tmp_path, capsys, mounts,
                                                                              size, fails_at):
    disk = mounts(tmp_path / "disk", f"size={size}")  # the MLflow store stays elsewhere (tmp_path)
    code, uri = run_cli(f"hydra.run.dir={disk}/run", epochs=2)
    line = one_line(code, capsys, "No space left on device", "write the outputs elsewhere with hydra.run.dir")
    assert (f"{disk}/run/checkpoints/" in line) == (fails_at == "last.ckpt")
    no_finished_run(uri)
    for checkpoint in disk.rglob("*.ckpt"):  # whatever checkpoint is there is whole (AtomicCheckpointIO)
        assert "state_dict" in torch.load(checkpoint, weights_only=True)
    assert not list(disk.rglob("*.tmp"))
    # A run that never began leaves no folder (its half-written .hydra/ would pass for an earlier run's); one that
    # trained keeps its whole record and checkpoints, FAILED in the store.
    assert (disk / "run").exists() == (fails_at == "last.ckpt")


# ---------------------------------------------------------------- class 7: another model's checkpoint, monitors


def foreign_checkpoint(compose_cfg, path: Path, *overrides: str) -> Path:
    """A resumable checkpoint (weights, optimizer state, loops) of the module `overrides` build, untrained."""
    cfg = compose_cfg(*overrides)
    module = build_module(cfg, build_estimator(cfg))
    torch.save({"state_dict": module.state_dict(), "epoch": 0, "global_step": 1, "loops": {},
                "optimizer_states": [module.configure_optimizers().state_dict()]}, path)
    return path


@pytest.mark.parametrize("other", [("model=cnn",), ("model=beamsnet_v1",), ("model=missbeamnet",),
                                   ("data.window=5",), ("model.estimator.p=64",),
                                   ("model.optimizer._target_=torch.optim.SGD", "+model.optimizer.momentum=0.9")])
def test_resuming_another_models_checkpoint_is_one_line(run_cli, compose_cfg, tmp_path, capsys, other):
    checkpoint = foreign_checkpoint(compose_cfg, tmp_path / "other.ckpt", *other)
    code, uri = run_cli(f"ckpt_path={checkpoint}", epochs=2)  # DVL-DeepONet, W=2, AdamW
    one_line(code, capsys, f"ckpt_path={checkpoint}: a checkpoint of another model or setting",
             "resume with the overrides of the run that wrote it")
    assert runs_in(uri) == []


def test_the_same_models_checkpoint_resumes(compose_cfg, tmp_path):
    checkpoint = foreign_checkpoint(compose_cfg, tmp_path / "same.ckpt", "data.window=5")
    cfg = compose_cfg("data.window=5")
    check_resumes(checkpoint, build_module(cfg, build_estimator(cfg)))  # no error: the positive control


@pytest.mark.parametrize("overrides", [("callbacks.best.monitor=val/nonsense",), ("callbacks.best.monitor=train/loss",),
                                       ("callbacks.best.monitor=test/vrmse",),
                                       ("callbacks=early_stopping", "callbacks.early_stopping.monitor=vrmse")])
def test_a_monitor_no_validation_metric_has_is_one_line(run_cli, capsys, overrides):
    code, uri = run_cli(*overrides, epochs=1)
    key, _, value = overrides[-1].partition("=")
    one_line(code, capsys, f"{key}={value}: no such validation metric (one of ", "val/vrmse")
    assert runs_in(uri) == []


# ---------------------------------------------------------------- class 7: Optuna study files


def good_study(path: Path) -> str:
    """A study file as a search of two trials writes it; its text."""
    study = optuna.create_study(study_name=STUDY, storage=JsonStorage(path), sampler=ResumableTPESampler(seed=0))
    for _ in range(2):
        trial = study.ask()
        study.tell(trial, trial.suggest_float("model.optimizer.lr", 1e-4, 1e-2, log=True)
                   + trial.suggest_int("data.window", 2, 4))
    return path.read_text()


def go_on(path: Path) -> None:
    """What the sweeper does with a study file: load it, ask a trial, tell its value, read the best."""
    study = optuna.create_study(study_name=STUDY, storage=JsonStorage(path), load_if_exists=True,
                                sampler=ResumableTPESampler(seed=0, n_startup_trials=0))
    trial = study.ask()
    study.tell(trial, trial.suggest_float("model.optimizer.lr", 1e-4, 1e-2, log=True)
               + trial.suggest_int("data.window", 2, 4))
    assert study.best_trial.state == optuna.trial.TrialState.COMPLETE


def mutations(good: dict, n: int, seed: int = 0):
    """`n` copies of `good`, each with one value replaced by junk or one key removed."""
    junk = [None, 1, -1.5, "x", "", [], {}, [1], {"a": 1}, True, float("nan"), "COMPLETE", 10**30]
    paths = []

    def walk(node, where):
        paths.append(where)
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for key, value in items:
            walk(value, (*where, key))

    walk(good, ())
    rng = random.Random(seed)
    for _ in range(n):
        data, where = copy.deepcopy(good), rng.choice(paths[1:])
        node = data
        for key in where[:-1]:
            node = node[key]
        if isinstance(node, dict) and rng.random() < 0.3:
            del node[where[-1]]
        else:
            node[where[-1]] = rng.choice(junk)
        yield json.dumps(data)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_broken_study_file_is_one_config_error_or_goes_on(tmp_path):
    text = good_study(tmp_path / "good.json")
    cases = ["", "\x00\xff not json", "[]", "{}", "null", '{"format": 2, "studies": []}',
             *[text[:n] for n in range(0, len(text), max(1, len(text) // 30))],  # truncated
             *mutations(json.loads(text), 300)]
    refused = 0
    for i, content in enumerate(cases):
        path = tmp_path / f"case{i}.json"
        path.write_text(content)
        try:
            go_on(path)  # a file that loads is one a search can go on from: no other exception, ever
        except ConfigError as err:
            assert str(err).startswith(f"hparams_search.storage={path}: not an Optuna study file"), err
            assert path.read_text() == content  # a refused file is left as it was
            refused += 1
    assert refused > len(cases) // 2


@pytest.mark.parametrize("content", ["", "garbage{", '{"format": 1, "studies": [{"name": "x"}]}', "TRUNCATED"])
def test_a_search_on_a_broken_study_file_is_one_line(run_cli, tmp_path, capsys, content):
    path = tmp_path / "study.json"
    content = good_study(tmp_path / "written.json")[:150] if content == "TRUNCATED" else content
    path.write_text(content)
    code, uri = run_cli(*TINY_SEARCH, f"hparams_search.storage={path}", epochs=1)
    one_line(code, capsys, f"hparams_search.storage={path}: not an Optuna study file", "move it away")
    assert path.read_text() == content
    assert runs_in(uri) == []  # refused before the sweep's MLflow run opened


HOLD = """
import sys, time
from dvl_deeponet.training.search import JsonStorage
JsonStorage(sys.argv[1])
print("holding", flush=True)
time.sleep(60)
"""


def test_a_second_search_on_one_study_file_stops_at_once(run_cli, tmp_path, capsys):
    path = tmp_path / "study.json"
    text = good_study(tmp_path / "written.json")  # by this process, which then holds that file
    path.write_text(text)
    first = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout.readline().strip() == "holding"
        code, uri = run_cli(*TINY_SEARCH, f"hparams_search.storage={path}", epochs=1)
        one_line(code, capsys, f"hparams_search.storage={path}: another search (pid {first.pid}) is using this "
                               "study file")
    finally:
        first.kill()
        first.wait()
    assert path.read_text() == text
    assert runs_in(uri) == []


def test_a_study_file_written_meanwhile_is_refused_with_its_own_message(tmp_path):
    """Where no lock holds (one process, or a file system without locks): the sweeper's FAIL after the refused
    COMPLETE is refused the same way, not buried under 'trial already finished'."""
    path = tmp_path / "study.json"
    mine = optuna.create_study(study_name=STUDY, storage=JsonStorage(path))
    good_study(tmp_path / "other.json")
    path.write_text((tmp_path / "other.json").read_text())  # another search wrote it meanwhile
    trial = mine.ask()
    for state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL):  # as the sweeper tells them
        with pytest.raises(ConfigError, match="was written by another search since this one read it"):
            mine.tell(trial, 1.0 if state == optuna.trial.TrialState.COMPLETE else None, state=state)
    assert path.read_text() == (tmp_path / "other.json").read_text()


# ---------------------------------------------------------------- class 7: Hydra's own composition errors


@pytest.mark.parametrize(("argv", "parts"), [
    (["nonsense=1"], ["nonsense: no such option", "+nonsense=1"]),
    (["data.windw=3"], ["data.windw: no such option"]),
    (["split=S9"], ["split=S9: no such option of split (one of S1, S2, S3, loto)"]),
    (["model="], ["model=: no such option of model (one of "]),
    (["hydra/launcher=nope"], ["hydra/launcher=nope: no such option of hydra/launcher"]),
    (["data.root=/my", "data/akit"], ["Error parsing override 'data/akit'", "quote a value with spaces"]),
    (["data.window=[1,2"], ["no viable alternative at input '[1,2'", "key=value"]),
    (["=5"], ["the command line:", "key=value"]),
    (["~nothing"], ["Could not delete from config. 'nothing' does not exist."]),
    (["+split=S2"], ["Multiple values for split"]),  # +split=S1, the default again, composes the same config
    (["hydra.run.dir=${nothing}"], ["Interpolation key 'nothing' not found"]),
])
def test_hydra_composition_errors_are_one_line(run_cli, capsys, argv, parts):
    code, uri = run_cli(*argv)
    one_line(code, capsys, *parts)
    assert runs_in(uri) == []
