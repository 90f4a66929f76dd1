"""Physical plausibility of the IMU: an accelerometer in another unit than m/s^2 (g, cm/s^2, ft/s^2), with gravity
removed or all zeros stops with one line naming the file and the likely unit; a span too short to judge passes; every
real trajectory passes with a clear margin."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from dvl_deeponet.data.akit import load_trajectories, load_trajectory
from dvl_deeponet.data.layout import COLUMNS, DEFAULT_CHECKS, csv_path, resolve_checks
from dvl_deeponet.data.plausibility import STANDARD_GRAVITY, check_gravity
from dvl_deeponet.errors import ConfigError, DataError, InputError

GRAVITY = DEFAULT_CHECKS["gravity"]  # tolerance and min_span_s, as a run with the default checks passes them
ACC = slice(1, 4)  # the ACC X/Y/Z columns of an IMU file
# How each wrong input is made from the m/s^2 samples, and what the message must say it looks like.
WRONG = {
    "g": (lambda acc: acc / 9.80665, "looks like g: multiply by 9.80665 for m/s^2"),
    "cm/s^2": (lambda acc: acc * 100.0, "looks like cm/s^2 (Gal): multiply by 0.01 for m/s^2"),
    "ft/s^2": (lambda acc: acc / 0.3048, "looks like ft/s^2: multiply by 0.3048 for m/s^2"),
    # a 30 s straight stretch: the attitude barely moves, so gravity is each axis' mean
    "gravity removed": (lambda acc: acc - acc.mean(axis=0), "looks like gravity removed"),
    "zeros": (lambda acc: acc * 0.0, "looks like gravity removed (linear acceleration) or the wrong columns"),
}


def excerpt(akit_root: Path, root: Path, seconds: int) -> Path:
    """The first `seconds` s of trajectory 5 under root (DVL and GT at 1 Hz, the IMU at 100 Hz)."""
    (root / "Trajectory5").mkdir(parents=True)
    for sensor, rows in (("DVL", seconds + 1), ("IMU", 100 * (seconds + 1)), ("GT", seconds + 1)):
        lines = csv_path(akit_root, 5, sensor).read_text().splitlines(keepends=True)
        csv_path(root, 5, sensor).write_text("".join(lines[: rows + 1]))
    return root


def rewrite_acc(path: Path, convert) -> np.ndarray:
    """Replace the ACC columns of an IMU file by convert(acc); the new values."""
    header, *rows = path.read_text().splitlines()
    cells = [row.split(",") for row in rows]
    acc = convert(np.array([[float(c) for c in row[ACC]] for row in cells]))
    for row, values in zip(cells, acc, strict=True):
        row[ACC] = [repr(float(v)) for v in values]
    path.write_text("\n".join([header, *(",".join(row) for row in cells)]) + "\n")
    return acc


@pytest.mark.parametrize("unit", list(WRONG))
def test_an_accelerometer_not_in_m_s2_names_the_file_and_the_likely_unit(akit_root, tmp_path, unit):
    root = excerpt(akit_root, tmp_path / "akit", 30)
    path = csv_path(root, 5, "IMU")
    convert, looks = WRONG[unit]
    acc = rewrite_acc(path, convert)
    with pytest.raises(DataError) as err:
        load_trajectory(root, 5, tmp_path / "cache")
    message = str(err.value)
    columns = ", ".join(repr(c) for c in COLUMNS["IMU"][ACC])
    assert message.startswith(f"{path}: columns {columns}: median |acc| "
                              f"{np.median(np.linalg.norm(acc, axis=1)):.4g} over {len(acc)} samples")
    assert "(data.checks.gravity.tolerance)" in message and looks in message and "\n" not in message
    assert not (tmp_path / "cache").exists()  # nothing cached from a refused file


def test_a_span_too_short_to_judge_passes_and_is_judged_when_allowed(akit_root, tmp_path):
    """6 s of an accelerometer in g: shorter than data.checks.gravity.min_span_s, so not judged; judged (and
    refused) once the minimum is below its span."""
    root = excerpt(akit_root, tmp_path / "akit", 5)
    imu = csv_path(root, 5, "IMU")
    acc = rewrite_acc(imu, WRONG["g"][0])
    loaded = load_trajectory(root, 5, tmp_path / "cache")
    span = loaded.imu[-1, 0] - loaded.imu[0, 0]
    assert span < DEFAULT_CHECKS["gravity"]["min_span_s"]
    np.testing.assert_array_equal(loaded.imu[:, ACC], acc)
    with pytest.raises(DataError, match=r"looks like g: multiply by 9.80665"):
        load_trajectory(root, 5, tmp_path / "cache", {"gravity": {"min_span_s": span * 0.9}})


def test_every_real_trajectory_passes_with_a_clear_margin(akit_root, parse_cache):
    """The whole trajectory within a tenth of the tolerance of gravity, every window of the minimum span within half
    of it: a real recording is never refused, whatever stretch of it is judged."""
    gravity = DEFAULT_CHECKS["gravity"]
    for i, traj in load_trajectories(akit_root, range(1, 14), parse_cache).items():
        norm = np.linalg.norm(traj.imu[:, ACC], axis=1)
        assert abs(np.median(norm) - STANDARD_GRAVITY) < gravity["tolerance"] / 10, i
        window = int(round(gravity["min_span_s"] / np.median(np.diff(traj.imu[:, 0])))) + 1
        medians = np.median(sliding_window_view(norm, window)[::50], axis=1)
        assert np.abs(medians - STANDARD_GRAVITY).max() < gravity["tolerance"] / 2, i


@pytest.fixture(scope="module")
def real_acc(akit_root, tmp_path_factory) -> np.ndarray:
    """The raw accelerometer samples of trajectory 12 (m/s^2)."""
    root = tmp_path_factory.mktemp("akit")
    shutil.copytree(akit_root / "Trajectory12", root / "Trajectory12")
    return load_trajectory(root, 12, tmp_path_factory.mktemp("cache")).imu[:, ACC]


@pytest.mark.parametrize("unit", list(WRONG))
def test_the_inference_check_refuses_the_same_inputs_with_the_callers_error(real_acc, unit):
    """What the model-input table and the stream call: InputError, named as they name their fields."""
    convert, looks = WRONG[unit]
    where = "model input: columns acc_x, acc_y, acc_z"
    check_gravity(real_acc, where, span_s=400.0, **GRAVITY, error=InputError)  # as recorded: accepted
    with pytest.raises(InputError, match=rf"^{where}: median \|acc\| .*{re.escape(looks)}") as err:
        check_gravity(convert(real_acc), where, span_s=400.0, **GRAVITY, error=InputError)
    assert "\n" not in str(err.value)
    check_gravity(convert(real_acc[:500]), where, span_s=5.0, **GRAVITY, error=InputError)  # too short to judge


def test_a_few_absurd_samples_do_not_move_the_judgement(real_acc):
    """The median: three spikes of 1e30 among 40,000 samples leave it at gravity (their range check names them)."""
    spiked = real_acc.copy()
    spiked[[10, 2000, 30000], 2] = 1e30
    check_gravity(spiked, "spikes", span_s=400.0, **GRAVITY)
    with pytest.raises(DataError, match=r"^spikes: median \|acc\| 0 over"):
        check_gravity(spiked * 0.0, "spikes", span_s=400.0, **GRAVITY)


@pytest.mark.parametrize(("key", "value"), [("tolerance", 0.0), ("tolerance", float("nan")), ("min_span_s", -1.0)])
def test_a_gravity_check_option_out_of_range_is_named(key, value):
    with pytest.raises(ConfigError, match=rf"^data.checks.gravity.{key}={value:g}: expected a positive finite"):
        resolve_checks({"gravity": {key: value}})


def test_the_gravity_checks_from_the_command_line(compose_cfg):
    cfg = compose_cfg("data.checks.gravity.tolerance=2.5", "data.checks.gravity.min_span_s=30")
    assert resolve_checks(cfg.data.checks)["gravity"] == {"tolerance": 2.5, "min_span_s": 30.0}
