"""From a trained run to the vehicle: load a run's estimator, predict whole trajectories or one DVL epoch at a time.

    trained = TrainedEstimator.from_run("3f2c...", tracking_uri="sqlite:///mlflow.db")
    ensemble = TrainedEstimator.from_runs(["3f2c...", "9a1b..."])    # a seed ensemble: mean of the runs
    frame = trained.predict_trajectory(load_trajectory(root, 4))      # every epoch of a recorded trajectory
    stream = trained.stream()                                         # on the vehicle, one epoch at a time
    v_hat = stream.step(t, beams, imu)                                # beams (4,) m/s, NaN = missing beam
    v_hat, P, fallback = stream.estimate(t, beams, imu)               # instead: with its covariance (3, 3) or None

Loading is here: `TrainedEstimator` is the loaded estimator (its estimator, normalizer, config, the input settings
of data.* read once by data.inputs.read_input_settings, its envelope). The parts beside receive it through
trajectories.LoadedEstimator: trajectories.py (whole trajectories), table.py (the MLflow model's input table) and
stream.py (one epoch at a time). Every path builds the batch contract of docs/design.md with data/batch.py's
BatchBuilder, as `AkitDataModule` does: the same beam matrix, the same noise model seeded by (data.noise.seed,
trajectory id), the same outage masks, the statistics saved with the checkpoint, so for epochs k >= data.eval_from
`predict_trajectory` reproduces the run's `test_predictions.csv`. Epochs before the first full window (k < W - 1),
which the run never scores, get a window padded by repeating epoch 0 ([0, .., 0, 1, .., k]); the stream pads the
same way, so a stream fed a trajectory epoch by epoch returns the batch predictions.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterator, Sequence
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from ..config.files import load_checkpoint
from ..config.stored import read_config
from ..data.akit import Trajectory
from ..data.batch import Batch, BatchBuilder, branch_dim
from ..data.envelope import Envelope
from ..data.inputs import INPUTS_KEY, Normalizer, read_input_settings
from ..errors import ConfigError
from ..models.base import Estimator
from ..models.build import build_estimator
from ..models.ensemble import SeedEnsemble
from ..tracking.versions import upgraded_checkpoint, upgraded_config
from .guards import check_recorded_imu
from .stream import StreamingEstimator, open_stream, replay
from .table import IMU_COLUMNS, ModelInputTable
from .trajectories import (
    RAW_IMU_COLUMN,
    TrajectoryPredictor,
    estimate,
    forward,
    padded_window_indices,
    reads_imu,
    reads_raw_imu,
    reads_time,
)

__all__ = ["IMU_COLUMNS", "RAW_IMU_COLUMN", "StreamingEstimator", "TrainedEstimator", "identity_normalizer",
           "padded_window_indices"]  # the stream, the table and the windows live beside; imported from here too

CHECKPOINT_PREFIX = "estimator."  # VelocityModule keeps the estimator under this attribute


def load_config(path: str | Path, stored: bool = False, option: str | None = None) -> DictConfig:
    """A run's config.yaml as data (stored_config.read_config): a store's (`stored`: resolved when logged, so an
    interpolation is refused) or a run's own .hydra/config.yaml (its references resolved, bounded)."""
    return read_config(path, option or f"config={path}", stored)


def resolved(cfg: DictConfig, where: str = "config") -> DictConfig:
    """A copy with every interpolation resolved, so that sub-nodes (model.estimator) stand alone; without the
    loggers beside MLflow, which say where the training process wrote (e.g. ${hydra:runtime.output_dir})."""
    cfg = cfg.copy()
    with open_dict(cfg):
        for name in [n for n in cfg.get("logger", {}) if n != "mlflow"]:
            del cfg.logger[name]
    try:
        return OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    except Exception as err:  # e.g. ${oc.env:...} of a variable this machine does not have
        raise ConfigError(f"{where}: cannot resolve its interpolations ({type(err).__name__}: {err})") from None


