"""Start-up: the commands that do no work answer without loading torch, pandas or Lightning."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("torch", "pandas", "lightning", "mlflow")
PROBE = """
import contextlib, io, sys
from dvl_deeponet.predict import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    code = main(sys.argv[1:])
print(code, *sorted(m for m in {heavy} if m in sys.modules))
"""
# A Hydra command as `python -m` runs it: it returns after --help or --cfg; a bad override is one `error:` line
# and exit status 2 (dvl_deeponet.cli.edge.run_entry) where the command is wrapped, Hydra's traceback and 1 where not.
HYDRA_PROBE = """
import contextlib, io, runpy, sys
module, sys.argv = sys.argv[1], sys.argv[1:]
code = 0
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as stop:
        code = stop.code
print(code, *sorted(m for m in {heavy} if m in sys.modules))
"""
BAD_OVERRIDE = {"dvl_deeponet.run": 2, "dvl_deeponet.report": 2}


def probe(code: str, *argv: str) -> list[str]:
    """What `code` prints in a fresh interpreter (this test process has imported everything already)."""
    return subprocess.run([sys.executable, "-c", code.format(heavy=HEAVY), *argv], capture_output=True, text=True,
                          check=True).stdout.split()


@pytest.mark.parametrize(("argv", "code"), [(["--help"], 0), (["input=x"], 2), (["nonsense"], 2)])
def test_predict_answers_help_and_bad_arguments_without_the_heavy_imports(argv, code):
    assert probe(PROBE, *argv) == [str(code)]


@pytest.mark.parametrize("module", ["dvl_deeponet.run", "dvl_deeponet.report"])
@pytest.mark.parametrize("argv", [["--help"], ["--cfg", "job"], ["nonsense=1"], ["split=S9"], ["data.root=/a", "b"]])
def test_hydra_commands_answer_help_config_and_bad_overrides_without_the_heavy_imports(module, argv):
    code = 0 if argv[0].startswith("--") else BAD_OVERRIDE[module]
    assert probe(HYDRA_PROBE, module, *argv) == [str(code)]


# A whole run as `python -m dvl_deeponet.run` makes it, then what it imported.
RUN_PROBE = """
import runpy, sys
sys.argv = ["dvl_deeponet.run", *sys.argv[1:]]
code = 0
try:
    runpy.run_module("dvl_deeponet.run", run_name="__main__", alter_sys=True)
except SystemExit as stop:
    code = stop.code
print(code, *sorted(m for m in {heavy} if m in sys.modules))
"""


@pytest.mark.slow
@pytest.mark.parametrize("model", ["ls", "kf", "ls_calibrated", "ins"])
def test_a_model_based_run_imports_no_lightning(model, akit_root, parse_cache, tmp_path):
    """Nothing to fit: scored, tested and logged (its MLflow model too) without Lightning."""
    argv = [f"model={model}", "split=S1", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
            f"logger.mlflow.tracking_uri=sqlite:///{tmp_path}/mlflow.db", f"hydra.run.dir={tmp_path}/run",
            "data.drift_draws=1", "trainer.enable_progress_bar=false"]
    out = subprocess.run([sys.executable, "-c", RUN_PROBE.format(heavy=HEAVY), *argv], capture_output=True,
                         text=True, check=True).stdout
    assert out.splitlines()[-1].split() == ["0", "mlflow", "pandas", "torch"], out[-2000:]
