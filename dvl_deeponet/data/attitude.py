"""Gravity-compensated IMU inputs: the specific force f_b plus the gravity g_b that the vehicle's attitude puts
on each body axis, so that a network reads acceleration, not tilt.

The attitude comes from the vehicle's navigation system (`ins`: the A-KIT GT roll and pitch, what an INS
gives) or from the IMU alone (`ahrs`: a causal complementary filter on gyro and accelerometer, what a
vehicle without an INS has). `none` leaves the IMU as recorded (the paper's scenarios I-III).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import torch

from ..config.checks import finite
from ..errors import ConfigError
from ..physics import reduced_least_squares
from .akit import Trajectory, interpolate

GRAVITY = 9.81  # m/s^2
SOURCES = ("none", "ins", "ahrs")
MAX_OFFSET_S, OFFSET_STEP_S = 2.0, 0.01  # data.attitude.sync: the offsets searched, |delta| <= 2 s in 0.01 s steps


def gravity_body(roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """g_b = 9.81 (-sin theta, sin phi cos theta, cos phi cos theta), (n, 3): gravity on the body axes (NED)."""
    return GRAVITY * np.stack([-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch)], axis=1)


def ins_attitude(traj: Trajectory, offset_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch at the IMU times t (at t + offset_s: data.attitude.sync) from the navigation attitude (GT, pitch
    in the corrected convention); a DataError naming the GT file where it does not cover the IMU times (pass
    `read_imu()`: the samples the inputs read)."""
    t, gt_t = traj.imu[:, 0], traj.gt[:, 0]
    angles = interpolate(t, gt_t, traj.gt[:, 7:9], f"{traj.file('GT')}: GT",
                         "the IMU samples that data.attitude.source=ins compensates with its attitude,")
    if offset_s:  # covered as above; the shifted times hold the GT's end attitude for at most |offset_s| s more
        angles = np.stack([np.interp(t + offset_s, gt_t, traj.gt[:, c]) for c in (7, 8)], axis=1)
    return angles[:, 0], angles[:, 1]


def attitude_offset(traj: Trajectory) -> float:
    """Lag delta (s) of the attitude behind the IMU: gyro z at t best correlates with the GT yaw rate at t + delta."""
    # Why: A-KIT's GT attitude trails its IMU by 0.7-1 s on most trajectories (~0 on others), so gravity would be
    # compensated with an earlier attitude. The IMU z is the body z: its rate is the yaw rate at A-KIT's small roll
    # and pitch. Searched over |delta| <= 2 s in 0.01 s steps, the peak refined by a parabola. Only inputs enter
    # (IMU, attitude): the INS/IMU time sync a vehicle can do, on any trajectory.
    grid = np.arange(traj.imu[0, 0], traj.imu[-1, 0], OFFSET_STEP_S)
    gyro = np.interp(grid, traj.imu[:, 0], traj.imu[:, 6])
    yaw_rate = np.interp(grid, traj.gt[:, 0], np.gradient(np.unwrap(traj.gt[:, 9]), traj.gt[:, 0]))
    n, lags = len(grid), np.arange(-round(MAX_OFFSET_S / OFFSET_STEP_S), round(MAX_OFFSET_S / OFFSET_STEP_S) + 1)
    if n < 4 * len(lags):
        return 0.0  # too short to tell an offset
    with np.errstate(invalid="ignore", divide="ignore"):  # a constant yaw rate: no correlation, no offset
        score = np.nan_to_num([np.corrcoef(gyro[max(0, -k):n - max(0, k)], yaw_rate[max(0, k):n - max(0, -k)])[0, 1]
                               for k in lags], nan=-1.0)
    best = int(np.argmax(score))
    if score[best] <= 0:
        return 0.0
    if 0 < best < len(lags) - 1:  # the vertex of the parabola through the peak and its neighbours
        y0, y1, y2 = score[best - 1:best + 2]
        curvature = y0 - 2 * y1 + y2
        return float((lags[best] + (0.5 * (y0 - y2) / curvature if curvature < 0 else 0.0)) * OFFSET_STEP_S)
    return float(lags[best] * OFFSET_STEP_S)