def default_config_path(checkpoint: Path) -> Path:
    """The config of a checkpoint: config.yaml beside it, else the Hydra output folder's .hydra/config.yaml.

    A run's checkpoint lives in outputs/DATE/TIME-RUN/checkpoints/, so its Hydra config is
    checkpoint.parent.parent/.hydra/config.yaml.
    """
    candidates = [checkpoint.parent / "config.yaml", checkpoint.parent.parent / ".hydra" / "config.yaml"]
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(f"ckpt={checkpoint}: no config found at {' or '.join(map(str, candidates))}; "
                      "pass the run's config.yaml (config=...)")


def config_difference(a: DictConfig, b: DictConfig) -> str:
    """The first config key (dotted) whose values differ, ignoring the seed and the run's name; '' if none."""
    flat = [pd.json_normalize(OmegaConf.to_container(c), sep=".").iloc[0].to_dict() for c in (a, b)]
    ignored = {"seed", "logger.mlflow.run_name"}
    keys = sorted(k for k in set(flat[0]) | set(flat[1])
                  if k not in ignored and not re.fullmatch(r"callbacks\.\w+\.seed", k))  # seed_each_epoch: ${seed}
    return next((f"{k}={flat[0].get(k)!r} against {flat[1].get(k)!r}" for k in keys
                 if str(flat[0].get(k)) != str(flat[1].get(k))), "")


def _setting(name: str, doc: str) -> property:
    """A read-only attribute of TrainedEstimator that is its input settings' `name`."""
    return property(lambda self: getattr(self.settings, name), doc=doc)


