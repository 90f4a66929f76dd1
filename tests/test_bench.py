"""experiments/bench_overhead.py runs end to end and prints what issue 14 asks of it (no timing is asserted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "experiments" / "bench_overhead.py"


def test_the_overhead_benchmark_prints_both_ratios_and_the_breakdown(akit_root, parse_cache, tmp_path):
    out = subprocess.run([sys.executable, str(BENCH), "--epochs", "1", "--members", "2", f"data.root={akit_root}",
                          f"data.cache_dir={parse_cache}"], capture_output=True, text=True, cwd=tmp_path,
                         env=os.environ | {"PYTHONPATH": str(BENCH.parents[1])}, check=True).stdout
    assert "ratio framework / plain, one run" in out and "ratio 2 vectorized / (2 x plain)" in out
    for part in ("start-up: import dvl_deeponet.run", "data", "Lightning, validation, logging",
                 "checkpoint writes", "MLflow calls", "MLflow model", "artifacts", "figures", "other threads' CPU"):
        assert part in out, part
    [members] = [line for line in out.splitlines() if line.startswith("framework, 2 seeds vectorized")]
    assert len(members.split("test VRMSE ")[1].split(", ")) == 2  # a test VRMSE per member
