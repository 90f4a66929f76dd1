"""Every command and code block of README.md runs as written, so the README cannot rot.

The commands run in a fresh folder, in the order the README gives them, with the ids the earlier ones printed
in place of `<run>` and `<run of seed 1>`. Three kinds are shortened and say so:
- a training command gets TRAINING_QUICK appended (two epochs, one drift draw), and a benchmark BENCH_QUICK;
- a study (a multirun, a make target that runs one, its report, the rescoring script) would take hours: each of
  its jobs' configs is composed from the README's overrides and checked as a run checks them (checks.py), the make
  target is expanded with `make -n`, and the scripts parse their arguments;
- the setup and the test command are what `.ci/run` runs, checked to be the same text.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from dvl_deeponet.config.checks import check_config

pytestmark = [pytest.mark.data, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
COMMANDS = ("python", "python3", "make", "mlflow", "pip")  # pip: an install line, e.g. of an extra (not run)
TRAINING_QUICK = ["trainer.max_epochs=2", "data.drift_draws=1"]
BENCH_QUICK = ["--steps", "50", "--warmup", "5"]
RUN_ID = re.compile(r"MLflow run ([0-9a-f]{32}) ")


def code_blocks() -> list[tuple[int, str, list[str]]]:
    """(line, kind, lines) of every code block: 'shell' for an indented block of commands (a trailing backslash
    joins lines), 'python' for a ```python block; the layout's indented block is no code."""
    blocks, lines, i = [], README.splitlines(), 0
    while i < len(lines):
        if lines[i].startswith("```python"):
            end = lines.index("```", i + 1)
            blocks.append((i + 1, "python", lines[i + 1:end]))
            i = end
        elif lines[i].startswith("    ") and (i == 0 or not lines[i - 1].strip()):
            start, body = i, []
            while i < len(lines) and lines[i].startswith("    "):
                body.append(lines[i][4:])
                i += 1
            text = "\n".join(body).replace("\\\n", " ")
            commands = [line for line in text.splitlines() if line.strip()]
            if commands[0].split()[0].startswith(COMMANDS):
                blocks.append((start + 1, "shell", commands))
            continue
        i += 1
    return blocks


def without_comment(line: str) -> str:
    """A command line without its trailing `# ...` comment (README aligns them after two or more spaces)."""
    return re.split(r"\s{2,}# ", line, maxsplit=1)[0].strip()


def test_the_readme_has_the_blocks_this_test_runs():
    kinds = [kind for _, kind, _ in code_blocks()]
    assert kinds.count("python") == 1 and kinds.count("shell") >= 10
    # A command word this test does not know would be skipped silently: every block's lines are commands.
    for line, kind, commands in code_blocks():
        if kind == "shell":
            assert all(c.split()[0].startswith(COMMANDS) for c in commands), f"README.md:{line}"


def test_the_setup_and_the_test_command_are_what_ci_runs():
    ci = (ROOT / ".ci" / "run").read_text()
    # the test setup: the install with [dev] (a quick start may show the default install, which tests cannot use)
    setup = next(c for _, k, cs in code_blocks() if k == "shell" for c in cs if 'pip install -e ".[dev]"' in c)
    for step in setup.split(" && ")[:-1]:  # the last one is the main command, run below
        assert step.strip() in ci, f".ci/run does not run the README's setup step {step!r}"
    commands = [without_comment(c) for _, k, cs in code_blocks() if k == "shell" for c in cs
                if c.startswith("python -m pytest")]
    assert commands == ["python -m pytest -q", "python -m pytest -q -m slow"]  # the fast set, the end-to-end set
    for command in commands:
        assert f"\n{command} --durations=25 || status=1\n" in ci, command


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Readme:
    """Runs the README's commands in `folder`, remembering the run ids they print."""

    def __init__(self, folder: Path, akit_root: Path, parse_cache: Path):
        self.folder, self.ids = folder, {}
        self.env = os.environ | {"DVL_DEEPONET_DATA": str(akit_root)}
        self.env.pop("MLFLOW_TRACKING_URI", None)  # the README's commands use the default store, ./mlflow.db
        self.cache = f"data.cache_dir={parse_cache}"
        self.studies = 0  # the job configs of the studies checked

    def substitute(self, command: str) -> str:
        for placeholder, key in (("<run of seed 1>", "seed1"), ("<run>", "main")):
            if placeholder in command:
                command = command.replace(placeholder, self.ids[key])
        return command

    def shell(self, command: str, timeout: float = 600) -> str:
        """Run one command line with bash in the folder; its output (it must succeed)."""
        done = subprocess.run(["bash", "-c", command], cwd=self.folder, env=self.env, capture_output=True, text=True,
                              timeout=timeout)
        assert done.returncode == 0, f"{command}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        return done.stdout + done.stderr

    def run(self, command: str, compose_cfg) -> bool:
        """Run (or for a study, check) one command as the module docstring says; False for what CI runs itself."""
        words = command.split()
        if words[0] == "python3" or words[:2] == ["pip", "install"] or words[0] == ".":
            return False  # the setup: .ci/run runs it (test_the_setup_and_the_test_command_are_what_ci_runs)
        if command.startswith("python -m pytest"):
            return False  # the suite itself
        if words[:3] == ["python", "-m", "dvl_deeponet.run"] and "-m" in words[3:]:
            self.studies += check_study(command, compose_cfg)
        elif words[:3] == ["python", "-m", "dvl_deeponet.run"]:
            self.train(command, "seed1" if "seed=1" in words else "main")
        elif words[:3] == ["python", "-m", "dvl_deeponet.report"]:
            self.shell(f"{command} --cfg job")  # a study's report needs the study's runs: composed only
        elif words[:2] == ["make", "ui"]:
            check_make_ui(self.folder)
        elif words[0] == "make":
            self.shell(f"make -n -f {ROOT / 'Makefile'} {' '.join(words[1:])}")
        elif words[1] == "experiments/rescore.py":
            self.shell(f"python {ROOT}/experiments/rescore.py --help")  # needs the protocols study's runs
        elif words[1] == "experiments/bench_latency.py":
            assert "p99" in self.shell(f"python {ROOT}/{self.substitute(' '.join(words[1:]))} {' '.join(BENCH_QUICK)}")
        else:  # predict, export, mlflow models predict: as written
            self.shell(self.substitute(command))
        return True

    def train(self, command: str, key: str) -> None:
        output = self.shell(f"{command} {' '.join(TRAINING_QUICK)} {self.cache}")
        self.ids[key] = RUN_ID.findall(output)[-1]


