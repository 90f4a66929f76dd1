"""On the vehicle: one DVL epoch at a time (`StreamingEstimator`), and the epochs a recorded trajectory would feed it.

The stream receives a loaded run (trajectories.LoadedEstimator), keeps the last W epochs and builds the batch with
the run's builder (data.batch), so a stream fed a trajectory epoch by epoch returns the batch predictions; `step`
answers v_hat, `estimate` v_hat with its covariance (what a vehicle's filter weighs the measurement by); `push`
gives the raw window the exported model reads.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch

from ..data.akit import Trajectory
from ..data.batch import Batch, elapsed
from ..data.envelope import patterns_of
from ..data.layout import IMU_RAW_SAMPLES
from ..data.plausibility import check_gravity_norms
from ..errors import InputError
from ..physics import reduced_least_squares
from .guards import IMU_GROUPS, check_covariance, check_recorded_imu, check_values, check_velocity, numbers
from .table import IMU_COLUMNS, beam_values
from .trajectories import LoadedEstimator, TrajectoryPredictor, estimate, reads_imu, reads_time


class StreamEstimate(NamedTuple):
    """One epoch's answer of the stream (`StreamingEstimator.estimate`): what a vehicle's navigation filter takes as
    a velocity measurement and its noise covariance R.

    Attributes:
        velocity: v_hat (3,), m/s, body frame.
        covariance: P (3, 3), (m/s)^2, the estimator's covariance recalibrated on validation (Estimator.estimate);
            None where the estimator reports none, or where a declared fallback answered the epoch (`fallback`
            names it): the estimator's covariance does not describe the fallback's velocity.
        fallback: what answered instead of the estimator ('' : the estimator).
    """

    velocity: np.ndarray
    covariance: np.ndarray | None
    fallback: str


def replay(predictor: TrajectoryPredictor, traj: Trajectory) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
    """What a vehicle would feed `StreamingEstimator.step` for a recorded trajectory, epoch by epoch.

    Args:
        predictor: the run's trajectory predictor, whose epoch inputs the beams are.
        traj: the trajectory (akit.load_trajectory).

    Returns:
        (t, beams, imu) per epoch: the synthesised measured beams (4,) with NaN where a beam is missing, and the
        raw IMU samples (n, 6) of (t_{k-1}, t_k], the interval whose mean is the data module's u_k."""
    inputs = predictor.epoch_inputs(traj)
    beams = np.where(inputs["mask"] > 0, inputs["y_full"], np.nan)
    start, end = traj.intervals()  # the data module's intervals, so the IMU means agree exactly
    for k, t in enumerate(inputs["t"]):
        yield float(t), beams[k], traj.imu[start[k]:end[k], 1:]


def open_stream(loaded: LoadedEstimator) -> StreamingEstimator:
    """A fresh epoch-by-epoch estimator of a loaded run.

    Args:
        loaded: the run; the stream shares its weights and keeps a window history of its own.

    Returns:
        The stream; a ConfigError where the run's IMU inputs are gravity-compensated (a stream takes them as
        recorded)."""
    check_recorded_imu(loaded.settings.attitude, "streaming")
    return StreamingEstimator(loaded)