def ahrs_attitude(imu: np.ndarray, time_constant_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch from the IMU alone, causally: the gyro's Euler rates, pulled toward the accelerometer's
    tilt with time constant tau (a first-order complementary filter, phi_k = a (phi_{k-1} + phi_dot dt) +
    (1 - a) phi_acc, a = tau / (tau + dt)). The rates use the accelerometer tilt in their cos/tan terms, which
    keeps the recursion linear (one lfilter pass) at angles of a few tenths of a radian."""
    t, f, w = imu[:, 0], imu[:, 1:4], imu[:, 4:7]
    dt = np.diff(t, prepend=t[0] - np.median(np.diff(t)))
    # At rest f_b = -g_b: the tilt the specific force points to.
    roll_acc = np.arctan2(-f[:, 1], -f[:, 2])
    pitch_acc = np.arcsin(np.clip(f[:, 0] / np.maximum(np.linalg.norm(f, axis=1), 1e-9), -1.0, 1.0))
    s, c = np.sin(roll_acc), np.cos(roll_acc)
    roll_rate = w[:, 0] + (w[:, 1] * s + w[:, 2] * c) * np.tan(pitch_acc)  # Euler kinematics
    pitch_rate = w[:, 1] * c - w[:, 2] * s
    a = time_constant_s / (time_constant_s + np.median(dt))

    from scipy.signal import lfilter  # ~0.4-1.4 s to import: only the attitude's estimate needs it

    def blend(rate: np.ndarray, tilt: np.ndarray) -> np.ndarray:
        drive = a * rate * dt + (1 - a) * tilt
        return lfilter([1.0], [1.0, -a], drive, zi=[a * tilt[0]])[0]  # starts at the first tilt

    return blend(roll_rate, roll_acc), blend(pitch_rate, pitch_acc)


def fit_alignment(trajectories: list[Trajectory], sync: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """IMU-to-body alignment (C, b) with C orthogonal: C f + b ~ -g_b(navigation attitude) on the given
    (training) trajectories, by orthogonal Procrustes on every 10th sample. A reflection is allowed: the
    recorded IMU y axis of A-KIT points opposite to the attitude's (C ~ diag(1, -1, 1) on every split).
    sync: the attitude at each trajectory's attitude_offset (from its IMU as recorded: z is the body z)."""
    trajectories = [t.read_imu() for t in trajectories]  # the samples the inputs read: those the GT covers
    force = np.concatenate([t.imu[::10, 1:4] for t in trajectories])
    gravity = np.concatenate([-gravity_body(*ins_attitude(t, attitude_offset(t) if sync else 0.0))[::10]
                              for t in trajectories])
    u, _, vt = np.linalg.svd((gravity - gravity.mean(0)).T @ (force - force.mean(0)))
    rotation = u @ vt
    return rotation, gravity.mean(0) - rotation @ force.mean(0)


@dataclass(frozen=True)
class Attitude:
    """data.attitude: the attitude source of gravity compensation, the AHRS time constant, the IMU alignment."""

    source: str = "none"
    ahrs_time_constant_s: float = 10.0
    align: bool = True  # fit the alignment on the training trajectories (when rotation is not given)
    transport: bool = False  # also remove omega x v of the previous epoch's estimate from u_k
    rotation: list | None = None  # C (3 x 3): given, or fitted (a run's checkpoint holds it)
    bias: list | None = None  # fitted b (3), m/s^2
    sync: bool = False  # source=ins: the attitude at t + attitude_offset, per trajectory (the AHRS: IMU clock)
    # attitude_offset per trajectory (keyed by a fingerprint of its data): estimated once, not a setting.
    offsets: dict = field(default_factory=dict, init=False, compare=False, repr=False)

    def __post_init__(self):
        if self.source not in SOURCES:
            raise ConfigError(f"data.attitude.source={self.source}: expected one of {', '.join(SOURCES)}")
        finite(self.ahrs_time_constant_s, "data.attitude.ahrs_time_constant_s", 1e-3, what="time in seconds")
        if self.transport and self.source == "none":
            raise ConfigError("data.attitude.transport=true: expected data.attitude.source=ins or ahrs (the "
                              "transport term corrects gravity-compensated inputs; none keeps the paper's)")
        if (self.rotation is None) != (self.bias is None):
            raise ConfigError("data.attitude.rotation and data.attitude.bias: give both or neither")
        if self.rotation is not None:
            rotation = np.asarray(self.rotation, dtype=float)
            if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
                raise ConfigError(f"data.attitude.rotation={self.rotation}: expected an orthogonal 3 x 3 matrix")
            if np.asarray(self.bias, dtype=float).shape != (3,):
                raise ConfigError(f"data.attitude.bias={self.bias}: expected three numbers (m/s^2)")

    @property
    def alignment(self) -> dict | None:
        """The IMU alignment (rotation C, bias b) as a checkpoint keeps it; None without one."""
        return None if self.rotation is None else {"rotation": self.rotation, "bias": self.bias}

    @property
    def fits(self) -> bool:
        """Whether the alignment is still to be fitted (on the training trajectories)."""
        return self.source != "none" and self.align and self.rotation is None

    def fitted(self, training: list[Trajectory]) -> Attitude:
        """This setting with the alignment fitted on the training trajectories."""
        rotation, bias = fit_alignment(training, self.sync and self.source == "ins")
        return replace(self, rotation=rotation.tolist(), bias=bias.tolist())

    def aligned(self, traj: Trajectory) -> Trajectory:
        """The IMU in the body axes: C f + b and C omega (the same sensor frame), when an alignment is set."""
        if self.rotation is None:
            return traj
        rotation = np.asarray(self.rotation)
        imu = traj.imu.copy()
        imu[:, 1:4] = imu[:, 1:4] @ rotation.T + np.asarray(self.bias)
        imu[:, 4:7] = imu[:, 4:7] @ rotation.T
        return replace(traj, imu=imu)

    def compensate(self, traj: Trajectory) -> Trajectory:
        """The trajectory with aligned f_b + g_b in place of f_b (gyro aligned; DVL, GT unchanged); itself for
        `none`, the paper's inputs."""
        if self.source == "none":
            return traj
        if self.source == "ins":
            traj = self.aligned(traj.read_imu())  # the GT attitude is needed (and promised) over these samples only
            roll, pitch = ins_attitude(traj, self.offset(traj) if self.sync else 0.0)
        else:
            traj = self.aligned(traj)  # every sample: the causal filter settles on the earlier ones
            roll, pitch = ahrs_attitude(traj.imu, self.ahrs_time_constant_s)
        imu = traj.imu.copy()
        imu[:, 1:4] += gravity_body(roll, pitch)
        return replace(traj, imu=imu)

    def offset(self, traj: Trajectory) -> float:
        """attitude_offset of the trajectory (its IMU as compensate reads it), estimated on the first call."""
        key = (traj.id, traj.digest, traj.imu.shape, traj.gt.shape, float(traj.imu[:, 6].sum()),
               float(traj.gt[:, 9].sum()), float(traj.imu[0, 0]), float(traj.gt[0, 0]))
        if key not in self.offsets:
            self.offsets[key] = attitude_offset(traj)
        return self.offsets[key]

    def without_transport(self, imu_mean: np.ndarray, beams: np.ndarray, mask: np.ndarray,
                          H: np.ndarray) -> np.ndarray:
        """u_k with the specific force minus omega_k x v_{k-1} (dv_b/dt = f_b + g_b - omega x v_b): v_{k-1} is the
        reduced LS of the previous epoch's measured beams, causal; itself unless data.attitude.transport."""
        if not self.transport:
            return imu_mean
        out = imu_mean.copy()
        out[:, :3] -= np.cross(imu_mean[:, 3:], previous_velocity(beams, mask, H))
        return out


def previous_velocity(beams: np.ndarray, mask: np.ndarray, H: np.ndarray) -> np.ndarray:
    """v_{k-1} (n, 3): reduced LS (eq. 4 on the available beams) of epoch k-1, the last defined one held
    through outages of more than one beam; zero before the first."""
    v, defined = reduced_least_squares(torch.as_tensor(beams), torch.as_tensor(mask), torch.as_tensor(H))
    v, defined = v.numpy(), defined.numpy()
    last = np.maximum.accumulate(np.where(defined, np.arange(len(v)), -1))  # the last defined epoch so far
    held = np.where(last[:, None] >= 0, v[np.maximum(last, 0)], 0.0)
    return np.vstack([np.zeros((1, 3)), held[:-1]])
