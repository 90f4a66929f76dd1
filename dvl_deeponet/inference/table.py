"""The model-input table (what the MLflow model, mlflow_model.py, is fed): build it, check it, predict it.

One row per DVL epoch: trajectory, t, the beams measured (m/s, NaN = missing; beam1..beam4, BEAMS of
predictions.py, whose table calls their availability mask_beam1..4), the epoch's IMU mean u_k and, for estimators
that read it, the raw IMU window. `ModelInputTable` receives a loaded run (trajectories.LoadedEstimator) and its
trajectory predictor; the rows become epoch inputs and then the batch of data.batch, so
`predict_table(model_input(traj))` is `predict_trajectory(traj)` bit for bit, covariances included.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..data.akit import Trajectory
from ..data.batch import measured, tensor
from ..data.layout import IMU_RAW_SAMPLES
from ..data.plausibility import check_gravity
from ..errors import ConfigError, InputError
from ..scoring.predictions import BEAMS, PRED, covariance_columns
from .guards import (
    IMU_GROUPS,
    check_covariance,
    check_envelope,
    check_recorded_imu,
    check_values,
    check_velocity,
    numbers,
    shown,
    table_numbers,
)
from .trajectories import RAW_IMU_COLUMN, Estimates, LoadedEstimator, TrajectoryPredictor, reads_raw_imu, reads_time

IMU_COLUMNS = ["acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]


def beam_values(beams: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """y^p = M y (eq. 7) of float64 beams, masked as the stream and the exported model do.

    Args:
        beams: the beams (..., 4), m/s, NaN = missing.
        mask: their availability (..., 4), 1 = measured.

    Returns:
        The measured beams, 0 where the mask is 0."""
    return measured(tensor(beams), tensor(mask)).numpy()


class ModelInputTable:
    """The model-input table of a loaded run: a trajectory's table, its checks and its v_hat."""

    def __init__(self, loaded: LoadedEstimator, predictor: TrajectoryPredictor):
        """The table of `loaded`, whose rows `predictor` turns into velocities.

        Args:
            loaded: the run, its estimator, input settings and envelope.
            predictor: its trajectory predictor (the epoch inputs of a trajectory, the v_hat of epoch inputs)."""
        self.loaded = loaded
        self.predictor = predictor

    def model_input(self, traj: Trajectory, raw_imu: bool | None = None) -> pd.DataFrame:
        """The input table of a recorded trajectory: exactly what `predict_trajectory` feeds the estimator (same
        noise, outages, IMU means), so `predict_table(model_input(traj))` gives its velocities.

        Args:
            traj: the trajectory (akit.load_trajectory).
            raw_imu: add the column imu_raw, per epoch the last 100 raw IMU samples (100 x 6); None: when the
                estimator reads them (BeamsNetV1).

        Returns:
            One row per DVL epoch: trajectory, t, beam1..4 (NaN = missing), acc_x..gyro_z (and imu_raw)."""
        check_recorded_imu(self.loaded.settings.attitude, "a model-input table")
        inputs = self.predictor.epoch_inputs(traj)
        frame = pd.DataFrame({"trajectory": np.full(len(inputs["t"]), traj.id, dtype=np.int64), "t": inputs["t"]})
        frame[BEAMS] = np.where(inputs["mask"] > 0, inputs["y_full"], np.nan)
        frame[IMU_COLUMNS] = inputs["imu"]
        if raw_imu is None:
            raw_imu = reads_raw_imu(self.loaded)
        if raw_imu:
            frame[RAW_IMU_COLUMN] = list(inputs["imu_raw"])  # a (100, 6) array per cell: MLflow checks these fastest
        return frame

    def predict_table(self, frame: pd.DataFrame, batch_size: int = 4096) -> pd.DataFrame:
        """v_hat for every row of a model-input table, in the rows' order.

        Rows are grouped by trajectory and ordered by t within each, and every epoch gets the padded window
        of `predict_trajectory`, so a table holding whole trajectories gets that method's velocities. The
        estimator sees t since each trajectory's first row (any clock: UNIX time gives the same velocities).

        Args:
            frame: the table (`model_input`'s columns; the IMU columns optional for a DVL-only variant).
            batch_size: epochs per forward pass.

        Returns:
            trajectory, t, v_pred xyz (m/s) per row and, where the estimator reports a covariance, its six entries
            cov_xx .. cov_zz ((m/s)^2, scoring.predictions.COV); an InputError naming the row of an input it cannot
            serve or of a covariance that is not one."""
        settings = self.loaded.settings
        numeric = self.check_table(frame)  # positions 0..n-1 and float64 values, whatever the caller's table holds
        v_hat = np.full((len(numeric), 3), np.nan)
        P = np.full((len(numeric), 3, 3), np.nan) if self.loaded.estimator.reports_covariance else None
        for traj, rows in numeric.groupby("trajectory", sort=False):
            rows = rows.sort_values("t", kind="stable")  # the first row is the trajectory's first epoch (elapsed)
            inputs = self.table_inputs(rows)
            if settings.use_imu:  # the interval means u_k have gravity's norm, as the raw samples do
                check_gravity(inputs["imu"][:, :3], f"model input: trajectory {int(traj)}, columns acc_x, acc_y, "
                              "acc_z", float(np.ptp(inputs["t"])), **settings.gravity, error=InputError)
            check_envelope(self.loaded.envelope, inputs["t"], inputs["mask"],
                           lambda k, r=rows, i=traj: f"model input: row {r.index[k]} (trajectory {int(i)})",
                           reads_time(self.loaded), self.loaded.model)
            rows_v, rows_P = self.predict_rows(inputs, batch_size)
            v_hat[rows.index] = rows_v
            if P is not None:
                P[rows.index] = rows_P
        check_velocity(v_hat, settings.ranges, where=lambda i: f"model input: row {i[0]}: ")
        check_covariance(P, v_hat, self.loaded.model, where=lambda i: f"model input: row {i[0]}: ")
        out = pd.DataFrame({"trajectory": frame["trajectory"].to_numpy(), "t": numeric["t"].to_numpy()})
        out[PRED] = v_hat
        if P is not None:
            for column, values in covariance_columns(P).items():
                out[column] = values
        return out

    def check_table(self, frame: pd.DataFrame) -> pd.DataFrame:
        """Stop on a table predict_table cannot serve: no rows, missing columns, cells that are not numbers,
        non-finite or implausible values (the run's data.checks.ranges), repeated times.

        Args:
            frame: a model-input table, as the caller gave it.

        Returns:
            Its columns as float64 (imu_raw: the windows as given), rows at positions 0..n-1; an InputError
            naming row and column otherwise."""
        check_recorded_imu(self.loaded.settings.attitude, "a model-input table")
        use_imu, ranges = self.loaded.settings.use_imu, self.loaded.settings.ranges
        needed = ["trajectory", "t", *BEAMS, *(IMU_COLUMNS if use_imu else [])]
        if missing := [c for c in needed if c not in frame.columns]:
            raise InputError(f"model input: missing columns {', '.join(missing)} (expected {', '.join(needed)}"
                             f"{'' if use_imu else ', the IMU columns optional'})")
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
                     ranges, where=lambda i: f"model input: row {i[0]}, column ")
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
                check_values(window, IMU_COLUMNS, IMU_GROUPS, ranges,
                             where=lambda i, f=field: f"{f}, sample {i[0]}: ")
            numeric[RAW_IMU_COLUMN] = list(frame[RAW_IMU_COLUMN])
        return numeric

    def table_inputs(self, rows: pd.DataFrame) -> dict[str, np.ndarray]:
        """The epoch inputs (as `epoch_inputs`, without the target) of one trajectory's rows.

        Args:
            rows: one trajectory's rows of a checked table (`check_table`), ordered by t.

        Returns:
            t, beams (y^p = M y), mask, imu (zeros without the IMU columns) and, with the column, imu_raw."""
        values = rows[BEAMS].to_numpy(dtype=np.float64)
        available = np.isfinite(values)
        has_imu = set(IMU_COLUMNS) <= set(rows)  # optional for a DVL-only variant, whose branch never reads it
        imu = rows[IMU_COLUMNS].to_numpy(dtype=np.float64) if has_imu else np.zeros((len(rows), 6))
        mask = available.astype(np.float64)
        inputs = {
            "t": rows["t"].to_numpy(dtype=np.float64),
            "beams": beam_values(values, mask),  # y^p = M y (eq. 7): a missing beam enters as 0
            "mask": mask,
            "imu": imu,
        }
        if RAW_IMU_COLUMN in rows:
            inputs["imu_raw"] = np.array([np.asarray(w, dtype=np.float64) for w in rows[RAW_IMU_COLUMN]])
        return inputs

    def predict_rows(self, inputs: dict[str, np.ndarray], batch_size: int) -> Estimates:
        """v_hat and covariance of one trajectory's table rows (TrajectoryPredictor.predict_inputs).

        Args:
            inputs: their epoch inputs (`table_inputs`).
            batch_size: epochs per forward pass.

        Returns:
            v_hat (N, 3) and P (N, 3, 3) or None; a ConfigError where the estimator reads the raw IMU and the table
            has no imu_raw."""
        if RAW_IMU_COLUMN not in inputs and reads_raw_imu(self.loaded):
            raise ConfigError(f"model input: model={self.loaded.model} reads the raw IMU window of every epoch: "
                              f"give the column {RAW_IMU_COLUMN} (per epoch the last 100 IMU samples, "
                              "100 x 6: acc xyz m/s^2, gyro xyz rad/s)")
        return self.predictor.predict_inputs(inputs, batch_size)
