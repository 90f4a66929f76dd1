"""Nothing silently wrong: gaps, implausible values, a bad parse cache and bad data.* options each stop with
one clear message (or give a correct result), on copies of the real A-KIT files."""

from __future__ import annotations

import logging
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import epoch_inputs
from omegaconf import OmegaConf

from dvl_deeponet.data import akit
from dvl_deeponet.data import cache as parse_cache_store
from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.datamodule import AkitDataModule
from dvl_deeponet.data.inputs import Normalizer, check_finite, make_samples
from dvl_deeponet.data.layout import COLUMNS, DEFAULT_CHECKS, csv_path
from dvl_deeponet.errors import ConfigError, DataError

S1 = {"train": [1, 6, 7, 8, 9, 10, 11, 12, 13], "val": [2, 3], "test": [4, 5]}


# --- helpers ----------------------------------------------------------------------------------------


def copy_trajectory(akit_root: Path, root: Path, traj: int, rows: dict[str, int] | None = None) -> Path:
    """Copy Trajectory<traj> under root (optionally only the first `rows[sensor]` data rows); returns root."""
    (root / f"Trajectory{traj}").mkdir(parents=True, exist_ok=True)
    for sensor in COLUMNS:
        src, dst = csv_path(akit_root, traj, sensor), csv_path(root, traj, sensor)
        if rows is None:
            shutil.copy(src, dst)
        else:
            lines = src.read_text().splitlines(keepends=True)
            dst.write_text("".join(lines[: rows[sensor] + 1]))
    return root


def edit_rows(path: Path, edit) -> None:
    """Rewrite a CSV file's data rows (the header stays): edit(list of lines) -> list of lines."""
    header, *rows = path.read_text().splitlines()
    path.write_text("\n".join([header, *edit(rows)]) + "\n")


def drop_rows(path: Path, start: int, stop: int) -> None:
    """Remove the data rows start..stop-1 (0-based; file row = index + 2)."""
    edit_rows(path, lambda rows: rows[:start] + rows[stop:])


def set_cell(path: Path, row: int, column: str, value: float) -> None:
    """Write `value` into one cell (row: 0-based data row; file row = row + 2)."""
    col = COLUMNS[path.name.split("_")[0]].index(column)

    def edit(rows):
        fields = rows[row].split(",")
        fields[col] = repr(float(value))
        rows[row] = ",".join(fields)
        return rows

    edit_rows(path, edit)