class TrainedEstimator:
    """A run's estimator (eval mode) with everything its inputs need: normalizer, beam geometry, window, noise.

    This is the loaded estimator (trajectories.LoadedEstimator): loading and what was loaded. Its trajectory
    predictor (`predictor`), model-input table (`table`) and streams receive it as one; the methods below hand
    each call to them."""

    def __init__(self, estimator: Estimator, normalizer: Normalizer, config: DictConfig,
                 run_id: str | None = None, alignment: dict | None = None, envelope: Envelope | None = None):
        """Hold `estimator` in eval mode with the input settings of its resolved config.

        Args:
            estimator: the run's estimator, weights loaded.
            normalizer: the input statistics of its checkpoint (an identity for a model-based estimator).
            config: the run's resolved config; its data.* are read once (data.inputs.read_input_settings).
            run_id: the MLflow run (comma-separated: a seed ensemble's), None for a checkpoint or config.
            alignment: the IMU alignment fitted in training (its checkpoint's), else the config's.
            envelope: what its training inputs were (its checkpoint's); None: nothing trained, every input its
                checks pass is served."""
        self.estimator = estimator.eval()
        self.normalizer = normalizer
        self.envelope = envelope
        self.config = config
        self.run_id = run_id
        self.name = str(OmegaConf.select(config, "logger.mlflow.run_name") or config.model.name)
        self.model = str(config.model.name)
        self.variant = str(config.variant.name)
        # resample_train is training-only: the inputs of validation, test and inference never change.
        self.settings = read_input_settings(config.data, alignment)
        self.predictor = TrajectoryPredictor(self)
        self.table = ModelInputTable(self, self.predictor)

    window = _setting("window", "W, epochs of history per prediction (data.window).")
    eval_from = _setting("eval_from", "The first epoch of a trajectory the run scores (data.eval_from).")
    use_imu = _setting("use_imu", "Whether the inputs hold the IMU (data.use_imu = variant.use_imu).")
    partial_beams = _setting("partial_beams", "Whether beams go missing (data.partial_beams).")
    H = _setting("H", "The beam matrix (4, 3) of eq. 1 (data.beam_angle_deg, data.azimuths_deg).")
    ranges = _setting("ranges", "The plausible |value| of each input group and of v_hat (data.checks.ranges).")
    gravity = _setting("gravity", "data.checks.gravity: the accelerometer's norm around gravity.")
    attitude = _setting("attitude", "data.attitude, with the IMU alignment fitted in training.")
    noise = _setting("noise", "The beam error model of eq. 44 (data.noise).")
    noise_seed = _setting("noise_seed", "data.noise.seed: a trajectory's draw is seeded by (it, trajectory id).")
    outage = _setting("outage", "data.outage: every, max_missing, subsets.")

    @cached_property
    def builder(self) -> BatchBuilder:
        """The batch builder of this run's normalizer and variant (data.batch), the one the data module used."""
        return BatchBuilder(self.normalizer, self.use_imu)

    @property
    def reads_time(self) -> bool:
        """Whether the estimator reads the time since a trajectory's first epoch (trajectories.reads_time)."""
        return reads_time(self)

    @property
    def reads_imu(self) -> bool:
        """Whether the estimator reads the IMU (trajectories.reads_imu)."""
        return reads_imu(self)

    def reads_raw_imu(self) -> bool:
        """Whether the estimator reads batch['imu_raw'] (BeamsNetV1 does): its declared `inputs`."""
        return reads_raw_imu(self)

    def forward(self, batch: Batch) -> torch.Tensor:
        """v_hat (B, 3) of an inference batch (trajectories.forward)."""
        return forward(self, batch)

    @property
    def reports_covariance(self) -> bool:
        """Whether its estimator reports a covariance (Estimator.reports_covariance): then every path gives it."""
        return self.estimator.reports_covariance

    def estimate(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
        """v_hat (B, 3) and its covariance (B, 3, 3) or None of an inference batch (trajectories.estimate)."""
        return estimate(self, batch)

    def check_recorded_imu(self, what: str) -> None:
        """Stop where `what` takes the IMU as recorded but the run compensated it (guards.check_recorded_imu)."""
        check_recorded_imu(self.attitude, what)

    # --- whole trajectories, the model-input table, the stream: the parts' methods ---------------------

    def epoch_inputs(self, traj: Trajectory) -> dict[str, np.ndarray]:
        """Sensor inputs of every epoch (TrajectoryPredictor.epoch_inputs)."""
        return self.predictor.epoch_inputs(traj)

    def batch(self, inputs: dict[str, np.ndarray], rows: slice | None = None) -> Batch:
        """The batch contract for epochs `rows` of one trajectory (TrajectoryPredictor.batch)."""
        return self.predictor.batch(inputs, rows)

    def predict_trajectory(self, traj: Trajectory, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat at every DVL epoch of a recorded trajectory (TrajectoryPredictor.predict_trajectory)."""
        return self.predictor.predict_trajectory(traj, batch_size)

    def model_input(self, traj: Trajectory, raw_imu: bool | None = None) -> pd.DataFrame:
        """The model-input table of a recorded trajectory (ModelInputTable.model_input)."""
        return self.table.model_input(traj, raw_imu)

    def predict_table(self, frame: pd.DataFrame, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat for every row of a model-input table (ModelInputTable.predict_table)."""
        return self.table.predict_table(frame, batch_size)

    def check_table(self, frame: pd.DataFrame) -> pd.DataFrame:
        """A model-input table checked and as float64 (ModelInputTable.check_table)."""
        return self.table.check_table(frame)

    def table_inputs(self, rows: pd.DataFrame) -> dict[str, np.ndarray]:
        """The epoch inputs of one trajectory's rows (ModelInputTable.table_inputs)."""
        return self.table.table_inputs(rows)

    def replay(self, traj: Trajectory) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
        """What a vehicle would feed the stream for a recorded trajectory (stream.replay)."""
        return replay(self.predictor, traj)

    def stream(self) -> StreamingEstimator:
        """A fresh epoch-by-epoch estimator sharing this estimator's weights (stream.open_stream)."""
        return open_stream(self)

    # --- loading -------------------------------------------------------------------------------------

    @classmethod
    def from_run(cls, run_id: str, tracking_uri: str | None = None) -> TrainedEstimator:
        """The estimator of an MLflow run: its config.yaml and best checkpoint (none for model-based runs)."""
        return cls.from_loaded(load_run(run_id, tracking_uri))

    @classmethod
    def from_runs(cls, run_ids: Sequence[str], tracking_uri: str | None = None) -> TrainedEstimator:
        """The seed ensemble of several runs (models.ensemble.SeedEnsemble); one run id gives that run alone.

        The runs must be one estimator in one setting: configs equal up to the seed, equal normalizers.
        """
        members = [cls.from_run(run_id, tracking_uri) for run_id in run_ids]
        if len(members) == 1:
            return members[0]
        first = members[0]
        for run_id, member in zip(run_ids[1:], members[1:], strict=True):
            differs = config_difference(first.config, member.config)
            if differs or first.normalizer.state_dict() != member.normalizer.state_dict() or (
                    first.attitude != member.attitude) or first.envelope != member.envelope:
                raise ConfigError(f"run_id={run_id}: cannot join an ensemble with run {run_ids[0]}: "
                                  f"{differs or 'other normalization statistics, IMU alignment or training inputs'} "
                                  "(members may differ only in the seed)")
        estimator = SeedEnsemble([m.estimator for m in members])
        trained = cls(estimator, first.normalizer, first.config, run_id=",".join(run_ids),
                      alignment=first.attitude.alignment, envelope=first.envelope)
        trained.name = f"{first.name} + {len(members) - 1} more seeds (ensemble)"
        return trained

    @classmethod
    def from_checkpoint(cls, path: str | Path, config: str | Path | DictConfig | None = None) -> TrainedEstimator:
        """A Lightning checkpoint of a run; config defaults to config.yaml beside it or the Hydra .hydra/config.yaml."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"ckpt={path}: no such checkpoint file")
        return cls.from_config(default_config_path(path) if config is None else config, path)

    @classmethod
    def from_config(cls, config: str | Path | DictConfig, checkpoint: str | Path | None = None,
                    run_id: str | None = None, shown: str | None = None, stored: bool = False) -> TrainedEstimator:
        """Build the estimator of `config` (a path: read as data, stored_config); load weights and normalizer from
        `checkpoint` (None: model-based).

        `shown` names the checkpoint in messages (a run's artifact rather than its downloaded copy); `stored`: the
        config came from a store (resolved when logged: an interpolation is refused)."""
        where = f"run_id={run_id}" if run_id else "config"
        cfg = upgraded_config(resolved(config) if isinstance(config, DictConfig) else load_config(
            config, stored, f"{where}: config.yaml" if run_id else None))
        check_local_clock(cfg, where)  # before anything is built or read for a run that cannot be served
        return cls.from_loaded(load_estimator(cfg, checkpoint, run_id, shown, stored))

    @classmethod
    def from_loaded(cls, loaded: Loaded) -> TrainedEstimator:
        """Serve a loaded estimator; refused where its inputs exist only inside A-KIT's thirteen trajectories."""
        check_local_clock(loaded.config, loaded.where)
        return cls(loaded.estimator, loaded.normalizer, loaded.config, run_id=loaded.run_id, alignment=loaded.alignment,
                   envelope=loaded.envelope)


def check_local_clock(cfg: DictConfig, where: str) -> None:
    """Refuse a run whose trunk read the time on one clock through A-KIT's thirteen trajectories: no other
    trajectory is on that clock, so it can be scored by its own run only."""
    if cfg.data.clock != "local":
        raise ConfigError(f"{where}: data.clock={cfg.data.clock}, its trunk reads each epoch's time on one clock "
                          "through A-KIT's thirteen trajectories (protocol=authors), which no other trajectory is "
                          "on: it is scored by its own run only")


class Loaded(NamedTuple):
    """A run's estimator as its files make it: the config (data), the estimator with its weights and fitted state,
    the input statistics of its checkpoint; `where` names it in messages."""

    config: DictConfig
    estimator: Estimator
    normalizer: Normalizer
    alignment: dict | None
    envelope: Envelope | None
    run_id: str | None
    where: str


def load_run(run_id: str, tracking_uri: str | None = None) -> Loaded:
    """The estimator of a FINISHED MLflow run from its config.yaml and best checkpoint, downloaded into a fresh
    folder: the config read as data, its targets allow-listed, the checkpoint read as tensors only."""
    import mlflow
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from ..tracking.store import check_existing_store, configure_mlflow

    configure_mlflow()  # a library call too: no progress bar per artifact read
    uri = tracking_uri or mlflow.get_tracking_uri()
    check_existing_store(uri)
    client = MlflowClient(uri)
    try:
        status = client.get_run(run_id).info.status
    except MlflowException as err:
        if err.error_code == "RESOURCE_DOES_NOT_EXIST" or "not found" in str(err).lower():
            raise ConfigError(f"run_id={run_id}: no such MLflow run in {uri}") from None
        raise ConfigError(f"run_id={run_id}: cannot read it from {uri} ({err.message})") from None
    if status != "FINISHED":  # a failed, killed or unfinished run holds no estimator that was tested
        raise ConfigError(f"run_id={run_id}: the run is {status}, not FINISHED: it has no trained estimator "
                          "to load (see its log, rerun it)")
    with tempfile.TemporaryDirectory() as tmp:
        try:
            config = client.download_artifacts(run_id, "config.yaml", tmp)
        except (MlflowException, OSError):
            raise ConfigError(f"run_id={run_id}: the run has no config.yaml artifact "
                              "(not a dvl_deeponet.run run?)") from None
        checkpoints = sorted(a.path for a in client.list_artifacts(run_id, "checkpoints") if a.path.endswith(".ckpt"))
        # train.py logs only the best-validation checkpoint; prefer it if a run ever holds more.
        best = [p for p in checkpoints if Path(p).name.startswith("best")] or checkpoints
        checkpoint = shown = None
        if best:
            checkpoint = client.download_artifacts(run_id, best[-1], tmp)
            shown = f"runs:/{run_id}/{best[-1]}"
        return load_estimator(config, checkpoint, run_id, shown, stored=True)


def load_estimator(config: str | Path | DictConfig, checkpoint: str | Path | None = None, run_id: str | None = None,
                   shown: str | None = None, stored: bool = False) -> Loaded:
    """The estimator of `config` (a path: read as data, `stored`: from a store, so no interpolation) with the weights,
    fitted state and normalizer of `checkpoint` (None: a model-based estimator, nothing trained)."""
    where = f"run_id={run_id}" if run_id else "config"
    cfg = upgraded_config(resolved(config) if isinstance(config, DictConfig) else load_config(
        config, stored, f"{where}: config.yaml" if run_id else None))
    node = cfg.model.estimator
    state, overrides, alignment, envelope = None, {}, None, None
    if checkpoint is not None:
        state = upgraded_checkpoint(load_checkpoint(Path(checkpoint), shown=shown))
        if node.get("pretrained") and not node.get("frozen"):
            overrides["pretrained"] = None  # the checkpoint holds the trained weights: no released file needed
    estimator = build_estimator(cfg, where, **overrides)
    if state is None:
        if estimator.learnable:
            raise ConfigError(f"model={cfg.model.name} is trained, but no checkpoint was given "
                              "(a run of a learnable estimator logs checkpoints/best-epoch=N.ckpt)")
        normalizer = identity_normalizer(branch_dim(cfg.variant.use_imu))  # model-based: branch/tau unused
    else:
        weights = {k.removeprefix(CHECKPOINT_PREFIX): v for k, v in state["state_dict"].items()
                   if k.startswith(CHECKPOINT_PREFIX)}
        try:
            estimator.load_weights(weights)  # with its fitted state (e.g. the gate's k, the filter's q)
        except RuntimeError as err:
            raise ConfigError(f"ckpt={shown or checkpoint} does not match model={cfg.model.name} of its "
                              f"config: {str(err).splitlines()[0]}") from None
        inputs = state.get(INPUTS_KEY) or {}
        if not inputs.get("normalizer"):
            raise ConfigError(f"ckpt={shown or checkpoint}: holds no normalizer "
                              f"(expected {INPUTS_KEY}.normalizer)")
        normalizer, alignment = Normalizer(**inputs["normalizer"]), inputs.get("alignment")
        if estimator.learnable:  # what training saw; a model-based estimator serves every input its checks pass
            envelope = Envelope.from_state(inputs.get("envelope"))  # none in checkpoints written before it was kept
    return Loaded(cfg, estimator.eval(), normalizer, alignment, envelope, run_id, where)


def identity_normalizer(dim: int) -> Normalizer:
    """Mean 0, std 1: model-based estimators read raw beams, never the normalized branch or tau."""
    return Normalizer(np.zeros(dim), np.ones(dim), 0.0, 1.0)