def check_study(command: str, compose_cfg) -> int:
    """Compose every job of a multirun command (its overrides, then its sweep's values, one job per value of each
    swept key and the first and last job) and check each as a run would; the number of configs checked."""
    overrides = [a for a in shlex.split(command)[3:] if a != "-m"]
    fixed = [o for o in overrides if "," not in o]
    cfg = compose_cfg(*fixed)
    check_config(cfg)
    if "BasicSweeper" not in cfg.hydra.sweeper._target_:  # e.g. Optuna's: its trials are drawn, not listed
        return 1
    axes = {str(k): str(v) for k, v in cfg.hydra.sweeper.params.items()}
    axes |= dict(o.split("=", 1) for o in overrides if "," in o)  # a sweep on the command line replaces an axis
    [jobs] = BasicSweeper.split_arguments(
        OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in axes.items()]), None)
    chosen = {tuple(jobs[0]), tuple(jobs[-1])}
    for value in {o for job in jobs for o in job}:
        chosen.add(tuple(next(job for job in jobs if value in job)))
    for job in chosen:
        check_config(compose_cfg(*fixed, *job))
    return len(chosen)


def test_every_readme_command_and_the_python_example_run(tmp_path, akit_root, parse_cache, compose_cfg):
    readme = Readme(tmp_path, akit_root, parse_cache)
    ran = []
    for line, kind, commands in code_blocks():
        if kind == "python":
            code = readme.substitute("\n".join(commands))
            output = readme.shell(f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}")
            assert "v_pred_x" in output, output
            ran.append(f"README.md:{line} python")
            continue
        for raw in commands:
            for command in without_comment(raw).split(" && "):
                if readme.run(command.strip(), compose_cfg):
                    ran.append(f"README.md:{line} {command.split()[:3]}")
    assert {"main", "seed1"} <= set(readme.ids) and readme.studies > 50
    assert (tmp_path / "pred.csv").is_file() and (tmp_path / "ensemble.csv").is_file()
    assert len(ran) >= 20, ran


def check_make_ui(folder: Path) -> None:
    """`make ui` serves the UI with one worker and no job runner: a handful of processes, not 16."""
    port = free_port()
    server = subprocess.Popen(["make", "-f", str(ROOT / "Makefile"), "ui", f"PORT={port}"], cwd=folder,
                              start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as page:
                    assert page.status == 200
                    break
            except OSError:
                time.sleep(0.5)
        else:
            pytest.fail("make ui did not serve within 120 s")
        in_session = [p for p in Path("/proc").iterdir() if p.name.isdigit() and session_of(p) == server.pid]
        assert len(in_session) <= 4, f"make ui runs {len(in_session)} processes"
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)


def session_of(proc: Path) -> int | None:
    """The session id of a /proc/<pid> entry (field 6 of its stat), None once it is gone."""
    try:
        return int((proc / "stat").read_text().rsplit(")", 1)[1].split()[3])
    except (OSError, IndexError, ValueError):
        return None
