"""Files the framework and its tests leave behind: no empty output folders, nothing written into the source tree."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import call_main

from dvl_deeponet.cli.edge import run_entry
from dvl_deeponet.cli.folders import check_output_dir

TESTS = Path(__file__).resolve().parent
# A test module for the guard's session, run in a copy of the repo's tests/: it writes into that checkout or not.
WRITER = '''
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_writes(tmp_path):
    (tmp_path / "fine.txt").write_text("under tmp_path")
    (REPO / "old.txt").write_text("rewritten: there before the session")
    (REPO / "pkg" / "__pycache__").mkdir(parents=True, exist_ok=True)
    (REPO / "pkg" / "__pycache__" / "m.cpython-311.pyc").write_bytes(b"")  # a cache: never counted
    if os.environ.get("WRITE_INTO_REPO"):
        (REPO / "leak.txt").write_text("written into the source tree")
        (REPO / "outputs" / "day").mkdir(parents=True)
        (REPO / "outputs" / "day" / "run.log").write_text("ignored by git, still new")
'''


def free_port() -> int:
    """A local port nothing listens on (a connection to it is refused at once)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("existing", [False, True])
def test_a_sweep_that_never_starts_leaves_no_empty_folders(tmp_path, monkeypatch, capsys, existing):
    """No MLflow server answers: the sweep stops before its first job, and the sweep folder it made goes again."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    if existing:
        (tmp_path / "multirun").mkdir()  # there before the command: it stays
    code = call_main(["dvl_deeponet.run", "-m", "model=ls", "trainer.max_epochs=0",
                      f"logger.mlflow.tracking_uri=http://127.0.0.1:{free_port()}"])
    assert code == 2 and "no MLflow tracking server answers" in capsys.readouterr().err
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == (["multirun"] if existing
                                                                                        else [])


def test_only_the_empty_folders_the_command_made_are_removed(tmp_path):
    (tmp_path / "outputs").mkdir()
    (tmp_path / "given").mkdir()  # an empty folder given as hydra.run.dir: the user's, not the command's

    def command():
        check_output_dir(str(tmp_path / "outputs" / "day" / "run"), "hydra.run.dir")
        check_output_dir(str(tmp_path / "given"), "hydra.run.dir")
        check_output_dir(str(tmp_path / "multirun" / "day" / "sweep"), "hydra.sweep.dir", sweep=True)
        (tmp_path / "multirun" / "day" / "sweep" / "multirun.yaml").write_text("a sweep that started")
        raise SystemExit(2)  # as the task ends a failed run

    with pytest.raises(SystemExit):
        run_entry(command)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "given", "multirun", "multirun/day", "multirun/day/sweep", "multirun/day/sweep/multirun.yaml", "outputs"]


def checkout(tmp_path: Path, git: bool) -> Path:
    """A small checkout: the repo's conftest.py and helpers.py, the WRITER test, an untracked old.txt, outputs/
    ignored; a git repository unless not `git`."""
    repo = tmp_path / "repo"
    (repo / "tests").mkdir(parents=True)
    for name in ("conftest.py", "helpers.py"):
        shutil.copy(TESTS / name, repo / "tests" / name)
    (repo / "tests" / "test_writer.py").write_text(WRITER)
    (repo / "old.txt").write_text("untracked, there before the session")
    (repo / ".gitignore").write_text("outputs/\n__pycache__/\n")
    if git:
        subprocess.run(["git", "init", "-q", str(repo)], check=True)
    return repo


@pytest.mark.parametrize(("workers", "write", "git", "code"), [
    ("1", True, True, 1),    # xdist (as the suite runs): the controller checks, once, what a worker wrote
    ("0", False, True, 0),   # tmp_path, caches and a file there before: a clean session
    ("0", True, False, 0),   # no .git: nothing to compare against, no check
])
def test_a_session_that_writes_into_the_checkout_fails(tmp_path, workers, write, git, code):
    repo = checkout(tmp_path, git)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "WRITE_INTO_REPO"))}
    env |= {"WRITE_INTO_REPO": "1"} if write else {}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", workers,
                           f"--basetemp={tmp_path}/basetemp", "tests/test_writer.py"],
                          cwd=repo, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == code, done.stdout + done.stderr
    assert "1 passed" in done.stdout
    if code:
        section = done.stdout[done.stdout.index("files written into the source tree"):]
        assert done.stdout.count("files written into the source tree") == 1
        assert "2 new file(s)" in section and "  leak.txt\n" in section and "  outputs/day/run.log\n" in section
        assert "old.txt" not in section and "pyc" not in section
    else:
        assert "files written into the source tree" not in done.stdout
