"""The A-KIT reader on the real data in ../shared/akit, its parse cache, and its clear errors on bad files."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dvl_deeponet.data.akit import load_trajectories, load_trajectory
from dvl_deeponet.data.csvfile import LOCALE_HINT
from dvl_deeponet.errors import DataError


@pytest.fixture(scope="module")
def all_trajectories(akit_root, parse_cache):
    return load_trajectories(akit_root, range(1, 14), parse_cache)


def test_thirteen_trajectories_of_400_dvl_epochs(all_trajectories):
    assert sorted(all_trajectories) == list(range(1, 14))
    for traj in all_trajectories.values():
        # 400 rows (+ header): epochs 0 .. 400 s spaced 400/399 s, as PROVENANCE.md describes.
        assert traj.dvl.shape == (400, 4)
        np.testing.assert_allclose(np.diff(traj.t), 400 / 399)
        assert 39_990 <= len(traj.imu) <= 40_001
        assert traj.imu_raw().shape == (400, 100, 6)


def test_imu_mean_equals_a_hand_computation(akit_root, all_trajectories):
    imu = pd.read_csv(akit_root / "Trajectory7" / "IMU_trajectory7.csv").to_numpy()
    dvl_t = pd.read_csv(akit_root / "Trajectory7" / "DVL_trajectory7.csv").to_numpy()[:, 0]
    traj = all_trajectories[7]
    for k in (1, 2, 100, 399):
        rows = imu[(imu[:, 0] > dvl_t[k - 1]) & (imu[:, 0] <= dvl_t[k])]
        assert 99 <= len(rows) <= 101
        np.testing.assert_allclose(traj.imu_mean()[k], rows[:, 1:].mean(axis=0), rtol=1e-12)
        np.testing.assert_array_equal(traj.imu_raw()[k], imu[imu[:, 0] <= dvl_t[k]][-100:, 1:])


def test_original_release_gt_headers_are_unswapped(all_trajectories):
    lon, lat = all_trajectories[1].gt[0, 1:3]
    assert np.degrees(lat) == pytest.approx(32.8, abs=0.2)  # Haifa: 32.8 N, 34.9 E
    assert np.degrees(lon) == pytest.approx(34.9, abs=0.2)


def test_path_lengths_match_provenance(all_trajectories):
    def length(ids):
        gts = [all_trajectories[i].gt for i in ids]
        return sum(np.sum(np.linalg.norm(gt[1:, 4:7], axis=1) * np.diff(gt[:, 0])) for gt in gts)

    assert length([1, 6, 7, 8, 9, 10, 11, 12, 13]) == pytest.approx(7110.7, abs=1.0)
    assert length([2, 3]) == pytest.approx(1347.1, abs=1.0)
    assert length([4, 5]) == pytest.approx(1570.1, abs=1.0)


def test_parse_cache_is_reused_and_keyed_by_content(akit_root, tmp_path):
    root = tmp_path / "akit"
    shutil.copytree(akit_root / "Trajectory4", root / "Trajectory4")
    cache = tmp_path / "cache"
    first = load_trajectory(root, 4, cache)
    [entry] = cache.glob("*.npz")
    again = load_trajectory(root, 4, cache)
    np.testing.assert_array_equal(first.imu, again.imu)
    dvl = root / "Trajectory4" / "DVL_trajectory4.csv"
    dvl.write_text(dvl.read_text().replace("2.", "3.", 1))  # new content: a new cache entry
    changed = load_trajectory(root, 4, cache)
    assert len(list(cache.glob("*.npz"))) == 2 and entry.exists()
    assert not np.array_equal(changed.dvl, first.dvl)


@pytest.fixture
def trajectory_copy(akit_root, tmp_path) -> Path:
    root = tmp_path / "akit"
    shutil.copytree(akit_root / "Trajectory5", root / "Trajectory5")
    return root


def edit_lines(path: Path, edit) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


BAD_FILES = {
    "header": ("DVL", lambda ls: [ls[0].replace("DVL Y", "DVL Q")] + ls[1:], r"columns are .*expected"),
    "swapped columns": ("IMU", lambda ls: [",".join(np.array(row.split(","))[[0, 2, 1, 3, 4, 5, 6]]) for row in ls],
                        r"columns are .*'ACC Y \[m/s\^2\]', 'ACC X"),
    "nan": ("IMU", lambda ls: ls[:10] + [ls[10].rsplit(",", 1)[0] + ",nan"] + ls[11:],
            r"IMU_trajectory5.csv: row 11, column 'GYRO Z \[rad/s\]': expected a finite number, got 'nan'"),
    "inf": ("GT", lambda ls: ls[:3] + [",".join(["1.0", "inf", *ls[3].split(",")[2:]])] + ls[4:],
            r"row 4, column 'Longitude \[rad\]': expected a finite number, got 'inf'"),
    "extra field": ("GT", lambda ls: ls[:3] + [ls[3] + ",1.0"] + ls[4:],
                    r"row 4: the row '[^']*,1.0' has 11 fields, the header 10"),
    "text": ("DVL", lambda ls: ls[:5] + ["1.0,abc,0.1,0.1"] + ls[6:], r"row 6, column 'DVL X \[m/s\]'.*'abc'"),
    "empty cells after a blank line": ("DVL", lambda ls: ls[:10] + ["", ",,,"] + ls[10:],
                                       r"DVL_trajectory5.csv: row 12, column 'Time \[s\]': expected a finite number, "
                                       r"got ''$"),  # the file's own row: pandas skipped the blank line, said 11
    "a row too short": ("IMU", lambda ls: ls[:99] + [",".join(ls[99].split(",")[:5])] + ls[100:],
                        r"row 100, column 'GYRO Y \[rad/s\]': expected a finite number, got no value \(the row "
                        r"'[-\d.,]+' has 5 fields, the header 7\)$"),
    "truncated": ("DVL", lambda ls: ls[:50] + [ls[50][:8]], r"row 51, column 'DVL X \[m/s\]'.*finite number"),
    "decreasing time": ("DVL", lambda ls: ls[:20] + [ls[22], ls[21]] + ls[23:], r"row 22.*strictly increasing"),
    "duplicate time": ("IMU", lambda ls: ls[:30] + [ls[30], ls[30]] + ls[32:], r"row 32.*strictly increasing"),
    "rate": ("DVL", lambda ls: [ls[0]] + ls[1::2], r"median sample spacing 2.005 s, expected about 1.0 s"),
    "short imu": ("IMU", lambda ls: ls[:20_000], r"IMU spans 0.000-199.98\d s, expected it to cover the DVL span"),
    "empty": ("GT", lambda ls: [], r"GT_trajectory5.csv: file is empty"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_file_gives_one_clear_message(trajectory_copy, tmp_path, case):
    sensor, edit, message = BAD_FILES[case]
    path = trajectory_copy / "Trajectory5" / f"{sensor}_trajectory5.csv"
    edit_lines(path, edit)
    cache = tmp_path / "cache"
    with pytest.raises(DataError, match=message) as err:
        load_trajectory(trajectory_copy, 5, cache)
    assert str(path) in str(err.value)
    assert not cache.exists() or not any(cache.iterdir())  # nothing is cached from a bad file


def test_missing_file_and_folder(trajectory_copy, tmp_path):
    (trajectory_copy / "Trajectory5" / "GT_trajectory5.csv").unlink()
    with pytest.raises(DataError, match=r"GT_trajectory5.csv: file is missing"):
        load_trajectory(trajectory_copy, 5, tmp_path)
    with pytest.raises(DataError, match=r"Trajectory6: trajectory folder is missing"):
        load_trajectory(trajectory_copy, 6, tmp_path)
    with pytest.raises(DataError, match=r"data root .*nowhere does not exist"):
        load_trajectories(tmp_path / "nowhere", [1])



def comma(value: str) -> str:
    """A number as a decimal-comma locale writes it."""
    return value.replace(".", ",")


def rows_as(first: int, write):
    """An edit_lines edit: every data row from file row `first` on written as write(list of cells)."""
    return lambda ls: [write(line.split(",")) if n >= first else line for n, line in enumerate(ls, 1)]


def cell_as(row: int, col: int, text: str):
    """An edit_lines edit: the cell (file row, column index) written as `text`."""
    return lambda ls: [",".join([*line.split(",")[:col], text, *line.split(",")[col + 1:]]) if n == row else line
                       for n, line in enumerate(ls, 1)]


# (sensor, edit, file row, column or None, offending text or None: the row's own text): every way a
# decimal-comma locale (or a thousands separator) can write a CSV file of numbers.
LOCALE_FILES = {
    "';' columns, decimal comma": ("IMU", lambda ls: [";".join(map(comma, line.split(","))) for line in ls], 1,
                                   None, None),
    "';' rows under a ',' header": ("DVL", rows_as(7, lambda cs: ";".join(map(comma, cs))), 7, "DVL X [m/s]", None),
    "decimal comma, quoted": ("GT", rows_as(2, lambda cs: ",".join(f'"{comma(c)}"' for c in cs)), 2, "Time [s]",
                              "0,0"),
    "one quoted decimal comma": ("IMU", cell_as(4321, 5, '"0,0123"'), 4321, "GYRO Y [rad/s]", "0,0123"),
    "thousands separator, quoted": ("DVL", cell_as(12, 0, '"1,011.0276"'), 12, "Time [s]", "1,011.0276"),
    "thousands '.', decimal comma, quoted": ("GT", cell_as(5, 3, '"-1.011,28"'), 5, "Altitude [m]", "-1.011,28"),
    "thousands '.', decimal comma, ';' columns": (
        "GT", lambda ls: [ls[0].replace(",", ";"), *["1.002,5;" + ";".join(map(comma, line.split(",")[1:]))
                                                      for line in ls[1:]]], 1, None, None),
    "decimal comma, unquoted": ("DVL", rows_as(30, lambda cs: ",".join(map(comma, cs))), 30, None, None),
    "thousands separator, unquoted": ("IMU", cell_as(9, 0, "1,011.08"), 9, None, None),
}


@pytest.mark.parametrize("case", list(LOCALE_FILES))
def test_a_locale_formatted_csv_is_named_with_row_column_and_text(trajectory_copy, tmp_path, case):
    """One line naming file, row, column and the text as written; never another cell's text or a value."""
    sensor, edit, row, column, text = LOCALE_FILES[case]
    path = trajectory_copy / "Trajectory5" / f"{sensor}_trajectory5.csv"
    edit_lines(path, edit)
    line = path.read_text().splitlines()[row - 1]
    with pytest.raises(DataError) as err:
        load_trajectory(trajectory_copy, 5, tmp_path / "cache")
    message = str(err.value)
    assert message.startswith(f"{path}: row {row}" + (f", column '{column}'" if column else "")), message
    assert repr(text if text is not None else line) in message and "\n" not in message
    assert message.endswith(LOCALE_HINT)
    assert not (tmp_path / "cache").exists()
