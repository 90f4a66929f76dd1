"""One time base: a trajectory's times are float64 seconds since its first DVL epoch from the file reader on, so
files on any clock (UNIX time ~1.7e9 s, a mission clock, a negative start) give the epochs, intervals, batches,
drift and model-based numbers of the same files at 0 s.

Every file of real trajectories is shifted in the A-KIT layout by adding the offset to the decimals as written
(the same recording on another clock); a second copy writes them as a float64 logger would (the clock rounded to
its float, so equal only to that rounding). Every copy, the unshifted reference (offset 0) too, is written with
LF line ends (the real files have CRLF): the loader knows the original release (and fixes its GT headers) by the
files' git blob ids, which a copy on another clock cannot have, so the reference is a copy of unknown release too."""

from __future__ import annotations

from decimal import Decimal, localcontext
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import open_dict

from dvl_deeponet.data import akit
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.batch import elapsed
from dvl_deeponet.data.csvfile import read_table
from dvl_deeponet.data.datamodule import AkitDataModule
from dvl_deeponet.data.layout import COLUMNS, csv_path
from dvl_deeponet.models.least_squares import LeastSquares
from dvl_deeponet.scoring import navigation
from dvl_deeponet.scoring.drift import drift_table, integrate
from dvl_deeponet.scoring.predictions import PRED, prediction_table

SPLIT = {"train": [1], "val": [5], "test": [4]}
IDS = [1, 5, 4]
OFFSETS = {"unix": "1700000000", "1e6": "1000000", "negative start": "-5000.25"}


def shift_files(real: Path, root: Path, traj: int, shift) -> None:
    """Trajectory `traj` of `real` under root with every time cell rewritten as shift(cell text)."""
    (root / f"Trajectory{traj}").mkdir(parents=True)
    for sensor in COLUMNS:
        header, *rows = csv_path(real, traj, sensor).read_text().splitlines()
        cells = [row.split(",", 1) for row in rows]
        lines = [header, *(f"{shift(t)},{rest}" for t, rest in cells)]
        csv_path(root, traj, sensor).write_bytes("".join(f"{line}\n" for line in lines).encode())


def decimal_shift(offset: str):
    def shift(cell: str) -> str:
        with localcontext(prec=60):
            return str(Decimal(cell) + Decimal(offset))

    return shift


@pytest.fixture(scope="module")
def roots(akit_root, tmp_path_factory) -> dict[str, Path]:
    """{'real': the unshifted copy, offset name: its decimal-shifted copy}."""
    base = tmp_path_factory.mktemp("clocks")
    found = {}
    for name, offset in {"real": "0", **OFFSETS}.items():
        found[name] = base / name.replace(" ", "-")
        for i in IDS:
            shift_files(akit_root, found[name], i, decimal_shift(offset))
    return found


@pytest.fixture(scope="module")
def real(roots, tmp_path_factory):
    return {i: load_trajectory(roots["real"], i, tmp_path_factory.mktemp("cache")) for i in IDS}


