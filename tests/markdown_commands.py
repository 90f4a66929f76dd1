"""The commands of README.md and of the docs pages (docs/, mkdocs.yml's nav): found, and run or checked.

A command is a line of a fenced ```bash block (a trailing backslash joins lines; `# ...` after two spaces is a
comment); a ```python block is run whole. A block that needs what a test cannot have says so on the line right
above it, `<!-- needs: cluster -->` or `<!-- needs: server -->` (NEEDS): it is not run, and a study in it is still
composed and checked. Every other command is run in one folder, in the order README.md then the pages give them,
with the ids the training commands printed in place of the placeholders (TRAINED). Some are shortened and say so:
- a training command gets TRAINING_QUICK appended (two epochs, one drift draw), the latency benchmark fewer steps
  and the main run to time (rather than a short run it would train itself);
- a study (a multirun, a make target that runs one, its report, the rescoring script) would take hours: each of
  its jobs' configs is composed from the overrides and checked as a run checks them (checks.py), a make target is
  expanded with `make -n`, the rescoring script parses its arguments;
- `make ui` and `make server` (on the folder's store) are started, must answer, and are stopped;
- the setup and the test commands are what `.ci/run` runs (tests/test_readme.py compares them), `mkdocs build`
  is what tests/test_docs.py runs, and the overhead benchmark what tests/test_bench.py runs (shortened).
A command shown twice runs once. A command none of these rules covers fails: a new kind of command needs a rule
here, or a marker.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import tomllib
import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from dvl_deeponet.config.checks import check_config

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("python", "python3", "make", "mlflow", "export", "mkdocs", "pip")
NEEDS = {"cluster": "a Ray or Slurm cluster", "server": "a running MLflow tracking server"}
TRAINING_QUICK = ["trainer.max_epochs=2", "data.drift_draws=1"]
BENCH_QUICK = ["--steps", "50", "--warmup", "5"]
RUN_ID = re.compile(r"MLflow run ([0-9a-f]{32}) ")
MODEL_ID = re.compile(r"its model: models:/(m-[0-9a-f]{32})")
# A placeholder for a run id (or its logged model's id) -> the overrides of the training command that printed it.
TRAINED = {"<run of seed 1>": "variant=III split=S2 seed=1", "<run>": "variant=III split=S2",
           "<DeepONet-I run>": "variant=I split=S1", "<model id>": "model of variant=III split=S2"}
ONE_TRAJECTORY = "<a folder with one trajectory>"
FENCE = re.compile(r"^```(\w*)\s*$")
MARKER = re.compile(r"^<!--\s*needs:\s*([\w-]+)\s*-->$")


@dataclass
class Block:
    """One code block: where it is, its kind ('shell', 'python' or another fence's language), its commands (shell:
    one a line, continuation lines joined) or lines, and what it needs (NEEDS' key, None: nothing)."""

    path: str
    line: int
    kind: str
    lines: list[str]
    needs: str | None

    @property
    def where(self) -> str:
        return f"{self.path}:{self.line}"


def pages() -> list[str]:
    """README.md, then the docs pages in the site's order (mkdocs.yml's nav), as paths from the repository's root."""
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    return ["README.md", *(f"docs/{page}" for entry in nav for page in entry.values())]


def code_blocks(path: str) -> list[Block]:
    """Every fenced block of one Markdown file (path from the repository's root)."""
    lines, blocks, i = (ROOT / path).read_text().splitlines(), [], 0
    while i < len(lines):
        fence = FENCE.match(lines[i])
        if not fence:
            i += 1
            continue
        end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
        language = fence.group(1) or "text"
        before = next((lines[j].strip() for j in range(i - 1, -1, -1) if lines[j].strip()), "")
        marker = MARKER.match(before)
        body = lines[i + 1:end]
        if language in ("bash", "sh", "shell"):
            text = "\n".join(body).replace("\\\n", " ")
            blocks.append(Block(path, i + 1, "shell", [c for c in text.splitlines() if c.strip()],
                                marker.group(1) if marker else None))
        else:
            blocks.append(Block(path, i + 1, "python" if language == "python" else language, body,
                                marker.group(1) if marker else None))
        i = end + 1
    return blocks


def indented_commands(path: str) -> list[int]:
    """Lines of indented (unfenced) code blocks that start with a command word: commands no test would see."""
    lines, found, fenced = (ROOT / path).read_text().splitlines(), [], False
    for i, line in enumerate(lines):
        if line.startswith("```"):
            fenced = not fenced
        elif (not fenced and line.startswith("    ") and i and not lines[i - 1].strip()
              and line.split()[0].startswith(COMMANDS)):
            found.append(i + 1)
    return found


def without_comment(line: str) -> str:
    """A command line without its trailing `# ...` comment (the pages align them after two or more spaces)."""
    return re.split(r"\s{2,}# ", line, maxsplit=1)[0].strip()


def commands_of(block: Block) -> list[str]:
    """The commands of a shell block, `a && b` split into its parts."""
    return [part.strip() for raw in block.lines for part in without_comment(raw).split(" && ")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Runner:
    """Runs the pages' commands in `folder` (module docstring), remembering the run ids they print."""

    def __init__(self, folder: Path, akit_root: Path, parse_cache: Path, compose_cfg):
        self.folder, self.akit_root, self.compose_cfg, self.ids, self.done = folder, akit_root, compose_cfg, {}, set()
        # This checkout's package, whatever an editable install elsewhere puts on the path (the folder is no checkout).
        path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
        self.env = os.environ | {"DVL_DEEPONET_DATA": str(akit_root), "PYTHONPATH": path}
        self.env.pop("MLFLOW_TRACKING_URI", None)  # the commands use the default store, ./mlflow.db
        self.cache = f"data.cache_dir={parse_cache}"
        self.studies, self.checked = 0, set()  # the job configs of the studies checked, and those studies
        self.ran: list[str] = []  # what ran, as "path:line command"
        self.marked: list[str] = []  # what was not run, as "path:line needs: ..."
        self.seconds: dict[str, float] = {}  # each command's time, run or checked, to find what is worth shortening

    def substitute(self, command: str) -> str:
        for placeholder, overrides in TRAINED.items():
            if placeholder in command:
                assert overrides in self.ids, f"{placeholder} is used before `run {overrides}` printed it"
                command = command.replace(placeholder, self.ids[overrides])
        if ONE_TRAJECTORY in command:
            one = self.folder / "one-trajectory"
            if not one.exists():
                shutil.copytree(self.akit_root / "Trajectory4", one / "Trajectory4")
            command = command.replace(ONE_TRAJECTORY, str(one))
        return command

    def shell(self, command: str, timeout: float = 600) -> str:
        """Run one command line with bash in the folder; its output (it must succeed)."""
        done = subprocess.run(["bash", "-c", command], cwd=self.folder, env=self.env, capture_output=True, text=True,
                              timeout=timeout)
        assert done.returncode == 0, f"{command}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        return done.stdout + done.stderr

    def block(self, block: Block) -> None:
        """Run (or check) every command of a block; a marked block's commands are checked only."""
        if block.kind == "python":
            code = self.substitute("\n".join(block.lines))
            output = self.shell(f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}")
            assert "v_pred_x" in output, f"{block.where}\n{output}"
            self.ran.append(f"{block.where} python")
            return
        if block.kind != "shell":
            return
        assert all(line.split()[0].startswith(COMMANDS) for line in block.lines), f"{block.where}: not a command"
        assert block.needs in (None, *NEEDS), f"{block.where}: unknown marker needs: {block.needs} ({', '.join(NEEDS)})"
        for command in commands_of(block):
            start = time.perf_counter()
            if block.needs:
                if command.startswith("python -m dvl_deeponet.run -m "):
                    self.studies += check_study(command, self.compose_cfg, self.checked)
                self.marked.append(f"{block.where} needs {block.needs}: {command}")
            elif command not in self.done:
                if self.run(command, block.where):
                    self.ran.append(f"{block.where} {command.split()[:3]}")
                self.done.add(command)
            self.seconds[f"{block.where} {command}"] = time.perf_counter() - start

    def run(self, command: str, where: str) -> bool:
        """Run (or for a study, check) one command as the module docstring says; False for what another test runs."""
        words = command.split()
        if words[0] == "export":
            assert words[1].startswith("DVL_DEEPONET_DATA="), f"{where}: {command!r}"
            return False  # the data folder: this test's environment holds the one the session found
        if words[:3] == ["pip", "install", "-e"] and words[3] not in (".", '".[dev]"'):
            extras = re.fullmatch(r'"\.\[([\w,]+)\]"', words[3])
            declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
            assert extras and set(extras.group(1).split(",")) <= set(declared), f"{where}: {command!r}: no such extra"
            return False  # an extra: what it installs and what asks for it, tests/test_extras.py
        if words[0] == "python3" or words[:2] == ["pip", "install"] or words[0] == ".":
            return False  # the setup: .ci/run runs it (test_the_setup_and_the_test_command_are_what_ci_runs)
        if command.startswith("python -m pytest"):
            return False  # the suite itself
        if words[:2] == ["mkdocs", "build"]:
            return False  # tests/test_docs.py builds the site
        if words[:2] == ["python", "experiments/bench_overhead.py"]:
            return False  # tests/test_bench.py runs it, shortened
        if words[:3] == ["python", "-m", "dvl_deeponet.run"] and "-m" in words[3:]:
            self.studies += check_study(command, self.compose_cfg, self.checked)
        elif words[:3] == ["python", "-m", "dvl_deeponet.run"] and not {"--help", "--cfg"} & set(words):
            self.train(command)
        elif words[:3] == ["python", "-m", "dvl_deeponet.report"] and not {"--help", "--cfg"} & set(words):
            self.shell(f"{command} --cfg job")  # a study's report needs the study's runs: composed only
        elif words[:2] in (["make", "ui"], ["make", "server"]):
            check_make_serves(self.folder, words[1])
        elif words[:2] == ["make", "help"]:
            assert "reproduce" in self.shell(f"make -f {ROOT / 'Makefile'} help")
        elif words[0] == "make":
            self.shell(f"make -n -f {ROOT / 'Makefile'} {' '.join(words[1:])}")
        elif words[:2] == ["python", "experiments/rescore.py"]:
            self.shell(f"python {ROOT}/experiments/rescore.py --help")  # needs the protocols study's runs
        elif words[:2] == ["python", "experiments/bench_latency.py"]:
            # Without a run of its own it trains a short one, as the main command did: it times the main run instead.
            main = [] if "--run-id" in words else ["--run-id", self.substitute("<run>"), "--tracking-uri",
                                                   f"sqlite:///{self.folder / 'mlflow.db'}"]
            output = self.shell(f"python {ROOT}/{self.substitute(' '.join(words[1:]))} {' '.join(BENCH_QUICK + main)}")
            assert "p99" in output, output
        elif (words[:3] in (["python", "-m", "dvl_deeponet.predict"], ["python", "-m", "dvl_deeponet.export"],
                            ["python", "-m", "dvl_deeponet.data.download"], ["python", "-m", "dvl_deeponet.run"],
                            ["python", "-m", "dvl_deeponet.report"], ["mlflow", "models", "predict"])):
            self.shell(self.substitute(command))  # as written (run and report: --help, --cfg job)
        else:
            raise AssertionError(f"{where}: no rule runs {command!r}: add one to tests/markdown_commands.py, or mark "
                                 f"its block with <!-- needs: ... --> ({', '.join(NEEDS)})")
        return True

    def train(self, command: str) -> None:
        output = self.shell(f"{command} {' '.join(TRAINING_QUICK)} {self.cache}")
        overrides = " ".join(command.split()[3:])
        self.ids[overrides] = RUN_ID.findall(output)[-1]
        self.ids[f"model of {overrides}"] = MODEL_ID.findall(output)[-1]


# Where a study's jobs run and log: a study checked once is checked again under another of these with its first job.
WHERE_JOBS_RUN = ("hydra/launcher=", "hydra.launcher.", "hydra.sweep.", "logger.mlflow.tracking_uri=")


def check_study(command: str, compose_cfg, checked: set | None = None) -> int:
    """Compose every job of a multirun command (its overrides, then its sweep's values, one job per value of each
    swept key and the first and last job) and check each as a run would; the number of configs checked. `checked`:
    the studies checked before (their overrides but WHERE_JOBS_RUN); one of them is composed only once more."""
    overrides = [a for a in shlex.split(command)[3:] if a != "-m"]
    fixed = [o for o in overrides if "," not in o]
    cfg = compose_cfg(*fixed)
    check_config(cfg)
    study = tuple(sorted(o for o in overrides if not o.startswith(WHERE_JOBS_RUN)))
    if "BasicSweeper" not in cfg.hydra.sweeper._target_ or study in (checked or ()):  # Optuna's: trials are drawn
        return 1
    if checked is not None:
        checked.add(study)
    axes = {str(k): str(v) for k, v in cfg.hydra.sweeper.params.items()}
    # a value on the command line replaces its key's axis, as Hydra's sweeper takes it (a sweep or one value)
    axes |= {k: v for k, v in (o.split("=", 1) for o in overrides if "=" in o) if "," in v or k in axes}
    [jobs] = BasicSweeper.split_arguments(
        OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in axes.items()]), None)
    chosen = {tuple(jobs[0]), tuple(jobs[-1])}
    for value in {o for job in jobs for o in job}:
        chosen.add(tuple(next(job for job in jobs if value in job)))
    for job in chosen:
        check_config(compose_cfg(*fixed, *job))
    return len(chosen)


def check_make_serves(folder: Path, target: str) -> None:
    """`make ui` / `make server` serve MLflow on their port; `make ui` with one worker and no job runner: a handful
    of processes, not 16."""
    port = free_port()
    # make server on the folder's store: a new one's schema takes MLflow ~20 s to create, and proves nothing more
    store = ["SERVER_DB=mlflow.db"] if target == "server" and (folder / "mlflow.db").is_file() else []
    server = subprocess.Popen(["make", "-f", str(ROOT / "Makefile"), target, f"PORT={port}", *store], cwd=folder,
                              start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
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
            raise AssertionError(f"make {target} did not serve within 120 s")
        if target == "ui":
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
