"""The IMU-aided velocity filter fusing another estimator's velocity, weighted by the covariance it reports."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import product

import torch

from ..errors import ConfigError
from .anchor import UNSHIFTABLE, sub_windows
from .base import Estimator, Tuned, grid_vrmse
from .covariance import symmetric
from .inertial import velocity_filter


class FusedFilter(Estimator):
    """The IMU-aided filter of models/inertial.py with a velocity measurement: another estimator's v_m and R_m.

    State x_k = [v_k, b_k] and its propagation over each DVL interval are InertialFilter's,

        v_k = v_{k-1} + (a_k - b_{k-1}) dt - (omega_k x v_{k-1}) dt,   b_k = b_{k-1},
        F_k = [[I - [omega_k]_x dt, -I dt], [0, I]],   Q = diag(q_v^2 I, q_b^2 I),

    with the IMU means u_k = [a_k, omega_k] (eq. 12). The measurement at epoch k is the measurement estimator's
    (v_m,k, R_m,k) = estimate(sub-window ending at k) (Estimator.estimate), so H = [I_3, 0] and R = R_m,k: an epoch
    counts for what its covariance says it is worth. In information form,

        P_k^-1 = (F P_{k-1} F^T + Q)^-1 + [R_m,k^-1, 0; 0, 0],
        x_k = P_k ((F P_{k-1} F^T + Q)^-1 (F x_{k-1} + [a_k dt, 0]) + [R_m,k^-1 v_m,k, 0]),

    from InertialFilter's weak prior at the first of the filter's epochs. Where the measurement is undefined (NaN,
    e.g. LS with fewer than three beams, eq. 10) the epoch adds no information: a pure IMU propagation.

    The measurement reads sub-windows of `measurement_window` (L) epochs ending at each of the filter's last
    W - L + 1 epochs (anchor.sub_windows), W = data.window: LS needs one epoch, a Kalman filter or a network its own
    window. A measurement reads no input of the last epoch alone (anchor.UNSHIFTABLE).

    Model-based measurement: its own tuning (e.g. the Kalman filter's q, calibrated LS's beam errors) on the last
    sub-windows, then (q_v, q_b) from `grid_q_v` x `grid_q_b` by VRMSE on the validation trajectories (`tune`).
    Learned measurement (with a covariance: uncertainty head): the run trains it on the last sub-window of each
    window, the fused filter off (its covariance head by the Gaussian NLL, models/variance.py); after training
    (q_v, q_b) are chosen likewise with the kept weights (`tune_trained`) and the filter applies from then on.
    Its covariance is the velocity block of the posterior P_k; recalibrated on validation like every covariance.

    Args:
        measurement: the estimator whose (v_m, R_m) the filter takes; it must report a covariance.
        window: data.window, W epochs.
        measurement_window: L, the epochs of the measurement's sub-windows, 1..W.
        process_noise: q_v (m/s per epoch), until chosen.
        bias_noise: q_b (m/s^2 per epoch), until chosen.
        dt_s: the DVL interval dt (s).
        prior_std: the velocity prior's std (m/s).
        bias_std: the bias prior's std (m/s^2).
        grid_q_v: candidates for q_v; empty: `process_noise` alone.
        grid_q_b: candidates for q_b; empty: `bias_noise` alone.

    Raises:
        ConfigError: no measurement, one without a covariance, tuned after training or reading an input of the last
            epoch alone; a sub-window outside 1..W; a noise, std or dt that is not > 0.
    """

    reports_covariance = True  # the velocity block of its posterior

    def __init__(self, measurement: Estimator | None = None, window: int = 20, measurement_window: int = 1,
                 process_noise: float = 0.05, bias_noise: float = 0.001, dt_s: float = 1.0, prior_std: float = 10.0,
                 bias_std: float = 0.05, grid_q_v: Sequence[float] = (), grid_q_b: Sequence[float] = ()):
        super().__init__()
        if measurement is None:
            raise ConfigError("model.measurement: the fused filter needs a measurement estimator, e.g. "
                              "measurement=ls (conf/measurement/)")
        if not measurement.reports_covariance:
            raise ConfigError(f"model.measurement: {measurement.name} reports no covariance, which the filter weighs "
                              "it by; a learned one needs a variance head (conf/measurement/cnn_kf_aug.yaml)")
        if measurement.tuned_after_training or measurement.inputs & UNSHIFTABLE:
            raise ConfigError(f"model.measurement: {measurement.name} is tuned after training or reads "
                              f"{sorted(measurement.inputs & UNSHIFTABLE)} (the last epoch's alone); the filter needs "
                              "it at every epoch of its window, as built")
        if not 1 <= measurement_window <= window:
            raise ConfigError(f"model.estimator.measurement_window={measurement_window}: expected 1 to "
                              f"data.window={window} epochs")
        for key, value in (("process_noise", process_noise), ("bias_noise", bias_noise), ("dt_s", dt_s),
                           ("prior_std", prior_std), ("bias_std", bias_std)):
            if not value > 0:
                raise ConfigError(f"model.estimator.{key}={value}: expected a number > 0")
        self.measurement = measurement
        self.window, self.length = int(window), int(measurement_window)
        self.span = self.window - self.length + 1  # the filter's epochs
        self.register_fitted("fitted_q_v", torch.tensor(float(process_noise), dtype=torch.float64))
        self.register_fitted("fitted_q_b", torch.tensor(float(bias_noise), dtype=torch.float64))
        # 0 while a learned measurement trains (its estimate alone), 1 once (q_v, q_b) are chosen for its weights.
        self.register_fitted("fitted_fusing", torch.tensor(0 if measurement.learnable else 1))
        self.dt, self.prior_std, self.bias_std = float(dt_s), float(prior_std), float(bias_std)
        self.grid_q_v = [float(q) for q in grid_q_v]
        self.grid_q_b = [float(q) for q in grid_q_b]
        # A model-based measurement is defined or NaN at each epoch, which the filter propagates through (LS in
        # variant III); a learned one is only as good as the scenarios it serves.
        self.variants = tuple(v for v in ("I", "III") if v in measurement.variants or not measurement.learnable)
        self.name = f"ins fusing {measurement.name}"
        self.inputs = measurement.inputs | {"beams", "imu"}  # beams: the sub-windows' y; imu: the propagation

    def why_not(self, variant: str) -> str:
        if variant == "II":
            return "it propagates the velocity with the IMU, which variant II (DVL only) does not have"
        return f"its measurement {self.measurement.name} does not: {self.measurement.why_not(variant)}"

    @property
    def process_noise(self) -> float:
        """q_v (m/s per epoch) as a Python float."""
        return float(self.fitted_q_v)

    @property
    def bias_noise(self) -> float:
        """q_b (m/s^2 per epoch)."""
        return float(self.fitted_q_b)

    @property
    def fusing(self) -> bool:
        """Whether the filter applies (else the measurement alone, while a learned one trains)."""
        return bool(self.fitted_fusing)

    @property
    def trains_covariance(self) -> bool:
        return self.measurement.trains_covariance

    @property
    def tuned_after_training(self) -> bool:
        return self.measurement.learnable

    def last_sub_window(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The measurement's sub-window ending at the last epoch, with the batch's targets (v) where it has them."""
        return sub_windows(batch, self.length, 1) | {k: batch[k] for k in ("v", "y_full") if k in batch}

    def measurements(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(v_m (B, S, 3), R_m (B, S, 3, 3)) of the measurement on the sub-windows ending at each of the filter's S
        epochs, oldest first (float64; NaN where undefined).

        Raises:
            ValueError: the batch's window is not the one the filter was built for.
        """
        if batch["beams"].shape[1] != self.window:
            raise ValueError(f"{self.name}: a window of {batch['beams'].shape[1]} epochs, built for {self.window}")
        b = batch["beams"].shape[0]
        v, R = self.measurement.estimate(sub_windows(batch, self.length, self.span))
        return v.double().reshape(b, self.span, 3), R.double().reshape(b, self.span, 3, 3)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The fused velocity (B, 3), m/s, at each window's last epoch (the measurement alone until fusing)."""
        return self.velocity_covariance(batch)[0]

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """v_hat and the velocity block of the posterior P at the last epoch; until fusing, the measurement's own
        estimate on the last sub-window (what a learned one trains on, its covariance by the NLL)."""
        if not self.fusing:
            return self.measurement.velocity_covariance(self.last_sub_window(batch))
        v_m, R_m = self.measurements(batch)
        x, P = self.posterior(v_m, R_m, batch["imu"][:, -self.span:].double(), self.process_noise, self.bias_noise)
        dtype = batch["beams"].dtype
        return x[:, :3].to(dtype), symmetric(P[:, :3, :3], dtype)

    def posterior(self, v_m: torch.Tensor, R_m: torch.Tensor, imu: torch.Tensor, q_v: float,
                  q_b: float) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior state and covariance at the last epoch, as the class says.

        Args:
            v_m: the measured velocities (B, S, 3), m/s; NaN where undefined.
            R_m: their covariances (B, S, 3, 3), (m/s)^2.
            imu: the IMU means u_k (B, S, 6) of the same epochs: acceleration (m/s^2), aligned gyro (rad/s).
            q_v: the velocity's random walk (m/s per epoch).
            q_b: the accelerometer bias's random walk (m/s^2 per epoch).

        Returns:
            (x = [v (m/s), b (m/s^2)] (B, 6), P (B, 6, 6)).
        """
        eye3 = torch.eye(3, dtype=v_m.dtype)
        defined = torch.isfinite(v_m).all(-1) & torch.isfinite(R_m).flatten(-2).all(-1)  # (B, S)
        # R^-1 and R^-1 v_m, zero where the measurement is undefined: that epoch only propagates.
        R_safe = torch.where(defined[..., None, None], R_m, eye3)
        R_info = torch.where(defined[..., None, None], torch.linalg.inv(R_safe), torch.zeros_like(R_m))
        R_rhs = (R_info @ torch.nan_to_num(v_m)[..., None]).squeeze(-1)
        return velocity_filter(R_info, R_rhs, imu, q_v, q_b, self.dt, self.prior_std, self.bias_std)

    def tune(self, validation: list[dict[str, torch.Tensor]], training: Iterable = ()) -> dict[str, float]:
        """The measurement's own tuning on the last sub-windows; with a model-based one, (q_v, q_b) as well.

        Args:
            validation: the validation batches.
            training: the training batches (e.g. calibrated LS fits its beam errors on them).

        Returns:
            The choice: {"process_noise": q_v, "bias_noise": q_b} (model-based measurement) and the measurement's,
            as measurement.<key>.
        """
        chosen = self.measurement.tune([self.last_sub_window(b) for b in validation],
                                       (self.last_sub_window(b) for b in training))
        choice = {f"measurement.{k}": v for k, v in chosen.items()}
        if not self.measurement.learnable:
            choice = self.choose_noise(validation) | choice
        return choice

    def tune_trained(self, validation: list[dict[str, torch.Tensor]], training: Iterable = ()) -> Tuned | None:
        """(q_v, q_b) with the trained measurement's weights, on the validation trajectories; None when the
        measurement is model-based (chosen before training, `tune`).

        Returns:
            The choice, its validation VRMSE (m/s) and the tags fused_q_v, fused_q_b.
        """
        if not self.tuned_after_training:
            return None
        choice = self.choose_noise(validation)
        tags = {"fused_q_v": str(self.process_noise), "fused_q_b": str(self.bias_noise)}
        return Tuned(choice, self.tuning_scores[(self.process_noise, self.bias_noise)], tags)

    def choose_noise(self, validation: list[dict[str, torch.Tensor]]) -> dict[str, float]:
        """Pick (q_v, q_b) from the grids by VRMSE (eq. 47) of the fused velocity on `validation`; the filter fuses
        from then on. Every candidate's VRMSE stays in `tuning_scores`, keyed (q_v, q_b).

        Returns:
            {"process_noise": q_v, "bias_noise": q_b}.
        """
        training = self.training
        self.eval()
        with torch.no_grad():  # the measurement once per batch, then every candidate's filter on it
            parts = [(*self.measurements(b), b["imu"][:, -self.span:].double(), b["v"].double()) for b in validation]
        self.train(training)
        scores = grid_vrmse(product(self.grid_q_v or [self.process_noise], self.grid_q_b or [self.bias_noise]),
                            lambda q: (self.posterior(v_m, R_m, imu, *q)[0][:, :3] - v for v_m, R_m, imu, v in parts))
        q_v, q_b = min(scores, key=scores.get)
        self.fitted_q_v.fill_(q_v)
        self.fitted_q_b.fill_(q_b)
        self.fitted_fusing.fill_(1)
        self.tuning_scores = scores
        return {"process_noise": q_v, "bias_noise": q_b}
