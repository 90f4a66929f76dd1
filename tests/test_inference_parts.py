"""Inference by composition: one input-settings value read from data.* for the data module and inference alike, and
the trajectory predictor, the model-input table and the stream each served by any object of the LoadedEstimator
protocol, not by TrainedEstimator alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf, open_dict

from dvl_deeponet.data.akit import load_trajectory
from dvl_deeponet.data.attitude import Attitude
from dvl_deeponet.data.batch import BatchBuilder
from dvl_deeponet.data.envelope import Envelope
from dvl_deeponet.data.inputs import OUTAGE_DEFAULTS, InputSettings, Normalizer, read_input_settings
from dvl_deeponet.data.layout import DEFAULT_CHECKS
from dvl_deeponet.errors import ConfigError
from dvl_deeponet.inference.loading import TrainedEstimator, resolved
from dvl_deeponet.inference.stream import StreamingEstimator, replay
from dvl_deeponet.inference.table import ModelInputTable
from dvl_deeponet.inference.trajectories import TrajectoryPredictor
from dvl_deeponet.models.base import Estimator
from dvl_deeponet.models.build import build_estimator
from dvl_deeponet.scoring.predictions import PRED

REQUIRED = {"window": 2, "eval_from": 19, "use_imu": True, "partial_beams": False,
            "noise": {"scale": 0.007, "bias": 0.001, "sigma": 0.042}, "beam_angle_deg": 20.0,
            "azimuths_deg": [45.0, 135.0, 225.0, 315.0]}


def run_config(compose_cfg, *overrides: str):
    cfg = compose_cfg(*overrides)
    with open_dict(cfg):
        del cfg.hydra
    return resolved(cfg)


@pytest.mark.parametrize("overrides", [
    ("variant=I",),
    ("variant=III", "data.outage.every=3", "data.outage.max_missing=1", "data.noise.seed=7"),
    ("variant=II", "data.beam_angle_deg=25", "data.window=5", "data.noise.resample_train=true",
     "data.checks.ranges.acc=30", "data.imu_interval=authors"),
])
def test_the_data_module_and_inference_read_the_same_input_settings(compose_cfg, overrides):
    cfg = compose_cfg(*overrides)
    datamodule = instantiate(cfg.data, _convert_="all")  # its __init__ only: no file is read
    for data in (cfg.data, OmegaConf.to_container(cfg.data, resolve=True)):  # a config node or a plain mapping
        settings = read_input_settings(data)
        assert np.array_equal(settings.H, datamodule.H) and settings.checks == datamodule.checks
        assert (settings.noise, settings.noise_seed, settings.resample_train, settings.outage) == (
            datamodule.noise, datamodule.noise_seed, datamodule.resample_train, datamodule.outage)
        assert (settings.window, settings.eval_from, settings.use_imu, settings.partial_beams) == (
            datamodule.window, datamodule.eval_from, datamodule.use_imu, datamodule.partial_beams)
        assert (settings.attitude, settings.clock, settings.imu_interval) == (
            datamodule.attitude, datamodule.clock, datamodule.imu_interval)
        assert settings.gravity == datamodule.checks["gravity"]
        assert settings.ranges["acc"][0] == datamodule.checks["ranges"]["acc"]


def test_a_config_without_the_optional_keys_gets_their_defaults():
    settings = read_input_settings(REQUIRED)
    assert settings.outage == OUTAGE_DEFAULTS and settings.attitude == Attitude()
    assert settings.checks == {block: dict(values) for block, values in DEFAULT_CHECKS.items()}
    assert (settings.clock, settings.imu_interval, settings.noise_seed, settings.resample_train) == (
        "local", "previous", 0, False)
    limit, unit = settings.ranges["beam"]  # the DVL's range projected onto the beams
    assert limit == pytest.approx(10.0 * float(np.abs(settings.H).sum(axis=1).max())) and "projected" in unit


def test_a_checkpoints_alignment_overrides_the_configs_and_bad_values_are_refused():
    alignment = {"rotation": np.eye(3).tolist(), "bias": [0.1, 0.0, 0.0]}
    settings = read_input_settings(REQUIRED | {"attitude": {"source": "ins"}}, alignment)
    assert settings.attitude.alignment == alignment and settings.attitude.source == "ins"
    with pytest.raises(ConfigError, match=r"^data.checks.ranges.acc=-1: expected a positive finite number$"):
        read_input_settings(REQUIRED | {"checks": {"ranges": {"acc": -1.0}}})
    with pytest.raises(ConfigError, match=r"^data.attitude.source=sun: expected one of none, ins, ahrs$"):
        read_input_settings(REQUIRED | {"attitude": {"source": "sun"}})


@dataclass(frozen=True)
class Served:
    """A loaded estimator that is no TrainedEstimator: what the protocol declares, and nothing else."""

    estimator: Estimator
    builder: BatchBuilder
    settings: InputSettings
    envelope: Envelope | None
    model: str
    variant: str


@pytest.fixture(scope="module")
def traj(akit_root, parse_cache):
    return load_trajectory(akit_root, 4, parse_cache)


@pytest.mark.parametrize("variant", ["I", "III"])
def test_the_parts_serve_any_loaded_estimator_of_the_protocol(compose_cfg, traj, variant):
    """Each part reads only what LoadedEstimator declares: built on a plain dataclass, the predictor, the table and
    the stream give TrainedEstimator's velocities bit for bit."""
    cfg = run_config(compose_cfg, f"variant={variant}")
    torch.manual_seed(0)
    dim = 10 if cfg.variant.use_imu else 4
    trained = TrainedEstimator(build_estimator(cfg), Normalizer(np.zeros(dim), np.ones(dim), 300.0, 170.0), cfg)
    served = Served(trained.estimator, trained.builder, trained.settings, trained.envelope, trained.model,
                    trained.variant)
    predictor = TrajectoryPredictor(served)
    expected = trained.predict_trajectory(traj)
    assert predictor.predict_trajectory(traj).equals(expected)
    table = ModelInputTable(served, predictor)
    frame = table.model_input(traj)
    assert frame.equals(trained.model_input(traj))
    assert np.array_equal(table.predict_table(frame)[PRED].to_numpy(), expected[PRED].to_numpy())
    stream, feed = StreamingEstimator(served), list(replay(predictor, traj))[:25]
    for mine, theirs in zip(feed, list(trained.replay(traj))[:25], strict=True):  # NaN: a missing beam
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(mine, theirs, strict=True))
    v_hat = np.array([stream.step(*epoch) for epoch in feed])
    theirs = trained.stream()
    assert np.array_equal(v_hat, np.array([theirs.step(*epoch) for epoch in feed]))
    # the stream's window is float64 and its IMU means a mean of the samples: within rounding of the batch's
    np.testing.assert_allclose(v_hat, expected[PRED].to_numpy()[:25], rtol=0, atol=1e-6)
    assert trained.window == served.settings.window and trained.ranges is served.settings.ranges


def test_trained_estimator_reads_its_settings_once_and_serves_them(compose_cfg):
    cfg = run_config(compose_cfg, "variant=III", "data.noise.seed=5")
    trained = TrainedEstimator(build_estimator(cfg), Normalizer(np.zeros(10), np.ones(10), 0.0, 1.0), cfg)
    s = trained.settings
    assert (trained.window, trained.eval_from, trained.use_imu, trained.partial_beams, trained.noise_seed) == (
        s.window, s.eval_from, s.use_imu, s.partial_beams, 5)
    assert trained.H is s.H and trained.gravity is s.gravity and trained.attitude is s.attitude
    assert trained.builder is trained.builder  # one builder per loaded run, shared by its parts