def column_values(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def assert_same(a: akit.Trajectory, b: akit.Trajectory) -> None:
    for name in ("dvl", "imu", "gt"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture
def full4(akit_root, tmp_path) -> Path:
    """A full copy of trajectory 4 (400 DVL epochs, 40,000 IMU samples)."""
    return copy_trajectory(akit_root, tmp_path / "akit", 4)


@pytest.fixture
def short5(akit_root, tmp_path) -> Path:
    """The first 30 s of trajectory 5: valid, and quick to parse many times."""
    return copy_trajectory(akit_root, tmp_path / "akit", 5, {"DVL": 31, "IMU": 3100, "GT": 31})


# --- 1. gaps ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("start", "n"), [(20_000, 200), (20_000, 5), (1_234, 1_000), (39_000, 150)])
def test_imu_gap_names_file_time_and_length(full4, tmp_path, start, n):
    path = csv_path(full4, 4, "IMU")
    t = column_values(path)[:, 0]
    drop_rows(path, start, start + n)
    with pytest.raises(DataError) as err:
        load_trajectory(full4, 4, tmp_path / "cache")
    message, gap = str(err.value), t[start + n] - t[start - 1]
    assert message.startswith(f"{path}: row {start + 1}, column 'Time [s]': a gap of {gap:.4g} s")
    assert f"from t = {t[start - 1]:.3f} s to {t[start + n]:.3f} s" in message
    assert "at most 0.05 s apart (change the limit with data.checks.max_gap_s.IMU)" in message
    assert not (tmp_path / "cache").exists()  # nothing cached from a bad file


def test_a_few_dropped_imu_samples_give_a_correct_run(full4, akit_root, tmp_path):
    path = csv_path(full4, 4, "IMU")
    drop_rows(path, 20_000, 20_003)  # a 0.04 s gap: within the limit
    traj = load_trajectory(full4, 4, tmp_path / "cache")
    imu = column_values(path)
    k = int(np.searchsorted(traj.t, imu[20_000, 0]))  # the DVL interval holding the gap
    rows = imu[(imu[:, 0] > traj.t[k - 1]) & (imu[:, 0] <= traj.t[k])]
    assert len(rows) < 100
    np.testing.assert_allclose(traj.imu_mean()[k], rows[:, 1:].mean(axis=0), rtol=1e-12)
    assert np.isfinite(traj.imu_mean()).all()


def test_dvl_interval_without_imu_sample(full4, tmp_path):
    """With the gap limit raised, a 2 s hole still stops: a DVL interval would average no sample (0/0)."""
    path = csv_path(full4, 4, "IMU")
    drop_rows(path, 20_000, 20_200)
    dvl_t = column_values(csv_path(full4, 4, "DVL"))[:, 0]
    imu_t = column_values(path)[:, 0]
    k = int(np.argmax((dvl_t[:-1] >= imu_t[19_999]) & (dvl_t[1:] < imu_t[20_000]))) + 1  # first empty interval
    with pytest.raises(DataError) as err:
        load_trajectory(full4, 4, tmp_path / "cache", {"max_gap_s": {"IMU": 5.0}})
    assert str(err.value) == (
        f"{path}: column 'Time [s]': no IMU sample in ({dvl_t[k - 1]:.3f}, {dvl_t[k]:.3f}] s, the interval of DVL "
        f"epoch row {k + 2} of {csv_path(full4, 4, 'DVL')}; expected at least one IMU sample per DVL interval")


def test_imu_missing_at_the_start(full4, tmp_path):
    path = csv_path(full4, 4, "IMU")
    drop_rows(path, 0, 200)
    with pytest.raises(DataError, match=r"IMU spans 2.000-400.000 s, expected it to cover the DVL span 0.000-400.000"):
        load_trajectory(full4, 4, tmp_path / "cache")


@pytest.mark.parametrize(("sensor", "start", "n"), [("DVL", 200, 1), ("DVL", 5, 3), ("GT", 100, 2), ("GT", 397, 1)])
def test_dvl_and_gt_gaps(full4, tmp_path, sensor, start, n):
    path = csv_path(full4, 4, sensor)
    t = column_values(path)[:, 0]
    drop_rows(path, start, start + n)
    with pytest.raises(DataError) as err:
        load_trajectory(full4, 4, tmp_path / "cache")
    assert str(err.value) == (
        f"{path}: row {start + 1}, column 'Time [s]': a gap of {t[start + n] - t[start - 1]:.4g} s without samples "
        f"from t = {t[start - 1]:.3f} s to {t[start + n]:.3f} s, expected samples at most 1.5 s apart "
        f"(change the limit with data.checks.max_gap_s.{sensor})")


def test_a_raised_gap_limit_accepts_a_missing_dvl_epoch(full4, tmp_path):
    drop_rows(csv_path(full4, 4, "DVL"), 200, 201)
    traj = load_trajectory(full4, 4, tmp_path / "cache", {"max_gap_s": {"DVL": 2.5}})
    assert len(traj.t) == 399 and np.isfinite(traj.imu_mean()).all()


# --- 2. plausible ranges ----------------------------------------------------------------------------

# (sensor, data row, column, value, option): absurd values in several columns of every file.
ABSURD = [
    ("IMU", 1234, "ACC X [m/s^2]", 1e30, "acc"),
    ("IMU", 2999, "ACC Z [m/s^2]", -1e30, "acc"),
    ("IMU", 7, "ACC Y [m/s^2]", 1e6, "acc"),
    ("IMU", 100, "GYRO Y [rad/s]", 7.0, "gyro"),
    ("IMU", 0, "GYRO Z [rad/s]", -1e30, "gyro"),
    ("DVL", 12, "DVL Y [m/s]", 100.0, "dvl_velocity"),
    ("DVL", 30, "DVL X [m/s]", 1e30, "dvl_velocity"),
    ("GT", 3, "V East [m/s]", -100.0, "gt_velocity"),
    ("GT", 4, "Altitude [m]", 1e6, "altitude"),
    ("GT", 5, "Roll [rad]", -4.0, "roll_pitch"),
    ("GT", 6, "Yaw [rad]", 1e30, "yaw"),
    ("GT", 7, "Longitude [rad]", 4.0, "longitude"),  # a 30 s excerpt is in no release: headers as written
    ("GT", 8, "Latitude [rad]", 2.0, "latitude"),
]


@pytest.mark.parametrize(("sensor", "row", "column", "value", "option"), ABSURD)
def test_implausible_value_names_file_row_column_value_and_option(short5, tmp_path, sensor, row, column, value,
                                                                  option):
    path = csv_path(short5, 5, sensor)
    set_cell(path, row, column, value)
    with pytest.raises(DataError) as err:
        load_trajectory(short5, 5, tmp_path / "cache")
    limit = DEFAULT_CHECKS["ranges"][option]
    assert str(err.value) == (
        f"{path}: row {row + 2}, column '{column}': value {value:.6g} is implausible, expected a value within "
        f"±{limit:g} (change the range with data.checks.ranges.{option})")
    assert not (tmp_path / "cache").exists()


def test_original_release_ranges_follow_the_meaning_of_its_swapped_headers(full4, tmp_path):
    """The original release (known by its GT blob id, so the file is unedited) heads its latitudes 'Longitude'."""
    path = csv_path(full4, 4, "GT")
    latitude, longitude = column_values(path)[:, 1], column_values(path)[:, 2]  # as headed in the original
    assert load_trajectory(full4, 4, tmp_path / "cache", {"ranges": {"latitude": 0.58}}).release == "original"
    row = int(np.argmax(np.abs(longitude) > 0.6))
    with pytest.raises(DataError) as err:
        load_trajectory(full4, 4, tmp_path / "cache", {"ranges": {"latitude": 0.58, "longitude": 0.6}})
    assert str(err.value) == (
        f"{path}: row {row + 2}, column 'Latitude [rad]': value {longitude[row]:.6g} is implausible, expected a "
        "value within ±0.6 (change the range with data.checks.ranges.longitude)")
    assert np.abs(latitude).max() < 0.58


@pytest.mark.parametrize(("sensor", "column", "value"), [
    ("IMU", "ACC X [m/s^2]", 49.9), ("IMU", "GYRO X [rad/s]", -4.99), ("DVL", "DVL Z [m/s]", 9.99),
    ("GT", "V Down [m/s]", -9.99), ("GT", "Yaw [rad]", 6.283), ("GT", "Altitude [m]", -999.0),
])
def test_a_just_plausible_value_passes(short5, tmp_path, sensor, column, value):
    set_cell(csv_path(short5, 5, sensor), 10, column, value)
    traj = load_trajectory(short5, 5, tmp_path / "cache")
    arrays = {"DVL": traj.dvl, "IMU": traj.imu, "GT": traj.gt}
    assert arrays[sensor][10, COLUMNS[sensor].index(column)] == value


def test_a_wider_range_from_the_checks_config_accepts_the_value(short5, tmp_path):
    set_cell(csv_path(short5, 5, "IMU"), 10, "ACC X [m/s^2]", 60.0)
    with pytest.raises(DataError, match=r"value 60 is implausible.*data.checks.ranges.acc"):
        load_trajectory(short5, 5, tmp_path / "cache")
    traj = load_trajectory(short5, 5, tmp_path / "cache", {"ranges": {"acc": 100.0}})
    assert traj.imu[10, 1] == 60.0


def test_a_tightened_range_names_the_csv_file_even_when_cached(short5, tmp_path):
    cache = tmp_path / "cache"
    load_trajectory(short5, 5, cache)  # cached with the default checks
    [entry] = cache.glob("*.npz")
    path = csv_path(short5, 5, "IMU")
    acc_z = column_values(path)[:, 3]
    row = int(np.argmax(np.abs(acc_z) > 9.9))
    with pytest.raises(DataError) as err:
        load_trajectory(short5, 5, cache, {"ranges": {"acc": 9.9}})
    assert str(err.value) == (
        f"{path}: row {row + 2}, column 'ACC Z [m/s^2]': value {acc_z[row]:.6g} is implausible, expected a value "
        "within ±9.9 (change the range with data.checks.ranges.acc)")
    assert list(cache.glob("*.npz")) == [entry]


# --- 3. the parse cache -----------------------------------------------------------------------------


def rewrite_entry(entry: Path, **changes) -> None:
    """Rewrite a cache entry with some arrays changed (None: left out)."""
    with np.load(entry) as z:
        arrays = {k: z[k] for k in z.files}
    arrays |= changes
    np.savez(entry, **{k: v for k, v in arrays.items() if v is not None})


def with_nan(entry: Path) -> None:
    with np.load(entry) as z:
        imu = z["imu"].copy()
    imu[7, 3] = np.nan
    rewrite_entry(entry, imu=imu)


def flip_byte(entry: Path) -> None:
    data = bytearray(entry.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the IMU array: the zip member's CRC-32 no longer matches
    entry.write_bytes(bytes(data))


def edited(name: str, edit):
    """Rewrite the entry's array `name` as edit(array)."""

    def corrupt(entry: Path) -> None:
        with np.load(entry) as z:
            rewrite_entry(entry, **{name: edit(z[name].copy())})

    return corrupt


def decreasing_time(dvl: np.ndarray) -> np.ndarray:
    dvl[[3, 4]] = dvl[[4, 3]]
    return dvl


def implausible(imu: np.ndarray) -> np.ndarray:
    imu[5, 1] = 1e30
    return imu


CORRUPT = {
    "nan": with_nan,
    "truncated": lambda entry: entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2]),
    "byte flipped": flip_byte,
    "empty": lambda entry: entry.write_bytes(b""),
    "not a zip": lambda entry: entry.write_text("Time [s],DVL X [m/s]\n"),
    "missing array": lambda entry: rewrite_entry(entry, imu=None),
    "no source": lambda entry: rewrite_entry(entry, source=None),
    "other source": lambda entry: rewrite_entry(entry, source=np.array("0" * 120)),
    "wrong columns": edited("imu", lambda imu: imu[:, :6]),
    "one column": edited("gt", lambda gt: gt[:, 0]),
    "wrong dtype": edited("dvl", lambda dvl: dvl.astype(np.float32)),
    "object array": lambda entry: np.savez(entry, dvl=np.array([None, 1], dtype=object)),
    "one row": edited("dvl", lambda dvl: dvl[:1]),
    "decreasing time": edited("dvl", decreasing_time),
    "implausible value": edited("imu", implausible),
}


@pytest.mark.parametrize("case", list(CORRUPT))
def test_bad_cache_entry_is_parsed_again_and_replaced(short5, tmp_path, monkeypatch, case):
    cache = tmp_path / "cache"
    fresh = load_trajectory(short5, 5, cache)
    [entry] = cache.glob("*.npz")
    CORRUPT[case](entry)
    again = load_trajectory(short5, 5, cache)
    assert_same(again, fresh)
    assert list(cache.glob("*")) == [entry]  # replaced in place, no temporary file left
    monkeypatch.setattr(akit, "read_csv", lambda *a: pytest.fail("the replaced entry should have been used"))
    assert_same(load_trajectory(short5, 5, cache), fresh)


def test_cache_entry_equals_a_fresh_parse(short5, tmp_path, monkeypatch):
    """A cached trajectory (original release: GT fixed after loading) equals the trajectory parsed from CSV."""
    cache = tmp_path / "cache"
    parsed = load_trajectory(short5, 5, cache)
    monkeypatch.setattr(akit, "read_csv", lambda *a: pytest.fail("expected the cache entry"))
    cached = load_trajectory(short5, 5, cache)
    assert_same(cached, parsed)
    assert cached.release == "unknown"  # a 30 s excerpt is in no release; the full copy is
    lat, lon = np.degrees(parsed.gt[0, 2]), np.degrees(parsed.gt[0, 1])
    assert (round(lat), round(lon)) == (35, 33)  # not swapped: only the original release's files are


def test_full_original_trajectory_from_cache_is_fixed_once(full4, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    parsed = load_trajectory(full4, 4, cache)
    assert parsed.release == "original"
    monkeypatch.setattr(akit, "read_csv", lambda *a: pytest.fail("expected the cache entry"))
    cached = load_trajectory(full4, 4, cache)
    assert_same(cached, parsed)
    assert np.degrees(cached.gt[0, 2]) == pytest.approx(32.8, abs=0.2)  # latitude, Haifa
    file_pitch = column_values(csv_path(full4, 4, "GT"))[:, 8]
    np.testing.assert_array_equal(cached.gt[:, 8], -file_pitch)


def unwritable(folder: Path, monkeypatch) -> None:
    """Make `folder` read-only; as root (who writes anyway) the write fails as it would for anyone else."""
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o555)
    if os.access(folder, os.W_OK):
        def refuse(*args, **kwargs):
            raise PermissionError(13, "Permission denied", str(folder))

        monkeypatch.setattr(parse_cache_store.tempfile, "mkstemp", refuse)


def cache_warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.name == parse_cache_store.__name__ and r.levelno == logging.WARNING]