def assert_same_trajectory(a: akit.Trajectory, b: akit.Trajectory) -> None:
    for name in ("dvl", "imu", "gt"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for interval in ("previous", "authors"):
        np.testing.assert_array_equal(a.imu_mean(interval), b.imu_mean(interval), err_msg=interval)
    for x, y in zip(a.intervals(), b.intervals(), strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.imu_raw(), b.imu_raw())


def test_time_cells_are_subtracted_as_written(tmp_path):
    """Times 3e-14 s apart at 1.7e9 s (float64 spacing there: 2.4e-7 s) keep their order; 0 stays exactly 0."""
    path = tmp_path / "t.csv"
    cells = ["1700000000.0", "1700000001.0025062656641603", "1700000133.33333333333331", "1700000133.33333333333334"]
    path.write_text("Time [s],x\n" + "".join(f"{c},1\n" for c in cells))
    table = read_table(path, ["Time [s]", "x"])
    relative = table.relative(table.times[0], float(table.values[0, 0]))[:, 0]
    expected = [0.0, 1.0025062656641603, 133.33333333333331, 133.33333333333334]
    assert relative.dtype == np.float64 and relative.tolist() == expected
    assert len(np.unique(table.values[:, 0])) == 3  # as float64 on the file's clock, the last two are one time


@pytest.mark.parametrize("clock", list(OFFSETS))
def test_parsed_epochs_and_intervals_are_the_unshifted_ones(roots, real, tmp_path, clock):
    for i in IDS:
        shifted = load_trajectory(roots[clock], i, tmp_path / "cache")
        assert shifted.origin == float(OFFSETS[clock]) and real[i].origin == 0.0
        assert shifted.release == real[i].release == "unknown"
        assert_same_trajectory(shifted, real[i])
        assert shifted.t.dtype == np.float64 and len(np.unique(shifted.t)) == len(shifted.t)


def test_a_cached_trajectory_keeps_its_time_base(roots, real, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    parsed = load_trajectory(roots["unix"], 4, cache)
    monkeypatch.setattr(akit, "read_csv", lambda *a: pytest.fail("expected the cache entry"))
    cached = load_trajectory(roots["unix"], 4, cache)
    assert cached.origin == parsed.origin == 1.7e9
    assert_same_trajectory(cached, real[4])


def test_an_error_on_another_clock_says_which_times_it_shows(roots, real, tmp_path):
    """A gap is shown in s since the first DVL epoch, with that epoch on the files' clock beside it."""
    root = tmp_path / "akit"
    (root / "Trajectory4").mkdir(parents=True)
    for sensor in COLUMNS:
        lines = csv_path(roots["unix"], 4, sensor).read_text().splitlines()
        if sensor == "IMU":
            lines = lines[:20_001] + lines[20_201:]  # data rows 20000..20199 dropped: 2 s without IMU samples
        csv_path(root, 4, sensor).write_text("\n".join(lines) + "\n")
    with pytest.raises(akit.DataError) as err:
        load_trajectory(root, 4, tmp_path / "cache")
    message, t = str(err.value), real[4].imu[:, 0]
    assert f"a gap of {t[20_200] - t[19_999]:.4g} s without samples from t = {t[19_999]:.3f} s to {t[20_200]:.3f} s" \
        in message
    assert message.endswith("(times in s since the first DVL epoch, 1700000000.0 s on the files' clock)")


def data_module(root: Path, cache: Path) -> AkitDataModule:
    dm = AkitDataModule(split=SPLIT, root=str(root), cache_dir=str(cache), drift_draws=2)
    dm.setup()
    return dm


@pytest.fixture(scope="module")
def real_module(roots, tmp_path_factory) -> AkitDataModule:
    return data_module(roots["real"], tmp_path_factory.mktemp("cache"))


def assert_same_samples(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name].dtype == b[name].dtype and torch.equal(a[name], b[name]), name


def ls_numbers(dm: AkitDataModule) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """Least squares through the data module: the test drift table, the drift score's table, test VRMSE."""
    ls = LeastSquares(dm.beam_angle_deg, dm.azimuths_deg)
    samples = dm.samples["test"]
    with torch.no_grad():
        v_hat = ls(samples).double().numpy()
    table = prediction_table(samples["traj"].numpy(), samples["t"].numpy(), samples["v"].double().numpy(), v_hat,
                             samples["mask"][:, -1].numpy())
    gts = {i: traj.gt for i, traj in dm.trajectories.items()}
    vrmse = float(np.sqrt(((table[PRED].to_numpy() - samples["v"].double().numpy()) ** 2).sum(axis=1).mean()))
    draws = navigation.draw_predictions(ls, dm)
    return drift_table(table, gts), navigation.navigation_table(draws), vrmse


@pytest.mark.parametrize("clock", list(OFFSETS))
def test_batches_drift_and_least_squares_are_the_unshifted_ones(roots, real_module, tmp_path, clock):
    dm = data_module(roots[clock], tmp_path / "cache")
    assert dm.normalizer.state_dict() == real_module.normalizer.state_dict()
    for subset in ("train", "val", "test"):
        assert_same_samples(dm.samples[subset], real_module.samples[subset])
    assert_same_samples(dm.draw_samples("test", 1), real_module.draw_samples("test", 1))
    t = dm.samples["test"]["t"]
    assert t.dtype == torch.float64 and len(torch.unique(t)) == len(t)  # one test trajectory: a time per epoch
    drift, nav, vrmse = ls_numbers(dm)
    real_drift, real_nav, real_vrmse = ls_numbers(real_module)
    assert vrmse == real_vrmse
    pd.testing.assert_frame_equal(drift, real_drift, check_exact=True)
    pd.testing.assert_frame_equal(nav, real_nav, check_exact=True)
    assert drift.loc[4, "drift_final_m"] > 0 and drift.loc[4, "distance_m"] > 100  # a trajectory was integrated


def test_a_clock_written_as_float64_differs_only_by_its_rounding(akit_root, real_module, tmp_path):
    """A logger writing float64 UNIX times rounds them to 2.4e-7 s: the epochs are the unshifted ones to that
    rounding, and so are least squares' drift and VRMSE."""
    root = tmp_path / "float-clock"
    for i in IDS:
        shift_files(akit_root, root, i, lambda cell: repr(float(cell) + 1.7e9))
    spacing = np.spacing(1.7e9)
    for i in IDS:
        loaded = load_trajectory(root, i, tmp_path / "cache")
        for name in ("dvl", "imu", "gt"):
            a, b = getattr(loaded, name), getattr(real_module.trajectories[i], name)
            np.testing.assert_allclose(a[:, 0], b[:, 0], rtol=0, atol=spacing)
            np.testing.assert_array_equal(a[:, 1:], b[:, 1:])
    dm = data_module(root, tmp_path / "cache")
    drift, nav, vrmse = ls_numbers(dm)
    real_drift, real_nav, real_vrmse = ls_numbers(real_module)
    assert vrmse == pytest.approx(real_vrmse, rel=1e-6)
    pd.testing.assert_frame_equal(drift, real_drift, rtol=1e-5)
    pd.testing.assert_frame_equal(nav, real_nav, rtol=1e-5)


def run_config(compose_cfg, *overrides: str):
    from dvl_deeponet.inference.loading import resolved

    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return resolved(cfg)


@pytest.mark.parametrize("clock", ["unix", "negative start"])
def test_predicting_a_shifted_trajectory_gives_the_unshifted_table(compose_cfg, roots, real, tmp_path, clock):
    from dvl_deeponet.inference.loading import TrainedEstimator

    trained = TrainedEstimator.from_config(run_config(compose_cfg, "model=ls"))
    shifted = load_trajectory(roots[clock], 4, tmp_path / "cache")
    frame = trained.predict_trajectory(shifted)
    pd.testing.assert_frame_equal(frame, trained.predict_trajectory(real[4]), check_exact=True)
    np.testing.assert_array_equal(frame["t"], real[4].t)  # on the files' clock: shifted.origin + t
    assert shifted.origin == float(OFFSETS[clock])


def test_float32_times_are_refused_where_they_are_differenced():
    t = np.arange(10, dtype=np.float64) + 1.7e9
    with pytest.raises(TypeError, match="float32"):
        integrate(t.astype(np.float32), np.ones(10))
    with pytest.raises(TypeError, match="float32"):
        elapsed(t.astype(np.float32), 1.7e9)
    np.testing.assert_array_equal(integrate(t, np.ones(10)), np.arange(10.0))
    np.testing.assert_array_equal(elapsed(t, 1.7e9), np.arange(10.0))
