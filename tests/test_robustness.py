"""Robustness: reproducible seeds, exact resume, clean config errors, dead servers, no test leakage, fuzzed data."""

from __future__ import annotations

import random
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from helpers import assert_clean_failure, only_run, runs_in
from mlflow.tracking import MlflowClient

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.inputs import INPUTS_KEY, TensorBatches
from dvl_deeponet.errors import DataError


def scores(run) -> dict[str, float]:
    """The test metrics of a run."""
    return {k: v for k, v in run.data.metrics.items() if k.startswith("test/")}


def best_checkpoint(folder: Path) -> dict:
    [path] = folder.glob("checkpoints/best-*.ckpt")
    return torch.load(path, weights_only=False)


def assert_same_weights(a: dict, b: dict) -> None:
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for name, tensor in a["state_dict"].items():
        assert torch.equal(tensor, b["state_dict"][name]), name


# 1. Seeds


def test_same_seed_same_metrics_other_seed_other_metrics(run_cli, tmp_path):
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        code, uri = run_cli(f"seed={seed}", f"hydra.run.dir={tmp_path}/{name}", epochs=1)
        assert code == 0
    first, again, other = (scores(r) for r in runs_in(uri))
    assert first and first == again
    assert first["test/vrmse"] != other["test/vrmse"]
    assert_same_weights(best_checkpoint(tmp_path / "a"), best_checkpoint(tmp_path / "b"))


def test_batch_order_is_a_function_of_seed_and_epoch():
    samples = {"v": torch.arange(300.0)[:, None]}
    epoch = [0]

    def order(seed: int) -> torch.Tensor:
        return torch.cat([b["v"] for b in TensorBatches(lambda _: samples, 64, True, seed, lambda: epoch[0])])

    first = order(0)
    torch.randn(10)  # global RNG state must not matter
    assert torch.equal(first, order(0)) and not torch.equal(first, order(1))
    epoch[0] = 1
    assert not torch.equal(first, order(0))
    assert torch.equal(order(0).sort(dim=0).values, samples["v"])  # every sample once


# 2. Resume


def test_resumed_training_ends_where_the_uninterrupted_one_does(run_cli, tmp_path):
    common = ("data.noise.resample_train=true", "seed=3")  # fresh noise per epoch: train_samples(epoch) is used
    code, uri = run_cli(*common, f"hydra.run.dir={tmp_path}/full", epochs=4)
    assert code == 0
    code, _ = run_cli(*common, f"hydra.run.dir={tmp_path}/part", epochs=2)
    assert code == 0
    last = tmp_path / "part" / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["epoch"] == 1
    code, _ = run_cli(*common, f"ckpt_path={last}", f"hydra.run.dir={tmp_path}/resumed", epochs=4)
    assert code == 0
    full, _, resumed = runs_in(uri)
    assert resumed.data.tags["resumed_from"] == str(last)
    assert "resumed_from" not in full.data.tags
    def val_history(run):
        return [(m.step, m.value) for m in MlflowClient(uri).get_metric_history(run.info.run_id, "val/vrmse")]

    assert val_history(resumed) == val_history(full)[2:]  # epochs 2 and 3 only, as in the uninterrupted run
    assert scores(full) == scores(resumed)
    # the resumed run goes on writing into the folder it resumed from, so its best epoch is the overall best
    full_best, resumed_best = best_checkpoint(tmp_path / "full"), best_checkpoint(tmp_path / "part")
    assert full_best["epoch"] == resumed_best["epoch"]
    assert_same_weights(full_best, resumed_best)


# 3. Bad configurations


@pytest.mark.parametrize(("override", "message"), [
    ("seed=abc", "seed=abc: expected a whole number"),
    ("seed=1.5", "seed=1.5: expected a whole number"),
    ("seed=-1", "seed=-1: expected a whole number from 0 to 4294967295"),
    ("data.batch_size=0", "data.batch_size=0: expected a whole number of samples >= 1"),
    ("data.batch_size=-5", "data.batch_size=-5: expected a whole number of samples >= 1"),
    ("data.release=v9", "data.release=v9: expected one of original, corrected"),
    ("ckpt_path=/nowhere/last.ckpt", "ckpt_path=/nowhere/last.ckpt: no such checkpoint file"),
])
def test_bad_option_stops_before_training(run_cli, capsys, override, message):
    code, uri = run_cli(override)
    assert_clean_failure(code, uri, capsys, message)


@pytest.mark.parametrize(("override", "group", "choices"), [
    ("variant=IV", "variant", ["I", "II", "III"]),
    ("split=S9", "split", ["S1", "S2", "S3"]),
    ("model=transformer", "model", ["deeponet", "ls", "cnn"]),
])
def test_unknown_choice_is_one_line_naming_the_choices(run_cli, capsys, override, group, choices):
    code, uri = run_cli(override)
    err = capsys.readouterr().err
    assert code == 2, err
    [line] = err.strip().splitlines()  # Hydra's composition error, as one line (entry.run_entry)
    assert line.startswith(f"error: {override}: no such option of {group} (one of "), line
    assert set(choices) <= set(line.split("(one of ")[1].split(")")[0].split(", "))
    assert runs_in(uri) == []


# 4. Tracking server


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens once the socket is closed


def test_unreachable_tracking_server_fails_fast(run_cli, capsys):
    server = f"http://127.0.0.1:{closed_port()}"
    start = time.monotonic()
    code, _ = run_cli(f"logger.mlflow.tracking_uri={server}")
    assert time.monotonic() - start < 10
    err = capsys.readouterr().err
    assert code == 2
    assert f"error: logger.mlflow.tracking_uri={server}: no MLflow tracking server answers (" in err
    assert "Traceback" not in err


