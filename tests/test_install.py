"""A wheel of the project, installed into a fresh virtual environment, trains from a folder outside the repo."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from conftest import quick_drift
from helpers import runs_in
from packaging.requirements import Requirement

from dvl_deeponet.cli.extras import EXTRAS

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "dvl_deeponet", "conf")  # everything the build reads
SCRIPTS = ("dvl-run", "dvl-report", "dvl-predict", "dvl-export", "dvl-download")


def run(cmd: list, cwd: Path | None = None, timeout: float = 180) -> subprocess.CompletedProcess:
    """Run cmd without PYTHONPATH (nothing of the repo may leak in); fail with its output unless it exits 0."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd} exited {done.returncode}:\n{done.stdout}\n{done.stderr}"
    return done


def build_traces(root: Path = REPO) -> dict[str, int]:
    """What a setuptools build in `root` leaves: new top-level entries (build/, dist/, *.egg-info) and rewritten
    egg-info files, as {path: mtime in ns} (0 for a top-level entry)."""
    traces = {p.name: 0 for p in root.iterdir()}
    for info in root.glob("*.egg-info"):
        traces |= {p.relative_to(root).as_posix(): p.stat().st_mtime_ns for p in info.rglob("*")}
    return traces


@pytest.fixture(scope="module")
def build(tmp_path_factory) -> tuple[Path, dict[str, int], dict[str, int]]:
    """The project's wheel, built from a copy of the sources (its build/ and egg-info land in the copy), and the
    checkout's build traces before and after."""
    before = build_traces()
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(REPO / name, src / name)
    out = tmp_path_factory.mktemp("dist")
    # No build isolation: setuptools comes from this venv, so the build needs no index. cwd=src: nothing of the
    # build may resolve against the directory pytest runs in.
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", out, src], cwd=src)
    return next(out.glob("dvl_deeponet-*.whl")), before, build_traces()


@pytest.fixture(scope="module")
def wheel(build) -> Path:
    return build[0]


@pytest.fixture(scope="module")
def fresh(wheel, tmp_path_factory) -> Path:
    """A new venv holding only the wheel; torch & co come from this venv's site-packages through a .pth."""
    venv = tmp_path_factory.mktemp("fresh")
    run([sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q", wheel])
    site = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip())
    # A .pth line only extends sys.path: the .pth files found there are not run, so this venv's editable
    # install of dvl_deeponet (a .pth that installs a finder) stays invisible to the fresh one.
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return venv


def test_the_build_leaves_the_checkout_untouched(build):
    _, before, after = build
    assert after == before, "the wheel build wrote into the checkout: build it from a copy of the sources"


def test_wheel_holds_every_package_and_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = {p.relative_to(REPO).as_posix() for p in (REPO / "dvl_deeponet").rglob("__init__.py")}
    assert not packages - names, "add the missing packages to [tool.setuptools] packages in pyproject.toml"
    configs = {f"dvl_deeponet/conf/{p.relative_to(REPO / 'conf').as_posix()}" for p in (REPO / "conf").rglob("*.yaml")}
    assert len(configs) > 20 and not configs - names
    assert {"dvl_deeponet/conf/__init__.py", "dvl_deeponet/data/manifest.tsv"} <= names


def test_the_wheel_leaves_the_extras_out_of_the_default_install(wheel):
    """What pip reads from the wheel: no launcher of a cluster, search or ONNX package unless an extra is asked for,
    and [all] and [dev] take every extra."""
    archive = zipfile.ZipFile(wheel)
    metadata = archive.read(next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    fields = [line.split(": ", 1) for line in metadata.splitlines() if ": " in line]
    assert {v for k, v in fields if k == "Provides-Extra"} == {*EXTRAS, "all", "dev"}
    requires = [Requirement(v) for k, v in fields if k == "Requires-Dist"]

    def taken(extra: str | None) -> set[str]:
        return {r.name for r in requires if r.marker is None or (extra and r.marker.evaluate({"extra": extra}))}

    assert not taken(None) & {"hydra-ray-launcher", "hydra-submitit-launcher", "hydra-optuna-sweeper", "onnx",
                              "onnxscript", "onnxruntime"}
    assert all(taken(None) < taken(extra) <= taken("all") for extra in EXTRAS)
    assert taken("all") <= taken("dev") and {"pytest", "ruff", "mkdocs-material"} <= taken("dev")


def test_installed_scripts_point_at_the_mains(fresh, tmp_path):
    """Every console script calls what `python -m` of its module calls: its main, or for dvl-run main as a process
    of its own (run.cli). Read, not run: importing torch would cost seconds each."""
    for script in SCRIPTS:
        module = "dvl_deeponet.data.download" if script == "dvl-download" else f"dvl_deeponet.{script[4:]}"
        entry = "cli" if script == "dvl-run" else "main"
        assert f"from {module} import {entry}" in (fresh / "bin" / script).read_text()
    assert "dvl-download root=DIR" in run([fresh / "bin" / "dvl-download", "--help"], cwd=tmp_path).stdout


def test_fresh_install_trains_outside_the_repo(fresh, akit_root, parse_cache, tmp_path):
    code = "import dvl_deeponet, dvl_deeponet.conf; print(dvl_deeponet.__file__); print(dvl_deeponet.conf.__file__)"
    files = run([fresh / "bin" / "python", "-c", code], cwd=tmp_path).stdout.split()
    assert all(Path(f).resolve().is_relative_to(fresh.resolve()) for f in files), files  # not the repo's copy
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    run([fresh / "bin" / "dvl-run", "trainer.max_epochs=1", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
         f"logger.mlflow.tracking_uri={uri}", "trainer.enable_progress_bar=false", *quick_drift(1)], cwd=tmp_path,
        timeout=300)
    assert [r.info.status for r in runs_in(uri)] == ["FINISHED"]
