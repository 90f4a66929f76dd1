"""From a trained run to the vehicle: load a run's estimator, predict whole trajectories or one DVL epoch at a time.

    trained = TrainedEstimator.from_run("3f2c...", tracking_uri="sqlite:///mlflow.db")
    ensemble = TrainedEstimator.from_runs(["3f2c...", "9a1b..."])    # a seed ensemble: mean of the runs
    frame = trained.predict_trajectory(load_trajectory(root, 4))      # every epoch of a recorded trajectory
    stream = trained.stream()                                         # on the vehicle, one epoch at a time
    v_hat = stream.step(t, beams, imu)                                # beams (4,) m/s, NaN = missing beam

Both paths build the batch contract of docs/design.md exactly as `AkitDataModule` does: the same beam matrix,
the same noise model seeded by (data.noise.seed, trajectory id), the same outage masks, the statistics
saved with the checkpoint, so for epochs k >= data.eval_from `predict_trajectory` reproduces the run's
`test_predictions.csv`. Epochs before the first full window (k < W - 1), which the run never scores,
get a window padded by repeating epoch 0 ([0, .., 0, 1, .., k]); the stream pads the same way, so a
stream fed a trajectory epoch by epoch returns the batch predictions.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from .build import build_estimator  # the run's own construction (residual form included)
from .checks import check_targets, load_checkpoint
from .data.akit import IMU_RAW_SAMPLES, Trajectory
from .data.attitude import Attitude
from .data.datamodule import INPUTS_KEY, Batch, Normalizer, elapsed, epoch_inputs, input_settings, window_inputs
from .errors import ConfigError, InputError
from .guards import IMU_GROUPS, check_values, check_velocity, numbers, plausible_ranges, shown, table_numbers
from .models.base import Estimator
from .models.ensemble import SeedEnsemble
from .physics import beam_matrix, trajectory_rng
from .predictions import BEAMS, PRED, prediction_table

CHECKPOINT_PREFIX = "estimator."  # VelocityModule keeps the estimator under this attribute
# The model-input table (`TrainedEstimator.model_input`): one row per DVL epoch, the beams measured (m/s,
# NaN = missing; beam1..beam4 as in predictions.py, there the availability) and the epoch's IMU mean u_k.
IMU_COLUMNS = ["acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]
RAW_IMU_COLUMN = "imu_raw"  # per epoch the last 100 raw IMU samples (100 x 6), for estimators that read them


def padded_window_indices(n: int, window: int) -> np.ndarray:
    """Index matrix (n, W) of the windows [k-W+1 .. k] for every epoch k, indices below 0 clamped to epoch 0."""
    return np.clip(np.arange(n)[:, None] - window + 1 + np.arange(window)[None, :], 0, None)


def load_config(path: str | Path) -> DictConfig:
    """A run's config.yaml (resolved by MLflow logging, or Hydra's .hydra/config.yaml with interpolations)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config={path}: no such file (expected the run's config.yaml)")
    try:
        cfg = OmegaConf.load(path)
    except Exception as err:  # any YAML or OmegaConf failure is one user error
        raise ConfigError(f"config={path}: not a readable YAML config ({type(err).__name__}: {err})") from None
    if not isinstance(cfg, DictConfig) or not {"data", "model", "variant"} <= set(cfg.keys()):
        raise ConfigError(f"config={path}: expected a dvl_deeponet run config with data, model and variant")
    return resolved(cfg, str(path))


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
    ignored = {"seed", "logger.mlflow.run_name", "logger.run_name"}  # logger.run_name: runs logged before issue 12
    keys = sorted(k for k in set(flat[0]) | set(flat[1])
                  if k not in ignored and not re.fullmatch(r"callbacks\.\w+\.seed", k))  # seed_each_epoch: ${seed}
    return next((f"{k}={flat[0].get(k)!r} against {flat[1].get(k)!r}" for k in keys
                 if str(flat[0].get(k)) != str(flat[1].get(k))), "")


class TrainedEstimator:
    """A run's estimator (eval mode) with everything its inputs need: normalizer, beam geometry, window, noise."""

    def __init__(self, estimator: Estimator, normalizer: Normalizer, config: DictConfig,
                 run_id: str | None = None, alignment: dict | None = None):
        """Hold `estimator` in eval mode and read the input settings (data.*, variant.*) of the resolved config;
        `alignment`: the IMU alignment fitted in training (its checkpoint's), else the config's."""
        data = config.data
        self.estimator = estimator.eval()
        self.normalizer = normalizer
        self.config = config
        self.run_id = run_id
        # logger.run_name: runs logged before the loggers became a config group
        self.name = str(OmegaConf.select(config, "logger.mlflow.run_name")
                        or OmegaConf.select(config, "logger.run_name") or config.model.name)
        self.model = str(config.model.name)
        self.variant = str(config.variant.name)
        self.window = int(data.window)
        self.eval_from = int(data.eval_from)
        self.use_imu = bool(data.use_imu)  # what the data module was built with (= variant.use_imu)
        self.partial_beams = bool(data.partial_beams)
        self.H = beam_matrix(data.beam_angle_deg, list(data.azimuths_deg)).numpy()
        self.ranges = plausible_ranges(data.get("checks"), self.H)
        # resample_train is training-only: the inputs of validation, test and inference never change.
        attitude = OmegaConf.to_container(data.attitude) if data.get("attitude") else {}
        self.attitude = Attitude(**(attitude | (alignment or {})))
        self.noise, self.noise_seed, _, self.outage = input_settings(
            OmegaConf.to_container(data.noise, resolve=True),
            OmegaConf.to_container(data.outage) if data.get("outage") else None)

    # --- loading -------------------------------------------------------------------------------------

    @classmethod
    def from_run(cls, run_id: str, tracking_uri: str | None = None) -> TrainedEstimator:
        """The estimator of an MLflow run: its config.yaml and best checkpoint (none for model-based runs)."""
        import mlflow
        from mlflow.exceptions import MlflowException
        from mlflow.tracking import MlflowClient

        from .store import check_existing_store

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
                config = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path="config.yaml",
                                                             dst_path=tmp, tracking_uri=uri)
            except (MlflowException, OSError):
                raise ConfigError(f"run_id={run_id}: the run has no config.yaml artifact "
                                  "(not a dvl_deeponet.run run?)") from None
            checkpoints = sorted(a.path for a in client.list_artifacts(run_id, "checkpoints")
                                 if a.path.endswith(".ckpt"))
            # train.py logs only the best-validation checkpoint; prefer it if a run ever holds more.
            best = [p for p in checkpoints if Path(p).name.startswith("best")] or checkpoints
            checkpoint = shown = None
            if best:
                checkpoint = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=best[-1],
                                                                 dst_path=tmp, tracking_uri=uri)
                shown = f"runs:/{run_id}/{best[-1]}"
            return cls.from_config(config, checkpoint, run_id=run_id, shown=shown)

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
                    first.attitude != member.attitude):
                raise ConfigError(f"run_id={run_id}: cannot join an ensemble with run {run_ids[0]}: "
                                  f"{differs or 'other normalization statistics or IMU alignment'} (members may "
                                  "differ only in the seed)")
        estimator = SeedEnsemble([m.estimator for m in members])
        aligned = first.attitude.rotation is not None
        trained = cls(estimator, first.normalizer, first.config, run_id=",".join(run_ids),
                      alignment={"rotation": first.attitude.rotation, "bias": first.attitude.bias} if aligned else None)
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
                    run_id: str | None = None, shown: str | None = None) -> TrainedEstimator:
        """Build the estimator of `config`; load weights and normalizer from `checkpoint` (None: model-based).

        `shown` names the checkpoint in messages (a run's artifact rather than its downloaded copy)."""
        cfg = resolved(config) if isinstance(config, DictConfig) else load_config(config)
        check_targets(cfg, f"run_id={run_id}" if run_id else "config")
        node = cfg.model.estimator
        state, overrides, alignment = None, {}, None
        if checkpoint is not None:
            state = load_checkpoint(Path(checkpoint), shown=shown)
            if node.get("pretrained") and not node.get("frozen"):
                overrides["pretrained"] = None  # the checkpoint holds the trained weights: no released file needed
        estimator = build_estimator(cfg, **overrides)
        if state is None:
            if estimator.learnable:
                raise ConfigError(f"model={cfg.model.name} is trained, but no checkpoint was given "
                                  "(a run of a learnable estimator logs checkpoints/best-epoch=N.ckpt)")
            normalizer = identity_normalizer(10 if cfg.variant.use_imu else 4)  # model-based: branch/tau unused
        else:
            weights = {k.removeprefix(CHECKPOINT_PREFIX): v for k, v in state["state_dict"].items()
                       if k.startswith(CHECKPOINT_PREFIX)}
            try:
                estimator.load_weights(weights)  # with its fitted state (e.g. the gate's k, the filter's q)
            except RuntimeError as err:
                raise ConfigError(f"ckpt={shown or checkpoint} does not match model={cfg.model.name} of its "
                                  f"config: {str(err).splitlines()[0]}") from None
            # "AkitDataModule": Lightning's key of it, what checkpoints held before issue 26 (alignment: in the config)
            inputs = state.get(INPUTS_KEY) or state.get("AkitDataModule") or {}
            if not inputs.get("normalizer"):
                raise ConfigError(f"ckpt={shown or checkpoint}: holds no normalizer "
                                  f"(expected {INPUTS_KEY}.normalizer)")
            normalizer, alignment = Normalizer(**inputs["normalizer"]), inputs.get("alignment")
        return cls(estimator, normalizer, cfg, run_id=run_id, alignment=alignment)

    # --- inputs as the data module builds them -------------------------------------------------------

    @property
    def branch_dim(self) -> int:
        """D of the branch rows B_k (eq. 15): 10 with the IMU, 4 for DVL only."""
        return 10 if self.use_imu else 4

    def epoch_inputs(self, traj: Trajectory) -> dict[str, np.ndarray]:
        """Sensor inputs of every epoch (beams, mask, IMU mean, raw IMU), seeded by (noise seed, traj.id)."""
        rng = trajectory_rng(self.noise_seed, traj.id)
        return epoch_inputs(traj, self.H, self.noise, rng, self.partial_beams,
                            self.outage["every"], self.outage["max_missing"], self.attitude)

    def batch(self, inputs: dict[str, np.ndarray], rows: slice | None = None) -> Batch:
        """The batch contract for epochs `rows` of one trajectory, windows padded with epoch 0 (as make_samples)."""
        idx = padded_window_indices(len(inputs["t"]), self.window)[rows or slice(None)]
        sample = window_inputs(inputs, self.normalizer, idx, self.use_imu)
        return {name: torch.as_tensor(value, dtype=torch.float32) for name, value in sample.items()}

    @torch.inference_mode()
    def predict_trajectory(self, traj: Trajectory, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat at every DVL epoch k = 0..N-1 (columns as the run's test_predictions.csv)."""
        inputs = self.epoch_inputs(traj)
        v_hat = self.predict_inputs(inputs, batch_size)
        check_velocity(v_hat, self.ranges, where=lambda i: f"trajectory {traj.id}, DVL epoch {i[0]}: ")
        return prediction_table(np.full(len(v_hat), traj.id), inputs["t"], inputs["v"], v_hat, inputs["mask"])

    # --- the model-input table: what the MLflow model (mlflow_model.py) is fed --------------------------

    def check_recorded_imu(self, what: str) -> None:
        """Stop where the IMU arrives as recorded (tables, streams, exports) but the run compensated it."""
        if self.attitude.source != "none":
            raise ConfigError(f"{what}: this run's IMU inputs are gravity-compensated (data.attitude.source="
                              f"{self.attitude.source}), which needs the vehicle's attitude beside the IMU; {what} "
                              "takes the IMU as recorded and cannot serve it yet: predict on A-KIT trajectory files")

    def model_input(self, traj: Trajectory, raw_imu: bool | None = None) -> pd.DataFrame:
        """The input table of a recorded trajectory: trajectory, t, beam1..4 (NaN = missing), acc_x..gyro_z.

        Its rows are exactly what `predict_trajectory` feeds the estimator (same noise, outages, IMU means),
        so `predict_table(model_input(traj))` gives its velocities. With `raw_imu` (None: when the estimator
        reads them, as BeamsNetV1) it adds the column imu_raw, per epoch the last 100 raw IMU samples (100 x 6).
        """
        self.check_recorded_imu("a model-input table")
        inputs = self.epoch_inputs(traj)
        frame = pd.DataFrame({"trajectory": np.full(len(inputs["t"]), traj.id, dtype=np.int64), "t": inputs["t"]})
        frame[BEAMS] = np.where(inputs["mask"] > 0, inputs["y_full"], np.nan)
        frame[IMU_COLUMNS] = inputs["imu"]
        if raw_imu is None:
            raw_imu = self.reads_raw_imu(self.batch(inputs, slice(0, 1)))
        if raw_imu:
            frame[RAW_IMU_COLUMN] = list(inputs["imu_raw"])  # a (100, 6) array per cell: MLflow checks these fastest
        return frame

    def reads_raw_imu(self, batch: Batch | None = None) -> bool:
        """Whether the estimator reads batch['imu_raw'] (BeamsNetV1 does): its declared `inputs` (`batch`, which
        callers still pass, is not needed)."""
        return RAW_IMU_COLUMN in self.estimator.inputs

    def predict_table(self, frame: pd.DataFrame, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat for every row of a model-input table: trajectory, t, v_pred xyz (m/s), in the rows' order.

        Rows are grouped by trajectory and ordered by t within each, and every epoch gets the padded window
        of `predict_trajectory`, so a table holding whole trajectories gets that method's velocities. The
        estimator sees t since each trajectory's first row (any clock: UNIX time gives the same velocities).
        """
        numeric = self.check_table(frame)  # positions 0..n-1 and float64 values, whatever the caller's table holds
        v_hat = np.full((len(numeric), 3), np.nan)
        for _, rows in numeric.groupby("trajectory", sort=False):
            rows = rows.sort_values("t", kind="stable")  # the first row is the trajectory's first epoch (elapsed)
            v_hat[rows.index] = self.predict_inputs(self.table_inputs(rows), batch_size)
        check_velocity(v_hat, self.ranges, where=lambda i: f"model input: row {i[0]}: ")
        out = pd.DataFrame({"trajectory": frame["trajectory"].to_numpy(), "t": numeric["t"].to_numpy()})
        out[PRED] = v_hat
        return out

    def check_table(self, frame: pd.DataFrame) -> pd.DataFrame:
        """Stop on a table predict_table cannot serve: no rows, missing columns, cells that are not numbers,
        non-finite or implausible values (the run's data.checks.ranges), repeated times."""
        self.check_recorded_imu("a model-input table")
        needed = ["trajectory", "t", *BEAMS, *(IMU_COLUMNS if self.use_imu else [])]
        if missing := [c for c in needed if c not in frame.columns]:
            raise InputError(f"model input: missing columns {', '.join(missing)} (expected {', '.join(needed)}"
                             f"{'' if self.use_imu else ', the IMU columns optional'})")
        if len(frame) == 0:
            raise InputError("model input: the table has no rows (expected one row per DVL epoch)")
        columns = ["trajectory", "t", *BEAMS, *(c for c in IMU_COLUMNS if c in frame)]
        numeric = pd.DataFrame({c: table_numbers(frame, c) for c in columns})
        for column, ok, expected in [("trajectory", lambda x: np.isfinite(x) & (x == np.round(x)), "a whole number"),
                                     ("t", np.isfinite, "a finite time in s")]:
            if not ok(numeric[column].to_numpy()).all():
                row = int(np.argmax(~ok(numeric[column].to_numpy())))
                raise InputError(f"model input: row {row}, column {column}: {shown(frame[column].iloc[row])}, "
                                 f"expected {expected}")
        check_values(numeric[columns[2:]].to_numpy(), columns[2:], ["beam"] * 4 + IMU_GROUPS[:len(columns) - 6],
                     self.ranges, where=lambda i: f"model input: row {i[0]}, column ")
        if (none := numeric[BEAMS].isna().all(axis=1).to_numpy()).any():
            raise InputError(f"model input: row {int(np.argmax(none))}: all four beams are missing (expected at "
                             "least one measured beam, as in every training epoch)")
        if numeric.duplicated(["trajectory", "t"]).any():
            raise InputError("model input: a trajectory has two rows with the same t (expected one per DVL epoch)")
        if RAW_IMU_COLUMN in frame:
            for row, window in enumerate(frame[RAW_IMU_COLUMN]):
                field = f"model input: row {row}, column {RAW_IMU_COLUMN}"
                window = numbers(window, field)
                if window.shape != (IMU_RAW_SAMPLES, 6):
                    raise InputError(f"{field}: shape {window.shape}, expected ({IMU_RAW_SAMPLES}, 6): the last "
                                     f"{IMU_RAW_SAMPLES} IMU samples, acc xyz m/s^2, gyro xyz rad/s")
                check_values(window, IMU_COLUMNS, IMU_GROUPS, self.ranges,
                             where=lambda i, f=field: f"{f}, sample {i[0]}: ")
            numeric[RAW_IMU_COLUMN] = list(frame[RAW_IMU_COLUMN])
        return numeric

    def table_inputs(self, rows: pd.DataFrame) -> dict[str, np.ndarray]:
        """The epoch inputs (as `epoch_inputs`, without the target) of one trajectory's rows, ordered by t."""
        measured = rows[BEAMS].to_numpy(dtype=np.float64)
        available = np.isfinite(measured)
        has_imu = set(IMU_COLUMNS) <= set(rows)  # optional for a DVL-only variant, whose branch never reads it
        imu = rows[IMU_COLUMNS].to_numpy(dtype=np.float64) if has_imu else np.zeros((len(rows), 6))
        inputs = {
            "t": rows["t"].to_numpy(dtype=np.float64),
            "beams": np.where(available, measured, 0.0),  # y^p = M y (eq. 7): a missing beam enters as 0
            "mask": available.astype(np.float64),
            "imu": imu,
        }
        if RAW_IMU_COLUMN in rows:
            inputs["imu_raw"] = np.array([np.asarray(w, dtype=np.float64) for w in rows[RAW_IMU_COLUMN]])
        return inputs

    @torch.inference_mode()
    def predict_inputs(self, inputs: dict[str, np.ndarray], batch_size: int = 4096) -> np.ndarray:
        """v_hat (N, 3) of one trajectory's epoch inputs, batched as `predict_trajectory`; imu_raw optional."""
        n = len(inputs["t"])
        has_raw = "imu_raw" in inputs
        if not has_raw:  # a placeholder for window_inputs, dropped below: an estimator reading it fails clearly
            inputs = inputs | {"imu_raw": np.empty((n, 0, 6))}
        parts = []
        for i in range(0, n, batch_size):
            batch = self.batch(inputs, slice(i, i + batch_size))
            if not has_raw:
                del batch["imu_raw"]
            try:
                parts.append(self.forward(batch))
            except ConfigError:
                if not has_raw and self.reads_raw_imu(batch):
                    raise ConfigError(f"model input: model={self.model} reads the raw IMU window of every epoch: "
                                      f"give the column {RAW_IMU_COLUMN} (per epoch the last 100 IMU samples, "
                                      "100 x 6: acc xyz m/s^2, gyro xyz rad/s)") from None
                raise
        return torch.cat(parts).numpy()

    def forward(self, batch: Batch) -> torch.Tensor:
        """v_hat (B, 3) of an inference batch, which holds the inputs of the batch contract but no target."""
        try:
            return self.estimator(batch)
        except KeyError as err:  # e.g. an estimator that reads the target v, which a vehicle never has
            raise ConfigError(f"model={self.model} reads batch[{err.args[0]!r}], which inference does not provide "
                              f"(it provides {', '.join(batch)})") from None

    def replay(self, traj: Trajectory) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
        """What a vehicle would feed `StreamingEstimator.step` for a recorded trajectory: (t, beams, imu) per epoch.

        beams are the synthesised measured beams of `epoch_inputs` with NaN where a beam is missing;
        imu are the raw samples of (t_{k-1}, t_k], the interval whose mean is the data module's u_k.
        """
        inputs = self.epoch_inputs(traj)
        beams = np.where(inputs["mask"] > 0, inputs["y_full"], np.nan)
        start, end = traj._intervals()  # the data module's intervals, so the IMU means agree exactly
        for k, t in enumerate(inputs["t"]):
            yield float(t), beams[k], traj.imu[start[k]:end[k], 1:]

    def stream(self) -> StreamingEstimator:
        """A fresh epoch-by-epoch estimator (its own window history) sharing this estimator's weights."""
        self.check_recorded_imu("streaming")
        return StreamingEstimator(self)


def identity_normalizer(dim: int) -> Normalizer:
    """Mean 0, std 1: model-based estimators read raw beams, never the normalized branch or tau."""
    return Normalizer(np.zeros(dim), np.ones(dim), 0.0, 1.0)


class StreamingEstimator:
    """One DVL epoch at a time, as on the vehicle: keeps the last W epochs and the last 100 raw IMU samples.

    `step(t, beams, imu)` takes the epoch's time (s, any clock: the estimator sees the time since the stream's
    first epoch, as training sees the time since a trajectory's first epoch), its four beams (m/s, NaN =
    missing: mask 0 and value 0, the y^p = M y of eq. 7) and the raw IMU samples (n, 6) since the previous
    epoch (acc xyz m/s^2, gyro xyz rad/s), whose mean is u_k. Until W epochs have been seen the window is padded by
    repeating the first epoch, and until 100 IMU samples have been seen the raw IMU window by repeating
    the first sample, as `predict_trajectory` (and the data module's imu_raw) do. An epoch whose inputs are not
    finite, not of these shapes or beyond the run's data.checks.ranges is refused with an InputError.
    """

    def __init__(self, trained: TrainedEstimator):
        """A stream over `trained` (weights shared, history its own); starts empty."""
        self.trained = trained
        self.window = trained.window
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next step is a first epoch again."""
        self.rows: np.ndarray | None = None  # (W, 14): masked beams, mask, IMU mean per epoch (raw, float64)
        self.imu_raw: np.ndarray | None = None  # (100, 6) last raw IMU samples
        self.t: float | None = None
        self.t0: float | None = None  # the first epoch's time

    def push(self, t: float, beams, imu=None, mask=None) -> dict[str, np.ndarray]:
        """Add one epoch to the history; returns the raw window, the inputs of the exported model (export.py).

        Every input is checked before the history changes, so a refused epoch leaves the stream as it was."""
        t, beams, imu, available = self.checked(t, beams, imu, mask)
        if self.t0 is None:
            self.t0 = t  # the trajectory's first epoch: the estimator sees the time since it (datamodule.elapsed)
        self.t = t
        row = np.concatenate([np.where(available, beams, 0.0), available.astype(np.float64), imu.mean(axis=0)])
        if self.rows is None:  # first epoch: a full window of it, as padded_window_indices clamps to epoch 0
            self.rows = np.repeat(row[None], self.window, axis=0)
            self.imu_raw = np.repeat(imu[:1], IMU_RAW_SAMPLES, axis=0)
        else:
            self.rows = np.concatenate([self.rows[1:], row[None]])
        self.imu_raw = np.concatenate([self.imu_raw, imu])[-IMU_RAW_SAMPLES:]
        return {
            "beams": self.rows[None, :, 0:4].astype(np.float32),
            "mask": self.rows[None, :, 4:8].astype(np.float32),
            "imu": self.rows[None, :, 8:14].astype(np.float32),
            "t": elapsed(np.array([[t]]), self.t0),  # float64, seconds since the stream's first epoch
            "imu_raw": self.imu_raw[None].astype(np.float32),
        }

    def checked(self, t, beams, imu, mask) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """(t, beams, imu samples, availability) of one epoch as float64, exact shapes, finite and plausible values
        (the run's data.checks.ranges); an InputError naming the field otherwise. Nothing is reshaped or clipped."""
        trained = self.trained
        t = numbers(t, "t")
        if t.shape != () or not np.isfinite(t):
            raise InputError(f"t={t}: expected one finite time in s")
        t = float(t)
        if self.t is not None and not t > self.t:
            raise InputError(f"t={t}: expected a time after the previous epoch's t={self.t}")
        beams = numbers(beams, "beams")
        if beams.shape != (4,):
            raise InputError(f"beams: expected 4 values (m/s, NaN = missing), got shape {beams.shape}")
        available = np.ones(4, bool)
        if mask is not None:
            mask = numbers(mask, "mask")
            if mask.shape != (4,) or not np.isfinite(mask).all():
                raise InputError(f"mask: expected 4 finite values (1 = measured, 0 = missing), got {mask.tolist()}")
            available = mask > 0
        # a beam the mask removes never enters (y^p = M y): whatever it holds is not checked
        check_values(np.where(available, beams, np.nan), [f"beams[{i}]" for i in range(4)], ["beam"] * 4,
                     trained.ranges)
        available &= np.isfinite(beams)
        if not available.any():
            raise InputError("beams: all four beams are missing (expected at least one measured beam, as in every "
                             "training epoch)")
        imu = np.empty((0, 6)) if imu is None else numbers(imu, "imu")
        if imu.ndim != 2 or imu.shape[1] != 6:
            raise InputError(f"imu: shape {imu.shape}, expected (n, 6): the n raw IMU samples since the previous "
                             "epoch, one per row (acc xyz m/s^2, gyro xyz rad/s)")
        if len(imu) == 0:
            if trained.use_imu:
                raise InputError(f"imu: model={trained.model} (variant {trained.variant}) needs the IMU "
                                 "samples since the previous epoch, got none")
            imu = np.zeros((1, 6))  # DVL-only estimators never read it
        check_values(imu, [f"{i}] ({c})" for i, c in enumerate(IMU_COLUMNS)], IMU_GROUPS, trained.ranges,
                     where=lambda i: f"imu[{i[0]}, ")  # e.g. imu[12, 3] (gyro_x): sample 12, column 3
        return t, beams, imu, available

    def batch(self) -> Batch:
        """The batch contract (B = 1) of the current window, normalized in float64 as the data module does."""
        norm, rows = self.trained.normalizer, self.rows
        channels = rows[:, np.r_[0:4, 8:14]] if self.trained.use_imu else rows[:, 0:4]
        sample = {
            "branch": norm.branch(channels)[None],
            "tau": norm.tau(elapsed(np.array([[self.t]]), self.t0)),
            "beams": rows[None, :, 0:4],
            "mask": rows[None, :, 4:8],
            "imu_raw": self.imu_raw[None],
            "y": rows[None, -1, 0:4],
        }
        return {name: torch.from_numpy(value.astype(np.float32)) for name, value in sample.items()}

    @torch.inference_mode()
    def step(self, t: float, beams, imu=None, mask=None) -> np.ndarray:
        """v_hat (3,) in m/s (body frame) at this epoch; `mask` optionally marks available beams (1) explicitly.

        A v_hat that is not finite or beyond data.checks.ranges.dvl_velocity is refused (InputError); the epoch
        stays in the history, as it was measured."""
        self.push(t, beams, imu, mask)
        v_hat = self.trained.forward(self.batch()).numpy().astype(np.float64)
        check_velocity(v_hat, self.trained.ranges, where=lambda i: f"t={self.t}: ")
        return v_hat[0]
