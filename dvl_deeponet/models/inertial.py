"""IMU-aided velocity Kalman filter in beam space: the body-frame velocity propagated by the IMU."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import product

import torch

from ..errors import ConfigError
from ..physics import beam_matrix, normal_equations
from .base import Estimator, grid_vrmse
from .covariance import symmetric
from .least_squares import fit_beam_errors


class InertialFilter(Estimator):
    """Velocity and accelerometer-bias filter over the window, propagated by the IMU means u_k, updated by the beams.

    State x_k = [v_k, b_k] (body-frame velocity, m/s; accelerometer bias, m/s^2). Over one DVL interval dt,

        v_k = v_{k-1} + (a_k - b_{k-1}) dt - (omega_k x v_{k-1}) dt,   b_k = b_{k-1},

    with a_k = u_k[:3] the gravity-compensated acceleration (data.attitude.source=ins or ahrs: C f + b + g_b,
    which is dv_b/dt + omega x v_b) and omega_k = u_k[3:] the aligned gyro, both means over (t_{k-1}, t_k] (eq. 12).
    So F_k = [[I - [omega_k]_x dt, -I dt], [0, I]] and Q = diag(q_v^2 I, q_b^2 I). The measurement is the
    available beams, y_k = M_k H v_k + n, R = sigma^2 I: a missing beam is an absent row (as in kalman.py), so the
    filter serves variant III's epochs with fewer than three beams. Written in information form,

        P_k^-1 = (F P_{k-1} F^T + Q)^-1 + [H^T M_k H, 0; 0, 0] / sigma^2,
        x_k = P_k ((F P_{k-1} F^T + Q)^-1 (F x_{k-1} + [a_k dt, 0]) + [H^T M_k y_k, 0] / sigma^2),

    from a weak prior (v = 0, P_v = prior_std^2 I; b = 0, P_b = bias_std^2 I) at the window's first epoch, so it
    is causal and its memory is the window (`data.window`). The beams enter calibrated, (y - b) / (1 + s), with eq. 44's
    scale factor and bias fitted on the training windows as calibrated LS fits them (`calibrate`); then (q_v, q_b)
    are chosen from `grid_q_v` x `grid_q_b` by VRMSE on the validation trajectories (`tune`). Calibration and
    choice are fitted state (buffers, in the checkpoint); the config stays the run's input.

    Args:
        process_noise: q_v, the velocity's random walk (m/s per epoch), until `tune` chooses one.
        bias_noise: q_b, the accelerometer bias's random walk (m/s^2 per epoch), until `tune` chooses one.
        sigma: the beams' noise std (m/s).
        dt_s: the DVL interval dt (s).
        prior_std: the velocity prior's std (m/s).
        bias_std: the bias prior's std (m/s^2).
        calibrate: fit eq. 44's beam scale factor and bias on the training windows.
        grid_q_v: candidates for q_v; empty: `process_noise` alone.
        grid_q_b: candidates for q_b; empty: `bias_noise` alone.
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).

    Raises:
        ConfigError: a noise, std or dt that is not > 0.
    """

    name = "ins"
    reports_covariance = True  # the velocity block of its posterior P
    variants = ("I", "III")  # it propagates with the IMU: the DVL-only variant II has none
    inputs = frozenset({"beams", "mask", "imu", "y"})  # y: the output dtype

    def __init__(
        self,
        process_noise: float = 0.05,
        bias_noise: float = 0.001,
        sigma: float = 0.042,
        dt_s: float = 1.0,
        prior_std: float = 10.0,
        bias_std: float = 0.05,
        calibrate: bool = True,
        grid_q_v: Sequence[float] = (),
        grid_q_b: Sequence[float] = (),
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
    ):
        super().__init__()
        for key, value in (("process_noise", process_noise), ("bias_noise", bias_noise), ("sigma", sigma),
                           ("dt_s", dt_s), ("prior_std", prior_std), ("bias_std", bias_std)):
            if not value > 0:
                raise ConfigError(f"model.estimator.{key}={value}: expected a number > 0")
        self.register_fitted("fitted_q_v", torch.tensor(float(process_noise), dtype=torch.float64))
        self.register_fitted("fitted_q_b", torch.tensor(float(bias_noise), dtype=torch.float64))
        # Identity until fitted (and with calibrate=false): the checkpoint says which beams the filter used.
        self.register_fitted("fitted_beam_scale", torch.tensor(1.0, dtype=torch.float64))  # 1 + s
        self.register_fitted("fitted_beam_bias", torch.tensor(0.0, dtype=torch.float64))  # b, m/s
        self.sigma = float(sigma)
        self.dt = float(dt_s)
        self.prior_std = float(prior_std)
        self.bias_std = float(bias_std)
        self.calibrate = bool(calibrate)
        self.grid_q_v = [float(q) for q in grid_q_v]
        self.grid_q_b = [float(q) for q in grid_q_b]
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg), persistent=False)

    def why_not(self, variant: str) -> str:
        """It propagates with the IMU, which variant II does not have."""
        return "it propagates the velocity with the IMU, which variant II (DVL only) does not have; use model=kf"

    @property
    def process_noise(self) -> float:
        """q_v (m/s per epoch) as a Python float: the filter's arithmetic is that of the float it was given."""
        return float(self.fitted_q_v)

    @process_noise.setter
    def process_noise(self, q: float) -> None:
        self.fitted_q_v.fill_(q)

    @property
    def bias_noise(self) -> float:
        """q_b (m/s^2 per epoch): the random walk of the accelerometer bias."""
        return float(self.fitted_q_b)

    @bias_noise.setter
    def bias_noise(self, q: float) -> None:
        self.fitted_q_b.fill_(q)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The filtered velocity (B, 3), m/s, at each window's last epoch, with the fitted (q_v, q_b)."""
        v = self.filter(batch["beams"].double(), batch["mask"].double(), batch["imu"].double(),
                        self.process_noise, self.bias_noise)
        return v.to(batch["y"].dtype)

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The filtered velocity and the velocity block of its posterior covariance P at each window's last epoch."""
        x, P = self.posterior(batch["beams"].double(), batch["mask"].double(), batch["imu"].double(),
                              self.process_noise, self.bias_noise)
        dtype = batch["y"].dtype
        return x[:, :3].to(dtype), symmetric(P[:, :3, :3], dtype)

    def calibrated_beams(self, beams: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(y - b) / (1 + s) on the available beams; a missing beam stays 0 (its row is absent anyway).

        Args:
            beams: the beams (..., 4), m/s.
            mask: their availability (..., 4).

        Returns:
            The calibrated beams, m/s.
        """
        return torch.where(mask > 0, (beams - self.fitted_beam_bias) / self.fitted_beam_scale, torch.zeros_like(beams))

    def filter(self, beams: torch.Tensor, mask: torch.Tensor, imu: torch.Tensor, q_v: float,
               q_b: float) -> torch.Tensor:
        """Filtered velocity at the last epoch of each window.

        Args:
            beams: the beams (B, W, 4), m/s.
            mask: their availability (B, W, 4).
            imu: the IMU means u_k (B, W, 6): gravity-compensated acceleration (m/s^2), aligned gyro (rad/s).
            q_v: the velocity's random walk (m/s per epoch).
            q_b: the accelerometer bias's random walk (m/s^2 per epoch).

        Returns:
            v (B, 3), m/s.
        """
        return self.posterior(beams, mask, imu, q_v, q_b)[0][:, :3]

    def posterior(self, beams: torch.Tensor, mask: torch.Tensor, imu: torch.Tensor, q_v: float,
                  q_b: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior state and covariance at the last epoch of each window.

        Args:
            beams: the beams (B, W, 4), m/s (calibrated here).
            mask: their availability (B, W, 4).
            imu: the IMU means u_k (B, W, 6).
            q_v: the velocity's random walk (m/s per epoch).
            q_b: the accelerometer bias's random walk (m/s^2 per epoch).

        Returns:
            (x = [v (m/s), b (m/s^2)] (B, 6), P (B, 6, 6)).
        """
        H = self.beam_matrix.to(beams.dtype)
        beams = self.calibrated_beams(beams, mask)
        b, w = beams.shape[:2]
        normal, observed = normal_equations(beams.reshape(b * w, 4), mask.reshape(b * w, 4), H)
        return velocity_filter(normal.reshape(b, w, 3, 3) / self.sigma**2, observed.reshape(b, w, 3) / self.sigma**2,
                               imu, q_v, q_b, self.dt, self.prior_std, self.bias_std)

    def tune(self, validation: list[dict[str, torch.Tensor]], training: Iterable = ()) -> dict[str, float]:
        """Fit the beam calibration, then pick (q_v, q_b) from the grids by VRMSE (before training).

        Every candidate's VRMSE stays in `tuning_scores`, keyed (q_v, q_b).

        Args:
            validation: the validation batches, on which (q_v, q_b) is chosen.
            training: the training batches, on which the calibration is fitted (with `calibrate`).

        Returns:
            The choice {"process_noise": q_v, "bias_noise": q_b}.
        """
        if self.calibrate:
            fitted = fit_beam_errors(training, self.beam_matrix.double())
            if fitted is not None:
                self.fitted_beam_scale.fill_(fitted[0])
                self.fitted_beam_bias.fill_(fitted[1])
        grid = (product(self.grid_q_v or [self.process_noise], self.grid_q_b or [self.bias_noise])
                if self.grid_q_v or self.grid_q_b else ())
        scores = grid_vrmse(grid, lambda q: (self.filter(b["beams"].double(), b["mask"].double(), b["imu"].double(), *q)
                                             - b["v"].double() for b in validation))
        if scores:
            self.process_noise, self.bias_noise = min(scores, key=scores.get)
        self.tuning_scores = scores
        return {"process_noise": self.process_noise, "bias_noise": self.bias_noise}


def velocity_filter(info: torch.Tensor, rhs: torch.Tensor, imu: torch.Tensor, q_v: float, q_b: float, dt: float,
                    prior_std: float, bias_std: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The information-form filter of InertialFilter over S epochs, given each epoch's velocity information: the
    state [v, b] propagated by the IMU (F_k, Q), then updated by P_k^-1 += [info_k, 0; 0, 0], rhs += [rhs_k, 0]
    (the beams' H^T M_k H / sigma^2 and H^T M_k y_k / sigma^2, or a velocity measurement's R^-1 and R^-1 v_m).

    Args:
        info: the velocity information of each epoch (B, S, 3, 3); zero where an epoch measures nothing.
        rhs: its right-hand side (B, S, 3).
        imu: the IMU means u_k (B, S, 6): acceleration (m/s^2), aligned gyro (rad/s).
        q_v: the velocity's random walk (m/s per epoch).
        q_b: the accelerometer bias's random walk (m/s^2 per epoch).
        dt: the DVL interval (s).
        prior_std: the velocity prior's std (m/s) at the first epoch.
        bias_std: the bias prior's std (m/s^2).

    Returns:
        (x = [v (m/s), b (m/s^2)] (B, 6), P (B, 6, 6)) at the last epoch.
    """
    b, dtype = info.shape[0], info.dtype
    eye3 = torch.eye(3, dtype=dtype)
    Q = torch.block_diag(q_v**2 * eye3, q_b**2 * eye3)
    x = torch.zeros(b, 6, dtype=dtype)
    P = torch.block_diag(prior_std**2 * eye3, bias_std**2 * eye3).expand(b, 6, 6)
    F = torch.eye(6, dtype=dtype).repeat(b, 1, 1)
    F[:, :3, 3:] = -dt * eye3
    info_v = torch.zeros(b, 6, 6, dtype=dtype)
    rhs_v = torch.zeros(b, 6, dtype=dtype)
    for k in range(info.shape[1]):
        if k:  # the first epoch updates the prior; every later one is reached over an interval (t_{k-1}, t_k]
            acc, omega = imu[:, k, :3], imu[:, k, 3:]
            F[:, :3, :3] = eye3 - dt * skew(omega)
            x = (F @ x[..., None]).squeeze(-1)
            x[:, :3] += acc * dt
            P = F @ P @ F.transpose(1, 2) + Q
        prior_info = torch.linalg.inv(P)
        info_v[:, :3, :3], rhs_v[:, :3] = info[:, k], rhs[:, k]
        P = torch.linalg.inv(prior_info + info_v)
        P = 0.5 * (P + P.transpose(1, 2))  # keep it symmetric over the window's products
        x = (P @ ((prior_info @ x[..., None]).squeeze(-1) + rhs_v)[..., None]).squeeze(-1)
    return x, P


def skew(w: torch.Tensor) -> torch.Tensor:
    """[w]_x, the cross-product matrix: [w]_x v = w x v.

    Args:
        w: (..., 3).

    Returns:
        (..., 3, 3).
    """
    zero = torch.zeros_like(w[..., 0])
    return torch.stack([torch.stack([zero, -w[..., 2], w[..., 1]], -1),
                        torch.stack([w[..., 2], zero, -w[..., 0]], -1),
                        torch.stack([-w[..., 1], w[..., 0], zero], -1)], -2)
