"""A trained run's predictions on whole trajectories: its epoch inputs, their batches, v_hat per epoch.

`LoadedEstimator` is what every inference path reads of a loaded run (inference.TrainedEstimator is one): the
estimator, its batch builder, the input settings of data.*, its envelope. `TrajectoryPredictor` receives one and
builds the batch with data.batch, as the data module does, so for epochs k >= data.eval_from a trajectory's v_hat
and covariance are the run's test predictions; the model-input table and the stream receive the same loaded estimator.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
import pandas as pd
import torch

from ..data.akit import Trajectory
from ..data.batch import Batch, BatchBuilder
from ..data.inputs import InputSettings, epoch_inputs
from ..errors import ConfigError
from ..physics import trajectory_rng
from ..scoring.predictions import prediction_table
from .guards import check_covariance, check_envelope, check_velocity

if TYPE_CHECKING:
    from ..data.envelope import Envelope
    from ..models.base import Estimator

RAW_IMU_COLUMN = "imu_raw"  # per epoch the last 100 raw IMU samples (100 x 6), for estimators that read them


class LoadedEstimator(Protocol):
    """What the trajectory predictor, the model-input table and the stream read of a loaded run.

    Attributes:
        estimator: the run's estimator, in eval mode.
        builder: the batch builder of its normalizer and variant (data.batch), the one the data module used.
        settings: the input settings of its data.* (data.inputs.read_input_settings).
        envelope: what its training inputs were (None: nothing trained, every input its checks pass is served).
        model: the model's name (model.name), for messages.
        variant: the variant's name (variant.name), for messages.
    """

    @property
    def estimator(self) -> Estimator: ...

    @property
    def builder(self) -> BatchBuilder: ...

    @property
    def settings(self) -> InputSettings: ...

    @property
    def envelope(self) -> Envelope | None: ...

    @property
    def model(self) -> str: ...

    @property
    def variant(self) -> str: ...


def padded_window_indices(n: int, window: int) -> np.ndarray:
    """Index matrix (n, W) of the windows [k-W+1 .. k] for every epoch k, indices below 0 clamped to epoch 0."""
    return np.clip(np.arange(n)[:, None] - window + 1 + np.arange(window)[None, :], 0, None)


def reads_time(loaded: LoadedEstimator) -> bool:
    """Whether the estimator reads the time since a trajectory's first epoch (tau, eq. 18: a DeepONet's trunk).

    Args:
        loaded: the loaded run.

    Returns:
        True where "tau" is among its declared inputs."""
    return "tau" in loaded.estimator.inputs


def reads_imu(loaded: LoadedEstimator) -> bool:
    """Whether the estimator reads the IMU: its branch holds it (variants I and III) or it reads the means or raw
    samples themselves.

    Args:
        loaded: the loaded run.

    Returns:
        True where any of its declared inputs carries the IMU."""
    inputs = loaded.estimator.inputs
    return bool({"imu", "imu_raw"} & inputs) or (loaded.settings.use_imu and "branch" in inputs)


def reads_raw_imu(loaded: LoadedEstimator) -> bool:
    """Whether the estimator reads batch['imu_raw'] (BeamsNetV1 does).

    Args:
        loaded: the loaded run.

    Returns:
        True where "imu_raw" is among its declared inputs."""
    return RAW_IMU_COLUMN in loaded.estimator.inputs


@contextmanager
def served_keys(loaded: LoadedEstimator, batch: Batch) -> Iterator[None]:
    """Turn the KeyError of an estimator that reads a key inference does not provide into one ConfigError line."""
    try:
        yield
    except KeyError as err:  # e.g. an estimator that reads the target v, which a vehicle never has
        raise ConfigError(f"model={loaded.model} reads batch[{err.args[0]!r}], which inference does not provide "
                          f"(it provides {', '.join(batch)})") from None


def forward(loaded: LoadedEstimator, batch: Batch) -> torch.Tensor:
    """The estimator on an inference batch, which holds the inputs of the batch contract but no target.

    Args:
        loaded: the loaded run.
        batch: the batch contract of B windows (data.batch.BatchBuilder).

    Returns:
        v_hat (B, 3); a ConfigError where the estimator reads a key inference does not provide."""
    with served_keys(loaded, batch):
        return loaded.estimator(batch)


def estimate(loaded: LoadedEstimator, batch: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
    """v_hat and its covariance on an inference batch (Estimator.estimate: the estimator's own covariance times
    the scale recalibrated on validation), as the run's test computes them.

    Args:
        loaded: the loaded run.
        batch: the batch contract of B windows (data.batch.BatchBuilder).

    Returns:
        v_hat (B, 3), m/s, and P (B, 3, 3), (m/s)^2, or None where the estimator reports none
        (`reports_covariance`); a ConfigError where it reads a key inference does not provide."""
    with served_keys(loaded, batch):
        return loaded.estimator.estimate(batch)


class Estimates(NamedTuple):
    """The velocities of N epochs and, where the estimator reports one, their covariances."""

    velocity: np.ndarray  # v_hat (N, 3), m/s
    covariance: np.ndarray | None  # P (N, 3, 3), (m/s)^2, float64; None: the estimator reports none


class TrajectoryPredictor:
    """Epoch inputs, batches and v_hat of whole trajectories of one loaded run."""

    def __init__(self, loaded: LoadedEstimator):
        """A predictor of `loaded`'s velocities.

        Args:
            loaded: the run, its estimator, builder, input settings and envelope."""
        self.loaded = loaded

    def epoch_inputs(self, traj: Trajectory) -> dict[str, np.ndarray]:
        """The sensor inputs of every epoch of a recorded trajectory, as the data module synthesises them.

        Args:
            traj: the trajectory (akit.load_trajectory).

        Returns:
            t, v, y_full, beams, mask, imu (mean), imu_raw, origin per epoch, the noise and outages seeded by
            (data.noise.seed, traj.id)."""
        s = self.loaded.settings
        rng = trajectory_rng(s.noise_seed, traj.id)
        return epoch_inputs(traj, s.H, s.noise, rng, s.partial_beams, s.outage["every"], s.outage["max_missing"],
                            s.attitude)

    def batch(self, inputs: dict[str, np.ndarray], rows: slice | None = None) -> Batch:
        """The batch contract for epochs `rows` of one trajectory, windows padded with epoch 0 (as make_samples).

        Args:
            inputs: one trajectory's epoch inputs (`epoch_inputs`, or a table's rows); without inputs['imu_raw']
                the batch has no imu_raw.
            rows: the epochs (None: all).

        Returns:
            The batch of those epochs' windows."""
        idx = padded_window_indices(len(inputs["t"]), self.loaded.settings.window)[rows or slice(None)]
        return self.loaded.builder.windows(inputs, idx)

    @torch.inference_mode()
    def predict_inputs(self, inputs: dict[str, np.ndarray], batch_size: int = 4096) -> Estimates:
        """v_hat and covariance of one trajectory's epoch inputs, `batch_size` epochs at a time.

        Args:
            inputs: one trajectory's epoch inputs; imu_raw optional.
            batch_size: epochs per forward pass.

        Returns:
            v_hat (N, 3), float32, and P (N, 3, 3) float64 where the estimator reports one (else None)."""
        n = len(inputs["t"])
        parts = [estimate(self.loaded, self.batch(inputs, slice(i, i + batch_size))) for i in range(0, n, batch_size)]
        v_hat = torch.cat([v for v, _ in parts]).numpy()
        if any(P is None for _, P in parts):
            return Estimates(v_hat, None)
        return Estimates(v_hat, torch.cat([P for _, P in parts]).double().numpy())

    @torch.inference_mode()
    def predict_trajectory(self, traj: Trajectory, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat at every DVL epoch k = 0..N-1 of a recorded trajectory.

        Args:
            traj: the trajectory (akit.load_trajectory).
            batch_size: epochs per forward pass.

        Returns:
            The columns of the run's test_predictions.csv, with the six covariance columns (scoring.predictions.COV)
            where the estimator reports a covariance; an InputError where an epoch leaves the envelope, a v_hat is
            implausible or its covariance is not one."""
        inputs = self.epoch_inputs(traj)
        start, end = traj.intervals()
        check_envelope(self.loaded.envelope, inputs["t"], inputs["mask"],
                       lambda k: f"trajectory {traj.id}, DVL epoch {k}", reads_time(self.loaded), self.loaded.model,
                       end - start)
        v_hat, P = self.predict_inputs(inputs, batch_size)

        def where(index: tuple[int, ...]) -> str:
            return f"trajectory {traj.id}, DVL epoch {index[0]}: "

        check_velocity(v_hat, self.loaded.settings.ranges, where=where)
        check_covariance(P, v_hat, self.loaded.model, where=where)
        return prediction_table(np.full(len(v_hat), traj.id), inputs["t"], inputs["v"], v_hat, inputs["mask"], P)

