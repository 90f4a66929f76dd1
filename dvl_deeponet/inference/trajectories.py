"""A trained run's predictions on whole trajectories: its epoch inputs, their batches, v_hat per epoch.

`Predicting` is a part of `inference.TrainedEstimator`: it reads the input settings the loader holds
(window, normalizer, noise, outages, beam matrix, ranges) and builds the batch with data.batch, as the
data module does, so for epochs k >= data.eval_from a trajectory's v_hat is the run's test predictions.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property

import numpy as np
import pandas as pd
import torch

from ..data.akit import Trajectory
from ..data.batch import Batch, BatchBuilder
from ..data.inputs import epoch_inputs
from ..errors import ConfigError, InputError
from ..physics import trajectory_rng
from ..scoring.predictions import prediction_table
from .guards import check_velocity


def padded_window_indices(n: int, window: int) -> np.ndarray:
    """Index matrix (n, W) of the windows [k-W+1 .. k] for every epoch k, indices below 0 clamped to epoch 0."""
    return np.clip(np.arange(n)[:, None] - window + 1 + np.arange(window)[None, :], 0, None)


class Predicting:
    """Epoch inputs, batches and v_hat of whole trajectories (a part of inference.TrainedEstimator)."""

    @cached_property
    def builder(self) -> BatchBuilder:
        """The batch builder of this run's normalizer and variant (data.batch), the one the data module uses."""
        return BatchBuilder(self.normalizer, self.use_imu)

    def epoch_inputs(self, traj: Trajectory) -> dict[str, np.ndarray]:
        """Sensor inputs of every epoch (beams, mask, IMU mean, raw IMU), seeded by (noise seed, traj.id)."""
        rng = trajectory_rng(self.noise_seed, traj.id)
        return epoch_inputs(traj, self.H, self.noise, rng, self.partial_beams,
                            self.outage["every"], self.outage["max_missing"], self.attitude)

    def batch(self, inputs: dict[str, np.ndarray], rows: slice | None = None) -> Batch:
        """The batch contract for epochs `rows` of one trajectory, windows padded with epoch 0 (as make_samples).

        Without inputs['imu_raw'] (a model-input table without the column) the batch has no imu_raw."""
        idx = padded_window_indices(len(inputs["t"]), self.window)[rows or slice(None)]
        return self.builder.windows(inputs, idx)

    @torch.inference_mode()
    def predict_trajectory(self, traj: Trajectory, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat at every DVL epoch k = 0..N-1 (columns as the run's test_predictions.csv)."""
        inputs = self.epoch_inputs(traj)
        start, end = traj.intervals()
        self.check_envelope(inputs["t"], inputs["mask"], lambda k: f"trajectory {traj.id}, DVL epoch {k}", end - start)
        v_hat = self.predict_inputs(inputs, batch_size)
        check_velocity(v_hat, self.ranges, where=lambda i: f"trajectory {traj.id}, DVL epoch {i[0]}: ")
        return prediction_table(np.full(len(v_hat), traj.id), inputs["t"], inputs["v"], v_hat, inputs["mask"])

    @property
    def reads_time(self) -> bool:
        """Whether the estimator reads the time since a trajectory's first epoch (tau, eq. 18: a DeepONet's trunk)."""
        return "tau" in self.estimator.inputs

    @property
    def reads_imu(self) -> bool:
        """Whether the estimator reads the IMU: its branch holds it (variants I and III) or it reads the means or
        raw samples themselves."""
        inputs = self.estimator.inputs
        return bool({"imu", "imu_raw"} & inputs) or (self.use_imu and "branch" in inputs)

    def check_envelope(self, t: np.ndarray, mask: np.ndarray, where: Callable[[int], str],
                       imu_counts: np.ndarray | None = None) -> None:
        """Stop on one trajectory's epochs that leave what the estimator's training saw (envelope.Envelope: epoch
        spacing, time since the first epoch, beam patterns, IMU rate): it would extrapolate, and say nothing of it.
        `where(k)` names epoch k in the message."""
        if self.envelope is not None and (found := self.envelope.outside(t, mask, self.reads_time, imu_counts)):
            k, reason = found
            raise InputError(f"{where(k)}: {reason}; model={self.model} was not trained on such inputs "
                             "(least squares, model=ls, serves any epoch with three beams)")

    def check_recorded_imu(self, what: str) -> None:
        """Stop where the IMU arrives as recorded (tables, streams, exports) but the run compensated it."""
        if self.attitude.source != "none":
            raise ConfigError(f"{what}: this run's IMU inputs are gravity-compensated (data.attitude.source="
                              f"{self.attitude.source}), which needs the vehicle's attitude beside the IMU; {what} "
                              "takes the IMU as recorded and cannot serve it yet: predict on A-KIT trajectory files")

    @torch.inference_mode()
    def predict_inputs(self, inputs: dict[str, np.ndarray], batch_size: int = 4096) -> np.ndarray:
        """v_hat (N, 3) of one trajectory's epoch inputs, batched as `predict_trajectory`; imu_raw optional."""
        n = len(inputs["t"])
        return torch.cat([self.forward(self.batch(inputs, slice(i, i + batch_size)))
                          for i in range(0, n, batch_size)]).numpy()

    def forward(self, batch: Batch) -> torch.Tensor:
        """v_hat (B, 3) of an inference batch, which holds the inputs of the batch contract but no target."""
        try:
            return self.estimator(batch)
        except KeyError as err:  # e.g. an estimator that reads the target v, which a vehicle never has
            raise ConfigError(f"model={self.model} reads batch[{err.args[0]!r}], which inference does not provide "
                              f"(it provides {', '.join(batch)})") from None
