"""The install takes what it needs: the default dependencies serve a run, a study, the report, predict and the MLflow
UI; the cluster launchers, the search and the ONNX export are extras, which [all] and [dev] take whole."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest
from hydra.errors import MissingConfigException
from packaging.requirements import Requirement

from dvl_deeponet.cli.extras import EXTRAS, missing, missing_extra_message

tomllib = pytest.importorskip("tomllib")  # Python 3.11 on: pyproject.toml is read as the build reads it
REPO = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
OPTIONAL = PROJECT["optional-dependencies"]
# what only an extra may bring: the plugins and the libraries behind them
NOT_DEFAULT = {"hydra-ray-launcher", "ray", "hydra-submitit-launcher", "submitit", "hydra-optuna-sweeper", "optuna",
               "onnx", "onnxscript", "onnxruntime"}


def names(requirements: list[str]) -> set[str]:
    return {Requirement(r).name.lower() for r in requirements}


def test_the_default_install_has_no_cluster_launcher_search_or_onnx():
    assert not names(PROJECT["dependencies"]) & NOT_DEFAULT
    assert "hydra-joblib-launcher" in names(PROJECT["dependencies"])  # make study's launcher (LAUNCHER in Makefile)


def test_every_optional_package_is_in_an_extra_and_all_and_dev_take_every_extra():
    extras = set(OPTIONAL) - {"all", "dev"}
    assert NOT_DEFAULT - {"ray", "submitit", "optuna"} <= set().union(*(names(OPTIONAL[e]) for e in extras))
    # the same requirements, not only the same names: [all] and [dev] repeat the extras' lists (pyproject.toml)
    assert set(OPTIONAL["all"]) == set().union(*(OPTIONAL[e] for e in extras))
    assert set(OPTIONAL["all"]) <= set(OPTIONAL["dev"])
    assert {"pytest", "pytest-xdist", "ruff", "import-linter", "mkdocs-material"} <= names(OPTIONAL["dev"])


def test_the_modules_of_each_extra_are_pyprojects_extras_and_installed_here():
    assert set(EXTRAS) == set(OPTIONAL) - {"all", "dev"}
    for extra in EXTRAS:
        assert missing(extra) is None, f"[dev] installs the extra {extra!r}: is its module named right?"


# A command as `python -m` runs it, with the modules of extras blocked as if not installed: Hydra's scan of its plugins
# skips a package whose entry in sys.modules is None, and an import of it fails.
BLOCKED = """
import runpy, sys
blocked, sys.argv = sys.argv[1], sys.argv[2:]
for name in filter(None, blocked.split(",")):
    sys.modules[name] = None
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


def without(blocked: tuple[str, ...], module: str, *argv: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCKED, ",".join(blocked), module, *argv], capture_output=True,
                          text=True, timeout=120, cwd=cwd, env=os.environ | {"PYTHONPATH": str(REPO)})


@pytest.mark.parametrize(("extra", "blocked", "argv", "line"), [
    ("ray", EXTRAS["ray"], ["-m", "hydra/launcher=ray"], "hydra/launcher=ray needs the extra 'ray'"),
    ("ray", ("ray",), ["-m", "hydra/launcher=ray"], "hydra/launcher=ray needs the extra 'ray'"),  # the plugin alone
    ("slurm", EXTRAS["slurm"], ["-m", "hydra/launcher=slurm"], "hydra/launcher=slurm needs the extra 'slurm'"),
    ("search", EXTRAS["search"], ["-m", "hparams_search=deeponet_optuna"],
     "hparams_search=deeponet_optuna needs the extra 'search'"),
])
def test_a_launcher_or_sweeper_of_a_missing_extra_is_one_line_and_writes_nothing(extra, blocked, argv, line, tmp_path):
    done = without(blocked, "dvl_deeponet.run", *argv, f"logger.mlflow.tracking_uri=sqlite:///{tmp_path}/mlflow.db",
                   f"hydra.sweep.dir={tmp_path}/multirun", cwd=tmp_path)
    assert done.stderr.strip().splitlines()[-1:] == [f"error: {line}: pip install -e \".[{extra}]\""], done.stderr
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())  # no sweep folder, no MLflow store, no sweep run


@pytest.mark.parametrize(("argv", "option"), [([], "formats=torchscript,onnx"), (["formats=onnx"], "formats=onnx")])
def test_an_onnx_export_without_the_extra_is_one_line_before_the_run_is_loaded(argv, option, tmp_path):
    done = without(EXTRAS["export"], "dvl_deeponet.export", "run_id=0123abcd", *argv,
                   f"tracking_uri=sqlite:///{tmp_path}/mlflow.db", cwd=tmp_path)
    assert done.stderr.strip().splitlines() == [f"error: {option} needs the extra 'export': pip install -e "
                                                '".[export]"; formats=torchscript exports without it'], done.stderr
    assert done.returncode == 2 and not list(tmp_path.iterdir())


def test_an_error_a_missing_extra_caused_names_the_option_as_given_or_the_module():
    composing = MissingConfigException("Could not find 'hydra/sweeper/optuna'", missing_cfg_file="hydra/sweeper/optuna")
    with mock.patch.dict(sys.modules, {"hydra_plugins.hydra_optuna_sweeper": None}):
        assert missing_extra_message(composing, ["-m", "hparams_search=deeponet_optuna", "seed=1"]).startswith(
            "hparams_search=deeponet_optuna needs the extra 'search'")
        assert missing_extra_message(composing, []).startswith("hydra/sweeper=optuna needs the extra 'search'")
    assert missing_extra_message(composing, []) is None  # installed: not the extra's fault
    try:
        raise RuntimeError("the storage") from ModuleNotFoundError("no optuna", name="optuna.storages")
    except RuntimeError as err:
        assert missing_extra_message(err, []) == ("no module optuna: it comes with the extra 'search': "
                                                  'pip install -e ".[search]"')
    assert missing_extra_message(ModuleNotFoundError("x", name="mlflow"), []) is None
