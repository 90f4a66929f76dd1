"""The install takes what it needs: the default dependencies serve a run, a study, the report, predict and the MLflow
UI; the cluster launchers, the search and the ONNX export are extras, which [all] and [dev] take whole."""

from __future__ import annotations

from pathlib import Path

import pytest
from packaging.requirements import Requirement

tomllib = pytest.importorskip("tomllib")  # Python 3.11 on: pyproject.toml is read as the build reads it
REPO = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
NAME = PROJECT["name"]
OPTIONAL = PROJECT["optional-dependencies"]
# what only an extra may bring: the plugins and the libraries behind them
NOT_DEFAULT = {"hydra-ray-launcher", "ray", "hydra-submitit-launcher", "submitit", "hydra-optuna-sweeper", "optuna",
               "onnx", "onnxscript", "onnxruntime"}


def names(requirements: list[str]) -> set[str]:
    return {Requirement(r).name.lower() for r in requirements}


def own_extras(requirements: list[str]) -> set[str]:
    """The extras of this project that a list of requirements takes (dvl-deeponet[a,b])."""
    return {e for r in map(Requirement, requirements) if r.name == NAME for e in r.extras}


def test_the_default_install_has_no_cluster_launcher_search_or_onnx():
    assert not names(PROJECT["dependencies"]) & NOT_DEFAULT
    assert "hydra-joblib-launcher" in names(PROJECT["dependencies"])  # make study's launcher (LAUNCHER in Makefile)


def test_every_optional_package_is_in_an_extra_and_all_and_dev_take_every_extra():
    extras = set(OPTIONAL) - {"all", "dev"}
    assert NOT_DEFAULT - {"ray", "submitit", "optuna"} <= set().union(*(names(OPTIONAL[e]) for e in extras))
    assert own_extras(OPTIONAL["all"]) == extras and names(OPTIONAL["all"]) == {NAME}
    assert own_extras(OPTIONAL["dev"]) == {"all"}
    assert {"pytest", "pytest-xdist", "ruff", "import-linter", "mkdocs-material"} <= names(OPTIONAL["dev"])