def test_read_only_cache_folder_goes_on_with_one_warning(short5, tmp_path, monkeypatch, caplog):
    expected = load_trajectory(short5, 5, tmp_path / "reference")
    cache = tmp_path / "read-only"
    unwritable(cache, monkeypatch)
    try:
        with caplog.at_level(logging.WARNING, logger=parse_cache_store.__name__):
            first = load_trajectory(short5, 5, cache)
            second = load_trajectory(short5, 5, cache)
    finally:
        cache.chmod(0o755)
    assert_same(first, expected)
    assert_same(second, expected)
    [warning] = cache_warnings(caplog)
    assert f"parse cache {cache} cannot be written (Permission denied): going on without it" in warning
    assert list(cache.iterdir()) == []


@pytest.mark.parametrize("where", ["under a file", "is a file"])
def test_cache_folder_that_cannot_be_created_goes_on_with_one_warning(short5, tmp_path, caplog, where):
    expected = load_trajectory(short5, 5, tmp_path / "reference")
    blocker = tmp_path / "blocker"
    blocker.write_text("not a folder")
    cache = blocker / "cache" if where == "under a file" else blocker
    with caplog.at_level(logging.WARNING, logger=parse_cache_store.__name__):
        assert_same(load_trajectory(short5, 5, cache), expected)
        assert_same(load_trajectory(short5, 5, cache), expected)
    [warning] = cache_warnings(caplog)
    assert f"parse cache {cache} cannot be written" in warning
    assert blocker.read_text() == "not a folder"


