"""Start-up: the commands that do no work answer without loading torch, pandas or Lightning (issue 14)."""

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


@pytest.mark.parametrize(("argv", "code"), [(["--help"], 0), (["input=x"], 2), (["nonsense"], 2)])
def test_predict_answers_help_and_bad_arguments_without_the_heavy_imports(argv, code):
    # A fresh interpreter: this test process has imported everything already.
    out = subprocess.run([sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(code)]
