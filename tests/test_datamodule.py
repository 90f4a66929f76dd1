"""The data module: windows, splits, normalization from training only, shapes of every variant."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from dvl_deeponet.data.datamodule import AkitDataModule
from dvl_deeponet.data.inputs import window_indices
from dvl_deeponet.errors import ConfigError, DataError
from dvl_deeponet.physics import beam_matrix

S1 = {"train": [1, 6, 7, 8, 9, 10, 11, 12, 13], "val": [2, 3], "test": [4, 5]}


def datamodule(akit_root, parse_cache, **kwargs) -> AkitDataModule:
    dm = AkitDataModule(split=kwargs.pop("split", S1), root=str(akit_root), cache_dir=str(parse_cache), **kwargs)
    dm.setup()
    return dm


@pytest.mark.parametrize(("variant", "dim"), [("I", 10), ("II", 4), ("III", 10)])
def test_shapes_of_every_variant(compose_cfg, variant, dim):
    cfg = compose_cfg(f"variant={variant}", "data.window=5")
    dm = instantiate(cfg.data, _convert_="all")
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    b = 128
    shapes = {"branch": (b, 5, dim), "tau": (b, 1), "beams": (b, 5, 4), "mask": (b, 5, 4), "imu": (b, 5, 6),
              "imu_raw": (b, 100, 6), "y": (b, 4), "y_full": (b, 4), "v": (b, 3), "t": (b,), "traj": (b,)}
    assert {k: tuple(v.shape) for k, v in batch.items()} == shapes
    draw = dm.draw_samples("val", 0)  # what a drift on validation is computed from: R_k, dt_k too
    n = len(draw["v"])
    assert {k: tuple(v.shape) for k, v in draw.items()} == {k: (n, *shape[1:]) for k, shape in shapes.items()} | {
        "rotation": (n, 3, 3), "dt": (n,)}
    assert len(dm.train_dataloader()) == -(-9 * (400 - 4) // 128)
    [test] = list(dm.test_dataloader())
    assert len(test["v"]) == 2 * (400 - 19)
    missing = (test["mask"][:, -1] == 0).any(dim=1)
    assert missing.any() == (variant == "III")


def test_windows_never_cross_trajectories(akit_root, parse_cache):
    dm = datamodule(akit_root, parse_cache, window=7)
    train = dm.samples["train"]
    for traj_id in S1["train"]:
        rows = train["traj"] == traj_id
        t = dm.trajectories[traj_id].t
        assert rows.sum() == len(t) - 6
        # The window ending at epoch k holds that trajectory's beams k-6..k, in order.
        k = np.rint(train["t"][rows].numpy() / np.diff(t).mean()).astype(int)
        measured = dm.epoch_inputs(traj_id)["beams"]
        np.testing.assert_allclose(train["beams"][rows].numpy(), measured[k[:, None] - 6 + np.arange(7)], atol=1e-6)
    idx = window_indices(10, 3, 0)
    assert idx[0].tolist() == [0, 1, 2] and idx[-1].tolist() == [7, 8, 9]


def test_every_window_is_scored_on_the_same_epochs(akit_root, parse_cache):
    short = datamodule(akit_root, parse_cache, window=1)
    long = datamodule(akit_root, parse_cache, window=20)
    for split in ("val", "test"):
        torch.testing.assert_close(short.samples[split]["t"], long.samples[split]["t"])
        torch.testing.assert_close(short.samples[split]["y"], long.samples[split]["y"])
        assert short.samples[split]["t"].min() == pytest.approx(19 * 400 / 399)


def test_test_inputs_are_identical_across_variants_and_seeded(akit_root, parse_cache):
    a = datamodule(akit_root, parse_cache, use_imu=False)
    b = datamodule(akit_root, parse_cache, use_imu=True, partial_beams=True)
    torch.testing.assert_close(a.samples["test"]["y_full"], b.samples["test"]["y_full"])
    c = datamodule(akit_root, parse_cache, noise={"seed": 1})
    assert not torch.allclose(a.samples["test"]["y_full"], c.samples["test"]["y_full"])
    H = beam_matrix().float()
    clean = a.samples["test"]["v"] @ H.T
    err = a.samples["test"]["y_full"] - 1.007 * clean - 0.001
    assert err.std().item() == pytest.approx(0.042, rel=0.05)


def test_no_validation_or_test_trajectory_reaches_training(akit_root, parse_cache, tmp_path):
    """Replace the val/test trajectories by other files: training samples and statistics stay bit-identical."""
    root = tmp_path / "akit"
    swap = {2: 3, 3: 2, 4: 5, 5: 4}  # validation and test trajectories trade their files
    for i in range(1, 14):
        (root / f"Trajectory{i}").mkdir(parents=True)
        for sensor in ("DVL", "IMU", "GT"):
            j = swap.get(i, i)
            shutil.copy(akit_root / f"Trajectory{j}" / f"{sensor}_trajectory{j}.csv",
                        root / f"Trajectory{i}" / f"{sensor}_trajectory{i}.csv")
    original = datamodule(akit_root, parse_cache)
    shuffled = datamodule(root, tmp_path / "cache")
    assert not torch.equal(original.samples["test"]["v"], shuffled.samples["test"]["v"])
    for key, value in original.samples["train"].items():
        assert torch.equal(value, shuffled.samples["train"][key]), key
    assert original.normalizer.state_dict() == shuffled.normalizer.state_dict()


def test_resampled_training_noise_changes_per_epoch_but_not_validation(akit_root, parse_cache):
    dm = datamodule(akit_root, parse_cache, noise={"resample_train": True})
    first, second = dm.train_samples(0), dm.train_samples(1)
    torch.testing.assert_close(first["v"], second["v"])
    assert not torch.allclose(first["y"], second["y"])
    fixed = datamodule(akit_root, parse_cache)
    assert torch.equal(fixed.train_samples(0)["y"], fixed.train_samples(5)["y"])


def test_normalization_state_travels_with_the_checkpoint(akit_root, parse_cache):
    dm = datamodule(akit_root, parse_cache)
    state = dm.state_dict()
    fresh = AkitDataModule(split=S1, root=str(akit_root))
    fresh.load_state_dict(state)
    assert fresh.normalizer.state_dict() == dm.normalizer.state_dict()
    assert len(state["normalizer"]["branch_mean"]) == 10
    assert state["alignment"] is None  # data.attitude.source=none: the IMU as recorded


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"window": 0}, r"data.window=0: expected a window of at least 1"),
    ({"window": 21}, r"data.window=21 is larger than data.eval_from \+ 1 = 20"),
    ({"split": {"train": [1, 2], "val": [2], "test": [3]}}, r"overlap"),
    ({"split": {"train": [1, 14], "val": [2], "test": [3]}}, r"split.train=\[1, 14\]: expected trajectory ids"),
])
def test_bad_configuration_is_named(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        AkitDataModule(split=kwargs.pop("split", S1), **kwargs)


def test_missing_data_root_offers_the_download(tmp_path):
    dm = AkitDataModule(split=S1, root=str(tmp_path / "none"))
    with pytest.raises(DataError, match=r"data.root=.*none does not exist.*data.download=true"):
        dm.setup()