# --- 4. the last line of defence: finite model inputs -----------------------------------------------


def test_non_finite_model_input_names_trajectory_and_key():
    n = 30
    x = epoch_inputs(n)
    norm = Normalizer(np.zeros(10), np.ones(10), 0.0, 1.0)
    assert len(make_samples({7: x}, norm, 2, 1, True)["v"]) == n - 1
    x["imu_raw"][12, 40, 2] = np.nan
    with pytest.raises(DataError) as err:
        make_samples({3: x, 7: x}, norm, 2, 1, True)
    assert str(err.value).startswith(f"trajectory 3: input 'imu_raw' of the sample at t = {12 * 1.0025:.3f} s "
                                     "is not finite")
    batch = {"v": torch.zeros(4, 3), "t": torch.arange(4.0), "traj": torch.tensor([1, 1, 2, 2]),
             "tau": torch.tensor([[0.0], [0.0], [0.0], [float("inf")]])}
    with pytest.raises(DataError, match=r"trajectory 2: input 'tau' of the sample at t = 3.000 s is not finite"):
        check_finite(batch)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the statistics of 1e300
def test_float32_overflow_from_finite_noise_stops_the_setup(akit_root, parse_cache):
    dm = AkitDataModule(split=S1, root=str(akit_root), cache_dir=str(parse_cache), noise={"scale": 1e300})
    with pytest.raises(DataError, match=r"trajectory 1: input '\w+' of the sample at t = [\d.]+ s is not finite"):
        dm.setup()


