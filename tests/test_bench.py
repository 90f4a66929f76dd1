"""experiments/bench_overhead.py and bench_floor.py run end to end and print what they promise (no timing is
asserted)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def bench(script: str, tmp_path: Path, *args: str) -> str:
    """What experiments/<script> prints; its failure shows what it wrote to stderr."""
    done = subprocess.run([sys.executable, str(EXPERIMENTS / script), *args], capture_output=True, text=True,
                          cwd=tmp_path, env=os.environ | {"PYTHONPATH": str(EXPERIMENTS.parent)})
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_the_overhead_benchmark_prints_both_ratios_and_the_breakdown(akit_root, parse_cache, tmp_path):
    out = bench("bench_overhead.py", tmp_path, "--epochs", "1", "--members", "2", f"data.root={akit_root}",
                f"data.cache_dir={parse_cache}")
    assert "ratio framework / plain, one run" in out and "ratio 2 vectorized / (2 x plain)" in out
    for part in ("start-up: import dvl_deeponet.training.job", "data", "Lightning, validation, logging",
                 "checkpoint writes", "MLflow calls", "MLflow model", "artifacts", "figures", "other threads' CPU"):
        assert part in out, part
    [members] = [line for line in out.splitlines() if line.startswith("framework, 2 seeds vectorized")]
    assert len(members.split("test VRMSE ")[1].split(", ")) == 2  # a test VRMSE per member


def test_the_floor_benchmark_times_the_jobs_a_study_trains(akit_root, parse_cache, tmp_path):
    """dvl_only with 2 seeds: LS and KF train nothing, and each learned estimator is one job whose 2 seeds are one
    vectorized model, timed beside its one-seed step; the totals and the two-process floor are printed."""
    out = bench("bench_floor.py", tmp_path, "--steps", "1", "--probe-seconds", "0.2", "--studies", "dvl_only",
                # 10 epochs: what a job's compute is computed for (from the timed step), none is trained; at 1 the
                # smallest job's compute rounds to 0.0 s on a fast machine
                "seeds=2", "trainer.max_epochs=10", f"data.root={akit_root}", f"data.cache_dir={parse_cache}")
    rows = {line.split()[1]: line.split() for line in out.splitlines() if line.startswith("dvl_only ")}
    assert sorted(rows) == ["beamsnet_v2", "cnn", "deeponet"]  # no ls, no kf
    for row in rows.values():
        assert row[2] == "II" and row[4] == "2" and row[7] == "1", row  # variant, seeds vectorized, one job
        assert float(row[5]) > 0 and float(row[6]) > 0 and float(row[8]) > 0, row
    assert rows["beamsnet_v2"][3] == "4" and rows["deeponet"][3] == "2"  # its window, the default one
    assert "all of them, one process:" in out and "two processes at a time (make reproduce): throughput" in out
