"""The house's rules: the import contracts of pyproject.toml hold (lint-imports), the paths that serve a vehicle or a
report load no Lightning, the configuration and the commands' edge load neither torch nor MLflow, and every module
stays small enough to read in one sitting."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "dvl_deeponet"
MAX_LINES = 400  # a module longer than this does more than one job
MAX_TOP_LEVEL = 8  # modules of dvl_deeponet/ beside its subpackages (__init__ aside)


def test_the_import_contracts_hold():
    code = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"
    done = subprocess.run([sys.executable, "-c", code, "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "broken" in done.stdout and " 0 broken" in done.stdout


def loaded(modules: list[str]) -> set[str]:
    """The top-level packages in sys.modules after a fresh interpreter imports `modules`."""
    code = f"import sys; import {', '.join(modules)}; print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}})))"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    return set(done.stdout.split())


def modules_of(package: str) -> list[str]:
    folder = PACKAGE / package
    return [f"dvl_deeponet.{package}.{p.stem}" for p in sorted(folder.glob("*.py")) if p.name != "__init__.py"]


@pytest.mark.parametrize("modules", [
    ["dvl_deeponet.inference", *modules_of("inference")], ["dvl_deeponet.report", "dvl_deeponet.report.compose"],
    ["dvl_deeponet.mlflow_model"], modules_of("scoring"), ["dvl_deeponet.data.inputs"],
], ids=["inference", "report", "mlflow_model", "scoring", "data.inputs"])
def test_what_serves_a_vehicle_or_a_report_loads_no_lightning(modules):
    assert "lightning" not in loaded(modules)


@pytest.mark.parametrize("package", ["config", "cli"])
def test_the_configuration_and_the_edge_load_neither_torch_nor_mlflow(package):
    assert not {"torch", "mlflow", "lightning"} & loaded(modules_of(package))


def test_every_module_is_short_and_the_top_level_holds_few():
    lines = {str(p.relative_to(REPO)): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    long = {path: n for path, n in lines.items() if n > MAX_LINES}
    assert long == {}, f"split them by concern (at most {MAX_LINES} lines a module)"
    top = sorted(p.name for p in PACKAGE.glob("*.py") if p.name != "__init__.py")
    assert len(top) <= MAX_TOP_LEVEL, top


def test_every_subpackage_says_what_it_owns():
    for init in PACKAGE.glob("*/__init__.py"):
        text = init.read_text().strip()
        assert text.startswith('"""') and len(text) > 40, f"{init.relative_to(REPO)}: a docstring of what it owns"