# --- 5. the datamodule passes data.checks through, and checks its own options -------------------------


def akit_with(akit_root: Path, root: Path, traj: int) -> Path:
    """All 13 trajectories under root: links to the real ones, and a copy of `traj` to alter."""
    for i in range(1, 14):
        if i != traj:
            root.mkdir(parents=True, exist_ok=True)
            (root / f"Trajectory{i}").symlink_to(akit_root / f"Trajectory{i}", target_is_directory=True)
    return copy_trajectory(akit_root, root, traj)


def test_datamodule_stops_on_an_imu_gap_and_passes_checks_through(akit_root, parse_cache, tmp_path):
    root = akit_with(akit_root, tmp_path / "akit", 4)
    path = csv_path(root, 4, "IMU")
    drop_rows(path, 20_000, 20_200)  # today: NaN IMU means, a FINISHED run with NaN metrics
    with pytest.raises(DataError, match=rf"^{re.escape(str(path))}: row 20001, column 'Time \[s\]': a gap of 2.01 s"):
        AkitDataModule(split=S1, root=str(root), cache_dir=str(parse_cache)).setup()
    loose = AkitDataModule(split=S1, root=str(root), cache_dir=str(parse_cache), checks={"max_gap_s": {"IMU": 5}})
    with pytest.raises(DataError, match=r"no IMU sample in"):
        loose.setup()


def test_checks_from_the_command_line(compose_cfg):
    from dvl_deeponet.models.build import instantiate_checked

    cfg = compose_cfg()
    assert OmegaConf.to_container(cfg.data.checks) == DEFAULT_CHECKS  # conf/data/akit.yaml documents the defaults
    dm = instantiate_checked(compose_cfg("data.checks.ranges.acc=100", "data.checks.max_gap_s.IMU=0.1").data,
                             _convert_="all")
    assert dm.checks["ranges"]["acc"] == 100.0 and dm.checks["max_gap_s"]["IMU"] == 0.1
    assert dm.checks["ranges"]["gyro"] == DEFAULT_CHECKS["ranges"]["gyro"]
    with pytest.raises(ConfigError, match=r"^data.noise.sigma=-0.1: expected a finite standard deviation"):
        instantiate_checked(compose_cfg("data.noise.sigma=-0.1").data, _convert_="all")
    with pytest.raises(ConfigError, match=r"^data.checks.ranges.gyro=-1: expected a positive finite number"):
        instantiate_checked(compose_cfg("data.checks.ranges.gyro=-1").data, _convert_="all")