class StreamingEstimator:
    """One DVL epoch at a time, as on the vehicle: keeps the last W epochs and the last 100 raw IMU samples.

    `step(t, beams, imu)` (v_hat) and `estimate(t, beams, imu)` (v_hat, its covariance) take the epoch's time (s,
    any clock: the estimator sees the time since the stream's first epoch, as training sees the time since a
    trajectory's first epoch), its four beams (m/s, NaN = missing: mask 0 and value 0, the y^p = M y of eq. 7) and
    the raw IMU samples (n, 6) since the previous epoch (acc xyz m/s^2, gyro xyz rad/s), whose mean is u_k. Until W
    epochs have been seen the window is padded by repeating the first epoch, and until 100 IMU samples have been
    seen the raw IMU window by repeating the first sample, as `predict_trajectory` (and the data module's imu_raw)
    do. An epoch whose inputs are not finite, not of these shapes or beyond the run's data.checks.ranges is refused
    with an InputError. An epoch further from the previous one than any two training epochs (envelope.Envelope.gap)
    starts the window again, as at a trajectory's first epoch: nothing is carried across a gap.
    """

    def __init__(self, loaded: LoadedEstimator):
        """A stream over `loaded` (weights shared, history its own); starts empty.

        Args:
            loaded: the run, its estimator, builder, input settings and envelope."""
        self.loaded = loaded
        self.settings = loaded.settings
        self.window = loaded.settings.window
        self.reads_imu = reads_imu(loaded)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next step is a first epoch again."""
        self.rows: dict[str, np.ndarray] | None = None  # the window (W, .): beams y^p, mask, IMU mean (float64)
        self.imu_raw: np.ndarray | None = None  # (100, 6) last raw IMU samples
        self.t: float | None = None
        self.t0: float | None = None  # the first epoch's time
        self.dt: float | None = None  # the current epoch's time after the previous one
        self.imu_count: int | None = None  # raw IMU samples since the previous epoch (None: no IMU read)
        self.partial_run = 0  # consecutive epochs up to the current one with a beam missing
        self.last: np.ndarray | None = None  # the last velocity answered, (1, 3)
        self.acc: deque[tuple[float, np.ndarray]] = deque()  # (t_k, |acc| of each sample of (t_{k-1}, t_k])
        self.fallback = ""  # what answered the last step instead of the estimator ('' : the estimator)
        self.fallback_reason = ""  # why: how the epoch left what training saw

    def push(self, t: float, beams, imu=None, mask=None) -> dict[str, np.ndarray]:
        """Add one epoch to the history. Every input is checked before the history changes, so a refused epoch
        leaves the stream as it was.

        Args:
            t: the epoch's time, s (any clock).
            beams: its four beams (4,), m/s, NaN = missing.
            imu: the raw IMU samples (n, 6) since the previous epoch; None: none (DVL-only variants).
            mask: the beams' availability (4,), 1 = measured; None: the finite beams.

        Returns:
            The raw window, the inputs of the exported model (inference.export): beams, mask, imu (1, W, .),
            t (1, 1) since the stream's first epoch, imu_raw (1, 100, 6)."""
        t, beams, imu, available = self.checked(t, beams, imu, mask)
        envelope = self.loaded.envelope
        if self.t is not None and envelope is not None and envelope.gap(t - self.t):
            self.reset()  # nothing is carried across a gap: the window starts again, as at a trajectory's start
        self.dt = None if self.t is None else t - self.t
        self.imu_count = len(imu) if self.settings.use_imu else None
        self.partial_run = self.partial_run + 1 if not available.all() else 0
        if self.reads_imu and self.settings.use_imu:
            self.acc.append((t, np.linalg.norm(imu[:, :3], axis=1)))
            while len(self.acc) > 1 and t - self.acc[1][0] >= self.settings.gravity["min_span_s"]:
                self.acc.popleft()  # the shortest stretch that the gravity check judges
        if self.t0 is None:
            self.t0 = t  # the trajectory's first epoch: the estimator sees the time since it (datamodule.elapsed)
        self.t = t
        mask = available.astype(np.float64)
        row = {"beams": beam_values(beams, mask), "mask": mask, "imu": imu.mean(axis=0)}
        if self.rows is None:  # first epoch: a full window of it, as padded_window_indices clamps to epoch 0
            self.rows = {name: np.repeat(value[None], self.window, axis=0) for name, value in row.items()}
            self.imu_raw = np.repeat(imu[:1], IMU_RAW_SAMPLES, axis=0)
        else:
            self.rows = {name: np.concatenate([self.rows[name][1:], value[None]]) for name, value in row.items()}
        self.imu_raw = np.concatenate([self.imu_raw, imu])[-IMU_RAW_SAMPLES:]
        return {name: value[None].astype(np.float32) for name, value in self.rows.items()} | {
            "t": elapsed(np.array([[t]]), self.t0),  # float64, seconds since the stream's first epoch
            "imu_raw": self.imu_raw[None].astype(np.float32),
        }

    def checked(self, t, beams, imu, mask) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """One epoch's inputs held to exact shapes, finite and plausible values (the run's data.checks.ranges).
        Nothing is reshaped or clipped.

        Args:
            t, beams, imu, mask: as `push` takes them.

        Returns:
            (t, beams, imu samples, availability) as float64; an InputError naming the field otherwise."""
        settings = self.settings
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
                     settings.ranges)
        available &= np.isfinite(beams)
        if not available.any():
            raise InputError("beams: all four beams are missing (expected at least one measured beam, as in every "
                             "training epoch)")
        imu = np.empty((0, 6)) if imu is None else numbers(imu, "imu")
        if imu.ndim != 2 or imu.shape[1] != 6:
            raise InputError(f"imu: shape {imu.shape}, expected (n, 6): the n raw IMU samples since the previous "
                             "epoch, one per row (acc xyz m/s^2, gyro xyz rad/s)")
        if len(imu) == 0:
            if settings.use_imu:
                raise InputError(f"imu: model={self.loaded.model} (variant {self.loaded.variant}) needs the IMU "
                                 "samples since the previous epoch, got none")
            imu = np.zeros((1, 6))  # DVL-only estimators never read it
        check_values(imu, [f"{i}] ({c})" for i, c in enumerate(IMU_COLUMNS)], IMU_GROUPS, settings.ranges,
                     where=lambda i: f"imu[{i[0]}, ")  # e.g. imu[12, 3] (gyro_x): sample 12, column 3
        return t, beams, imu, available

    def batch(self) -> Batch:
        """The batch contract of the current window, built by the data module's builder (data.batch) in float64.

        Returns:
            The batch of B = 1 window."""
        window = {name: torch.from_numpy(value)[None] for name, value in self.rows.items()}
        t = torch.from_numpy(elapsed(np.array([[self.t]]), self.t0))
        return self.loaded.builder(window["beams"], window["mask"], window["imu"], t,
                                    torch.from_numpy(self.imu_raw)[None])

    def step(self, t: float, beams, imu=None, mask=None) -> np.ndarray:
        """v_hat at this epoch: `estimate(...)`'s velocity.

        Args:
            t, beams, imu, mask: as `push` takes them (`mask` marks the available beams explicitly).

        Returns:
            v_hat (3,), m/s, body frame."""
        return self.estimate(t, beams, imu, mask).velocity

    @torch.inference_mode()
    def estimate(self, t: float, beams, imu=None, mask=None) -> StreamEstimate:
        """v_hat at this epoch and its covariance, where the estimator reports one.

        An epoch unlike the estimator's training inputs (envelope.Envelope: its spacing, the time since the
        stream's first epoch where the estimator reads it, its beam pattern or run of epochs with a beam missing,
        the IMU rate) is answered by the declared fallback instead, and `fallback` says which ('' : the estimator):
        least squares on the beams present (eq. 4 on y^p = M y, three beams or more), else the last velocity held;
        with neither, an InputError. `fallback_reason` says how the epoch left training's inputs. A v_hat that is
        not finite or beyond data.checks.ranges.dvl_velocity, or a covariance that is not finite, symmetric and
        positive definite, is refused (InputError); the epoch stays in the history, as it was measured.

        Args:
            t, beams, imu, mask: as `push` takes them (`mask` marks the available beams explicitly).

        Returns:
            The StreamEstimate: v_hat (3,) m/s, P (3, 3) (m/s)^2 or None, and the fallback's name."""
        self.push(t, beams, imu, mask)
        reason = self.outside()
        P = None
        if reason:
            v_hat = self.fallback_velocity(reason)
        else:
            v, P = estimate(self.loaded, self.batch())
            v_hat, P = v.numpy(), None if P is None else P.double().numpy()
        v_hat = v_hat.astype(np.float64)
        check_velocity(v_hat, self.settings.ranges, where=lambda i: f"t={self.t}: ")
        check_covariance(P, v_hat, self.loaded.model, where=lambda i: f"t={self.t}: ")
        self.fallback_reason, self.last = reason, v_hat
        if not reason:
            self.fallback = ""
        return StreamEstimate(v_hat[0], None if P is None else P[0], self.fallback)

    def outside(self) -> str:
        """How the current epoch leaves what the estimator's training saw, '' if it does not (or nothing trained):
        its accelerometer's norm far from gravity over the last data.checks.gravity.min_span_s (another unit, or
        gravity removed), or the envelope."""
        if self.acc:
            try:
                check_gravity_norms(np.concatenate([norms for _, norms in self.acc]), "imu[:, 0:3] (acc xyz)",
                                    self.t - self.acc[0][0], **self.settings.gravity, error=InputError)
            except InputError as err:
                return str(err)
        envelope = self.loaded.envelope
        if envelope is None:
            return ""
        dt = np.nan if self.dt is None else self.dt
        rate = np.nan if self.dt is None or self.imu_count is None else self.imu_count / self.dt
        found = envelope.first_outside(np.array([dt]), np.array([self.t - self.t0]),
                                       patterns_of(self.rows["mask"][-1:]), np.array([self.partial_run]),
                                       np.array([rate]), reads_time(self.loaded))
        return found[1] if found else ""

    def fallback_velocity(self, reason: str) -> np.ndarray:
        """The declared fallback's v (1, 3) for the current epoch, and `fallback` set to its name: least squares on
        the beams present where they determine v (three or more), else the last velocity answered."""
        beams, mask = (torch.from_numpy(self.rows[name][-1:]) for name in ("beams", "mask"))
        v, defined = reduced_least_squares(beams, mask, torch.from_numpy(self.settings.H))
        if bool(defined[0]):
            self.fallback = "least squares"
            return v.numpy()
        if self.last is not None:
            self.fallback = "last velocity held"
            return self.last
        raise InputError(f"t={self.t}: {reason}; and with fewer than three beams least squares is undefined, and "
                         "there is no earlier velocity to hold")
