"""Seeded fuzz loop over data mutations and config values: every case is a clean stop (one `error:` line,
exit 2, no FINISHED run) or a finite, plausible result; never a traceback, never a non-finite FINISHED run."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest
from conftest import call_main, quick_drift
from helpers import runs_in

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.layout import COLUMNS, DEFAULT_CHECKS, GROUPS, PERIOD, csv_path
from dvl_deeponet.errors import DataError

SEED = 20261214
LOADER_CASES = 80  # data mutations through the loader (fast: one trajectory each)
RUN_CASES = 10  # data mutations through the entry point (a 1-epoch run each)
CONFIG_CASES = 16  # config values through the entry point
TRAJECTORIES = range(1, 14)
ABSURD = ["1e30", "-1e30", "1e6", "-4e4", "nan", "inf", "-inf", "", "abc", "1e-300", "0x10"]


def mutate(lines: list[str], sensor: str, rng: random.Random) -> tuple[str, list[str]]:
    """One random damage to a CSV file's lines (header first): what it did and the new lines."""
    header, rows = lines[0], lines[1:]
    n = len(rows)
    kind = rng.choice(["drop_block", "absurd_cell", "scaled_cell", "repeat_time", "swap_rows", "truncate",
                       "duplicate_row", "shift_time", "scale_column", "drop_column", "blank_line", "trim_ends",
                       "trim_ends"])
    i = rng.randrange(1, n - 1)
    cells = [r.split(",") for r in rows]
    col = rng.randrange(1, len(COLUMNS[sensor]))
    if kind == "drop_block":
        size = rng.choice([1, 2, 5, 200, 1000] if sensor == "IMU" else [1, 2, 5])
        rows = rows[:i] + rows[i + size:]
    elif kind == "absurd_cell":
        cells[i][col] = rng.choice(ABSURD)
    elif kind == "scaled_cell":
        cells[i][col] = repr(float(cells[i][col]) * rng.choice([1e3, -1e3, 1e8, 50.0]))
    elif kind == "repeat_time":
        cells[i][0] = cells[i - 1][0]
    elif kind == "swap_rows":
        cells[i], cells[i + 1] = cells[i + 1], cells[i]
    elif kind == "truncate":
        rows = rows[: rng.choice([0, 1, n // 2])]
    elif kind == "duplicate_row":
        rows = rows[: i + 1] + rows[i:]
    elif kind == "trim_ends":  # the first or last seconds missing: the file no longer spans the others
        size = round(rng.choice([0.3, 1.0, 3.0, 40.0]) / PERIOD[sensor])
        rows = rows[size:] if rng.random() < 0.5 else rows[:-size] if size else rows
    elif kind == "shift_time":
        offset = rng.choice([-30.0, -0.6, 0.3, 5.0, 120.0])
        for c in cells:
            c[0] = repr(float(c[0]) + offset)
    elif kind == "scale_column":
        factor = rng.choice([0.0, -1.0, 1e3, 1e-6])
        for c in cells:
            c[col] = repr(float(c[col]) * factor)
    elif kind == "drop_column":
        header = ",".join(h for j, h in enumerate(header.split(",")) if j != col)
        cells = [[v for j, v in enumerate(c) if j != col] for c in cells]
    elif kind == "blank_line":
        rows = rows[:i] + ["", ",,,"] + rows[i:]
    if kind in ("absurd_cell", "scaled_cell", "repeat_time", "swap_rows", "shift_time", "scale_column",
                "drop_column"):
        rows = [",".join(c) for c in cells]
    return f"{kind} {sensor} row {i} col {col}", [header, *rows]


def damaged_root(real: Path, tmp: Path, traj: int, rng: random.Random) -> tuple[str, Path, Path]:
    """A data root of links to the real files, one file of trajectory `traj` damaged: (what, root, the file)."""
    root = tmp / "akit"
    for i in TRAJECTORIES:
        (root / f"Trajectory{i}").mkdir(parents=True)
        for sensor in COLUMNS:
            link = csv_path(root, i, sensor)
            link.symlink_to(csv_path(real, i, sensor))
    sensor = rng.choice(["DVL", "GT", "IMU", "DVL", "GT"])  # the small files more often: the IMU file is slow
    path = csv_path(root, traj, sensor)
    lines = path.read_text().splitlines()
    what, lines = mutate(lines, sensor, rng)
    path.unlink()
    path.write_text("\n".join(lines) + "\n")
    return what, root, path


def assert_checked(traj) -> None:
    """What a loaded trajectory promises: finite, plausible, time ordered, GT and IMU spanning the DVL span
    (to within half a DVL interval and one IMU period), every DVL interval has IMU samples."""
    for sensor, array in (("DVL", traj.dvl), ("IMU", traj.imu), ("GT", traj.gt)):
        assert np.isfinite(array).all(), sensor
        assert (np.diff(array[:, 0]) > 0).all(), sensor
        for j, group in enumerate(GROUPS[sensor]):
            if group is not None:
                assert np.abs(array[:, j]).max() <= DEFAULT_CHECKS["ranges"][group], (sensor, j)
    dvl_t, gt_t, imu_t = traj.dvl[:, 0], traj.gt[:, 0], traj.imu[:, 0]
    assert gt_t[0] <= dvl_t[0] + 0.5 and gt_t[-1] >= dvl_t[-1] - 0.5, (gt_t[[0, -1]], dvl_t[[0, -1]])
    assert imu_t[0] <= dvl_t[0] + 0.01 and imu_t[-1] >= dvl_t[-1] - 0.01, (imu_t[[0, -1]], dvl_t[[0, -1]])
    assert np.isfinite(traj.imu_mean()).all() and np.isfinite(traj.imu_raw()).all()


@pytest.mark.parametrize("case", range(LOADER_CASES))
def test_loader_fuzz(akit_root, tmp_path, case):
    rng = random.Random(SEED + case)
    traj = rng.choice(TRAJECTORIES)
    what, root, path = damaged_root(akit_root, tmp_path, traj, rng)
    try:
        loaded = load_trajectory(root, traj, tmp_path / "cache")
    except DataError as err:
        assert str(path) in str(err) and "\n" not in str(err), (what, str(err))
        return
    assert_checked(loaded)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """One MLflow store for every case (a new SQLite store costs seconds of schema migrations)."""
    return f"sqlite:///{tmp_path_factory.mktemp('fuzz-store')}/mlflow.db"


def run(store: str, akit_root: Path, parse_cache: Path, tmp: Path, capsys, *overrides: str):
    """A 1-epoch run of the entry point in `tmp` into `store`: (exit code, stderr, the runs it added)."""
    before = {r.info.run_id for r in runs_in(store)}
    capsys.readouterr()  # only the run's own output: (a new store's first use logs, maybe via a stale handler)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)
        code = call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                          f"logger.mlflow.tracking_uri={store}", f"hydra.run.dir={tmp}/outputs", "trainer.max_epochs=1",
                          "trainer.enable_progress_bar=false", *quick_drift(1), *overrides])
    return code, capsys.readouterr().err, [r for r in runs_in(store) if r.info.run_id not in before]


def outcome(code: int, err: str, runs: list) -> str:
    """'stop' or 'result'; fails on anything else (a traceback, a FINISHED run with a non-finite number)."""
    assert "Traceback" not in err, err[-3000:]
    if code == 2:
        assert [line for line in err.splitlines() if line.startswith("error: ")], err[-2000:]
        assert all(r.info.status != "FINISHED" for r in runs)
        return "stop"
    assert code == 0, err[-3000:]
    [run] = runs
    assert run.info.status == "FINISHED"
    metrics = run.data.metrics
    assert metrics and all(math.isfinite(v) for v in metrics.values()), metrics
    assert metrics["test/vrmse"] < 10.0 and metrics["val/vrmse_best"] < 10.0
    return "result"


@pytest.mark.parametrize("case", range(RUN_CASES))
def test_run_fuzz_data(store, akit_root, parse_cache, tmp_path, capsys, case):
    rng = random.Random(SEED + 1000 + case)
    what, root, _ = damaged_root(akit_root, tmp_path, rng.choice(TRAJECTORIES), rng)
    outcome(*run(store, root, parse_cache, tmp_path, capsys))


# Values per option, good and bad, drawn two at a time.
CONFIG_VALUES = {
    "data.window": [0, -1, 1, 3, 20, 21, 2.5, "abc"],
    "data.batch_size": [0, 16, 64, -3, 1.5],  # 1 is valid too, but trains 128 times as many steps
    "data.eval_from": [-1, 0, 19, 1000],
    "data.noise.sigma": [-0.1, 0, 0.042, "nan", "inf", 1e9],
    "data.noise.scale": ["nan", 0.5, -2],
    "data.noise.seed": [-1, 0, 3, 1.5],
    "data.outage.every": [0, 1, 3, -1],
    "data.outage.max_missing": [0, 1, 2, 3, 4, 5],
    "variant": ["I", "II", "III"],
    "data.beam_angle_deg": [0, 90, 20, -5, "nan", 45],
    "data.checks.ranges.acc": [0, -1, 1.0, "nan", 100],
    "data.checks.max_gap_s.IMU": [0.001, 0.05, -1],
    "model.optimizer.lr": [-1, 0, 1e-3, 1e12, "nan"],
    "model.loss.lambda_ls": [-1, 0, "nan", 1e30],
    "trainer.max_epochs": [-1, 0, 1, 1.5],
    "seed": [-1, 0, 4294967296, "x"],
    "threads": [0, 1, 2, -1],
    "flush_denormal": ["true", "false", "yes", 0],
    "model.estimator.p": [0, -4, 8],
    "model.estimator.branch_channels": ["[8,8]", "[]", "[-1,4]"],
}


@pytest.mark.parametrize("case", range(CONFIG_CASES))
def test_run_fuzz_config(store, akit_root, parse_cache, tmp_path, capsys, case):
    rng = random.Random(SEED + 2000 + case)
    keys = rng.sample(sorted(CONFIG_VALUES), 2)
    overrides = [f"{key}={rng.choice(CONFIG_VALUES[key])}" for key in keys]
    outcome(*run(store, akit_root, parse_cache, tmp_path, capsys, *overrides))