# Values of the right type out of their range; a wrong type or an unknown key is refused by Hydra while composing
# (dvl_deeponet/schema.py; tests/test_schema.py).
BAD_OPTIONS = [
    ({"checks": {"ranges": {"acc": -1}}}, "data.checks.ranges.acc=-1: expected a positive finite number"),
    ({"checks": {"ranges": {"acc": 0}}}, "data.checks.ranges.acc=0: expected a positive finite number"),
    ({"checks": {"ranges": {"gyro": float("inf")}}}, "data.checks.ranges.gyro=inf: expected a positive finite"),
    ({"checks": {"max_gap_s": {"IMU": float("nan")}}}, "data.checks.max_gap_s.IMU=nan: expected a positive finite"),
    ({"noise": {"sigma": -0.1}}, "data.noise.sigma=-0.1: expected a finite standard deviation in m/s >= 0"),
    ({"noise": {"sigma": float("nan")}}, "data.noise.sigma=nan: expected a finite standard deviation"),
    ({"noise": {"scale": float("inf")}}, "data.noise.scale=inf: expected a finite number"),
    ({"noise": {"scale": "big"}}, "data.noise.scale=big: expected a finite number"),
    ({"noise": {"bias": float("-inf")}}, "data.noise.bias=-inf: expected a finite number"),
    ({"noise": {"seed": -1}}, "data.noise.seed=-1: expected a whole number >= 0"),
    ({"noise": {"seed": 1.5}}, "data.noise.seed=1.5: expected a whole number >= 0"),
    ({"outage": {"every": 0}}, "data.outage.every=0: expected a whole number of epochs >= 1"),
    ({"outage": {"every": 2.5}}, "data.outage.every=2.5: expected a whole number of epochs >= 1"),
    ({"outage": {"max_missing": 0}}, "data.outage.max_missing=0: expected a whole number of beams from 1 to 3"),
    ({"outage": {"max_missing": 4}}, "data.outage.max_missing=4: expected a whole number of beams from 1 to 3 "
                                     "(physics.outage_mask removes 1..max_missing of the 4 beams"),
    ({"outage": {"max_missing": 5}}, "data.outage.max_missing=5: expected a whole number of beams from 1 to 3"),
    ({"outage": {"max_missing": 1.5}}, "data.outage.max_missing=1.5: expected a whole number of beams"),
    ({"eval_from": -1}, "data.eval_from=-1: expected a whole number of epochs >= 0"),
    ({"eval_from": 19.5}, "data.eval_from=19.5: expected a whole number of epochs >= 0"),
    ({"beam_angle_deg": 0.0}, "data.beam_angle_deg=0: expected an angle from the vertical in (0, 90) degrees"),
    ({"beam_angle_deg": 90}, "data.beam_angle_deg=90: expected an angle from the vertical in (0, 90) degrees"),
    ({"beam_angle_deg": -20.0}, "data.beam_angle_deg=-20: expected an angle from the vertical in (0, 90)"),
    ({"beam_angle_deg": float("nan")}, "data.beam_angle_deg=nan: expected a finite angle in degrees"),
    ({"azimuths_deg": [45.0, 135.0, 225.0]}, "data.azimuths_deg=[45.0, 135.0, 225.0]: expected four azimuths"),
    ({"azimuths_deg": [45.0, 135.0, float("inf"), 315.0]}, "data.azimuths_deg[2]=inf: expected a finite azimuth"),
    ({"azimuths_deg": "abcd"}, "data.azimuths_deg=abcd: expected four azimuths in degrees"),
    ({"azimuths_deg": [45.0, 45.0, 225.0, 225.0]}, "data.azimuths_deg=[45.0, 45.0, 225.0, 225.0]: the four beams "
                                                   "do not span 3-D velocity"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD_OPTIONS, ids=[m.split(":")[0] for _, m in BAD_OPTIONS])
def test_bad_data_option_is_named_before_any_data_is_read(tmp_path, kwargs, message):
    with pytest.raises(ConfigError) as err:
        AkitDataModule(split=S1, root=str(tmp_path / "no-data-here"), **kwargs)
    assert str(err.value).startswith(message)


@pytest.mark.parametrize("kwargs", [
    {"noise": {"sigma": 0.0, "scale": -0.5, "bias": 0, "seed": 7}}, {"outage": {"every": 1, "max_missing": 3}},
    {"eval_from": 0, "window": 1}, {"beam_angle_deg": 89.9, "azimuths_deg": (0, 90, 180, 270)},
    {"checks": {"ranges": {"acc": 1}, "max_gap_s": {"GT": 10}}}, {"checks": None}, {"checks": {"ranges": None}},
])
def test_edge_values_are_accepted(tmp_path, kwargs):
    dm = AkitDataModule(split=S1, root=str(tmp_path / "no-data-here"), **kwargs)
    for block, given in (kwargs.get("checks") or {}).items():
        assert dm.checks[block] == DEFAULT_CHECKS[block] | (given or {})


# --- 6. coverage: nothing is interpolated beyond the samples of a file --------------------------------


def shift_time(offset: float):
    """An edit_rows edit: every time of a file moved by `offset` seconds."""
    def edit(rows):
        return [",".join([repr(float(r.split(",")[0]) + offset), *r.split(",")[1:]]) for r in rows]
    return edit


# (edit, GT span it leaves): truncated at the start or at the end, shifted later or earlier; every one is
# a whole DVL epoch or more outside the tolerance of half a DVL interval.
UNCOVERED = {
    "first row dropped": lambda rows: rows[1:],
    "first 40 s dropped": lambda rows: rows[40:],
    "last row dropped": lambda rows: rows[:-1],
    "last 100 s dropped": lambda rows: rows[:-100],
    "shifted +0.6 s": shift_time(0.6),
    "shifted +30 s": shift_time(30.0),
    "shifted -0.6 s": shift_time(-0.6),
    "shifted -5 s": shift_time(-5.0),
}


def linked_with_gt(akit_root: Path, root: Path, traj: int, edit) -> Path:
    """Trajectory `traj` under root: its DVL and IMU files linked to the real ones, its GT file edited."""
    (root / f"Trajectory{traj}").mkdir(parents=True)
    for sensor in ("DVL", "IMU"):
        csv_path(root, traj, sensor).symlink_to(csv_path(akit_root, traj, sensor))
    shutil.copyfile(csv_path(akit_root, traj, "GT"), csv_path(root, traj, "GT"))
    edit_rows(csv_path(root, traj, "GT"), edit)
    return root


def gt_coverage_message(root: Path, traj: int) -> str:
    """The loader's message on a GT file that does not cover the DVL span."""
    gt_t, dvl_t = (column_values(csv_path(root, traj, s))[:, 0] for s in ("GT", "DVL"))
    return (f"{csv_path(root, traj, 'GT')}: GT spans {gt_t[0]:.3f}-{gt_t[-1]:.3f} s, expected it to cover the DVL "
            f"span {dvl_t[0]:.3f}-{dvl_t[-1]:.3f} s of {csv_path(root, traj, 'DVL')} (to within 0.5 s at either "
            "end: a truncated or time-shifted GT file?)")


@pytest.mark.parametrize("traj", [2, 7, 13])
@pytest.mark.parametrize("case", list(UNCOVERED))
def test_gt_that_does_not_cover_the_dvl_span_stops_the_loader(akit_root, tmp_path, traj, case):
    """Today's bug: np.interp held the GT's end values, a FINISHED run with wrong drift, distance and ins inputs."""
    root = linked_with_gt(akit_root, tmp_path / "akit", traj, UNCOVERED[case])
    with pytest.raises(DataError) as err:
        load_trajectory(root, traj, tmp_path / "cache")
    assert str(err.value) == gt_coverage_message(root, traj)
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize(("traj", "offset"), [(3, 0.45), (11, -0.45)])
def test_gt_within_half_a_dvl_interval_is_accepted(akit_root, tmp_path, traj, offset):
    root = linked_with_gt(akit_root, tmp_path / "akit", traj, shift_time(offset))
    loaded = load_trajectory(root, traj, tmp_path / "cache")
    np.testing.assert_allclose(loaded.gt[:, 0] - offset, column_values(csv_path(akit_root, traj, "GT"))[:, 0])


def test_interpolate_refuses_to_hold_the_end_values():
    source_t = np.arange(10.0)
    values = np.stack([source_t, -source_t], axis=1)
    np.testing.assert_allclose(akit.interpolate(np.array([-0.5, 4.5, 9.5]), source_t, values, "x", "y"),
                               [[0.0, 0.0], [4.5, -4.5], [9.0, -9.0]])  # within half a DVL interval: held
    for t in (np.array([-0.6, 5.0]), np.array([3.0, 9.6]), np.array([20.0, 30.0])):
        with pytest.raises(DataError, match=rf"^F: GT spans 0.000-9.000 s, expected it to cover the needed times "
                                            rf"{t[0]:.3f}-{t[-1]:.3f} s \(to within 0.5 s at either end\)$"):
            akit.interpolate(t, source_t, values, "F: GT", "the needed times")


def gt_runs(akit_root: Path, parse_cache: Path, tmp: Path, capsys, edit, *overrides: str) -> tuple[str, Path]:
    """1-epoch runs of the entry point on all 13 trajectories, trajectory 4's GT edited (a test trajectory
    of S1): each must stop with one `error:` line and leave no run; returns (that line, root)."""
    from conftest import call_main
    from helpers import assert_clean_failure

    root = tmp / "akit"
    for i in range(1, 14):
        if i != 4:
            root.mkdir(parents=True, exist_ok=True)
            (root / f"Trajectory{i}").symlink_to(akit_root / f"Trajectory{i}", target_is_directory=True)
    linked_with_gt(akit_root, root, 4, edit)
    uri = f"sqlite:///{tmp}/mlflow.db"
    message = gt_coverage_message(root, 4)
    for k, extra in enumerate(([], *[[o] for o in overrides])):
        with pytest.MonkeyPatch.context() as mp:
            mp.chdir(tmp)
            code = call_main(["dvl_deeponet.run", f"data.root={root}", f"data.cache_dir={parse_cache}",
                              f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp}/outputs-{k}",  # a run each
                              "trainer.max_epochs=1", "trainer.enable_progress_bar=false", *extra])
        assert_clean_failure(code, uri, capsys, message)
    return message, root