def test_failure_after_the_run_opened_marks_it_failed(run_cli, monkeypatch, tmp_path):
    def fail(*args):
        raise RuntimeError("no check foresees this")  # a bug, after training

    monkeypatch.setattr("dvl_deeponet.tracking.runs.log_test_artifacts", fail)
    with pytest.raises(RuntimeError, match="no check foresees this"):  # a bug keeps its traceback (exit 1)
        run_cli(epochs=1)
    assert only_run(f"sqlite:///{tmp_path}/mlflow.db").info.status == "FAILED"


# 5. Leakage


def scale_velocity(path: Path, factor: float) -> None:
    frame = pd.read_csv(path)
    frame.iloc[:, 1:4] *= factor
    frame.to_csv(path, index=False)


def test_test_trajectories_never_shape_the_weights(run_cli, akit_root, tmp_path):
    metrics = {}
    for name, factor in (("same", 1.0), ("altered", 1.1)):
        root = tmp_path / name
        for folder in akit_root.glob("Trajectory*"):
            shutil.copytree(folder, root / folder.name)
        if factor != 1.0:
            for traj in (4, 5):  # the test trajectories of S1
                scale_velocity(root / f"Trajectory{traj}" / f"DVL_trajectory{traj}.csv", factor)
        code, uri = run_cli(f"data.root={root}", f"data.cache_dir={tmp_path}/cache-{name}",
                            f"hydra.run.dir={tmp_path}/out-{name}", epochs=2)
        assert code == 0
        metrics[name] = scores(runs_in(uri)[-1])
    same, altered = best_checkpoint(tmp_path / "out-same"), best_checkpoint(tmp_path / "out-altered")
    assert same["epoch"] == altered["epoch"]
    assert_same_weights(same, altered)
    assert same[INPUTS_KEY] == altered[INPUTS_KEY]  # normalization from training only
    assert metrics["same"]["test/vrmse"] != metrics["altered"]["test/vrmse"]


# 6. Fuzzed data


@pytest.fixture
def short_trajectory(akit_root, tmp_path) -> Path:
    """The first 30 s of trajectory 5: valid, and small enough to parse many times."""
    root = tmp_path / "akit"
    (root / "Trajectory5").mkdir(parents=True)
    for sensor, rows in (("DVL", 31), ("IMU", 3100), ("GT", 31)):
        name = f"Trajectory5/{sensor}_trajectory5.csv"
        lines = (akit_root / name).read_text().splitlines(keepends=True)
        (root / name).write_text("".join(lines[: rows + 1]))
    return root


def test_missing_column(short_trajectory, tmp_path):
    path = short_trajectory / "Trajectory5" / "DVL_trajectory5.csv"
    path.write_text("".join(",".join(line.split(",")[:3]) + "\n" for line in path.read_text().splitlines()))
    with pytest.raises(DataError, match=r"columns are \['Time \[s\]', 'DVL X \[m/s\]', 'DVL Y \[m/s\]'\], expected"):
        load_trajectory(short_trajectory, 5, tmp_path / "cache")
    assert not (tmp_path / "cache").exists()


def test_empty_trajectory_folder(tmp_path):
    (tmp_path / "Trajectory5").mkdir()
    with pytest.raises(DataError, match=r"DVL_trajectory5.csv: file is missing"):
        load_trajectory(tmp_path, 5, tmp_path / "cache")


def mutate(data: bytes, rng: random.Random) -> bytes:
    """One random corruption of a CSV file's bytes."""
    lines = data.split(b"\n")
    i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
    kind = rng.choice(["delete", "duplicate", "swap", "flip", "truncate", "value"])
    if kind == "delete":
        del lines[i : i + rng.randint(1, 3)]
    elif kind == "duplicate":
        lines.insert(i, lines[i])
    elif kind == "swap":
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == "flip":
        pos = rng.randrange(len(data))
        return data[:pos] + bytes([rng.randrange(256)]) + data[pos + 1 :]
    elif kind == "truncate":
        return data[: rng.randrange(len(data))]
    else:
        fields = lines[i].split(b",")
        fields[rng.randrange(len(fields))] = rng.choice([b"nan", b"inf", b"-inf", b"abc", b"", b"1e999"])
        lines[i] = b",".join(fields)
    return b"\n".join(lines)


def test_fuzzed_files_give_data_errors_and_never_poison_the_cache(short_trajectory, tmp_path):
    cache = tmp_path / "cache"
    original = load_trajectory(short_trajectory, 5, cache)
    files = sorted((short_trajectory / "Trajectory5").glob("*.csv"))
    pristine = {path: path.read_bytes() for path in files}
    rng = random.Random(0)
    outcomes = {"loaded": 0, "refused": 0}
    for _ in range(40):
        path = rng.choice(files)
        data = pristine[path]
        for _ in range(rng.randint(1, 3)):
            data = mutate(data, rng)
        path.write_bytes(data)
        entries = set(cache.iterdir())
        try:
            load_trajectory(short_trajectory, 5, cache)
            outcomes["loaded"] += 1
        except DataError as err:
            assert str(path) in str(err)
            assert set(cache.iterdir()) == entries  # bad content is never cached
            outcomes["refused"] += 1
        path.write_bytes(pristine[path])
    assert outcomes["refused"] > 20
    again = load_trajectory(short_trajectory, 5, cache)
    fresh = load_trajectory(short_trajectory, 5, tmp_path / "fresh-cache")
    for a, b, c in ((original.dvl, again.dvl, fresh.dvl), (original.imu, again.imu, fresh.imu),
                    (original.gt, again.gt, fresh.gt)):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