@pytest.mark.parametrize("case", ["last 100 s dropped", "shifted +30 s"])
def test_a_run_on_gt_that_does_not_cover_the_dvl_span_stops(akit_root, parse_cache, tmp_path, capsys, case):
    gt_runs(akit_root, parse_cache, tmp_path, capsys, UNCOVERED[case], "data.attitude.source=ins")


def test_a_run_with_the_data_variable_at_a_file_says_so(parse_cache, tmp_path, monkeypatch, capsys):
    """Through the entry point (conf/data/akit.yaml reads the variable): the file named, no run left."""
    from conftest import call_main
    from helpers import assert_clean_failure

    (tmp_path / "akit.tar").write_bytes(b"\0")
    monkeypatch.setenv("DVL_DEEPONET_DATA", str(tmp_path / "akit.tar"))
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    code = call_main(["dvl_deeponet.run", f"data.cache_dir={parse_cache}", f"logger.mlflow.tracking_uri={uri}",
                      f"hydra.run.dir={tmp_path}/outputs", "trainer.max_epochs=1"])
    assert_clean_failure(code, uri, capsys, f"data root {tmp_path / 'akit.tar'} ($DVL_DEEPONET_DATA) is a file, "
                                            "not a folder (expected a folder with the A-KIT layout")


def test_a_run_with_ins_attitude_on_imu_samples_the_gt_does_not_cover_stops(akit_root, parse_cache, tmp_path,
                                                                            capsys):
    """IMU recorded from 3 s before the first DVL epoch, GT from that epoch on: the loader accepts it (the inputs
    need no GT), the ins attitude would hold the GT's first attitude over the first interval: it stops instead."""
    from conftest import call_main
    from helpers import assert_clean_failure

    root = tmp_path / "akit"
    root.mkdir()
    for i in range(2, 14):
        (root / f"Trajectory{i}").symlink_to(akit_root / f"Trajectory{i}", target_is_directory=True)
    linked_with_gt(akit_root, root, 1, lambda rows: rows)
    imu = csv_path(root, 1, "IMU")
    imu.unlink()
    shutil.copyfile(csv_path(akit_root, 1, "IMU"), imu)
    edit_rows(imu, lambda rows: [f"{-0.01 * (300 - j):.2f}," + rows[j].split(",", 1)[1] for j in range(300)] + rows)
    assert load_trajectory(root, 1, tmp_path / "cache").imu[0, 0] == -3.0
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        code = call_main(["dvl_deeponet.run", f"data.root={root}", f"data.cache_dir={parse_cache}",
                          f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp_path}/outputs",
                          "trainer.max_epochs=1", "data.attitude.source=ins"])
    assert_clean_failure(code, uri, capsys, f"{csv_path(root, 1, 'GT')}: GT spans 0.000-400.000 s, expected it to "
                                            "cover the IMU samples that data.attitude.source=ins compensates with "
                                            "its attitude, -1.000-400.000 s (to within 0.5 s at either end)")
