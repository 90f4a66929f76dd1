"""Low-frequency anchoring: a network keeps the high frequencies, calibrated LS the low ones a position integrates."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..errors import ConfigError
from ..physics import least_squares
from .base import Estimator, Tuned, vrmse_of
from .least_squares import CalibratedLeastSquares

SUB_WINDOWED = ("branch", "beams", "mask", "imu")  # the batch keys with a time axis (B, W, .)
UNSHIFTABLE = frozenset({"tau", "imu_raw"})  # inputs of the last epoch alone: no earlier epoch's value in the batch
YAW_RATE = 5  # u_k's gyro z: A-KIT's IMU z axis is the body's (only y is flipped), so it reads the yaw rate
DT_S = 1.0  # A-KIT's DVL interval: the yaw increment of an epoch is its mean gyro z times this


def yaw(angle: torch.Tensor) -> torch.Tensor:
    """R_z(angle): the rotation about the body z axis.

    Args:
        angle: (...), rad.

    Returns:
        (..., 3, 3) rotations.
    """
    c, s, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)


def sub_windows(batch: dict[str, torch.Tensor], length: int, span: int) -> dict[str, torch.Tensor]:
    """The batch of the sub-windows of `length` epochs ending at each of the last `span` epochs.

    Args:
        batch: the batch of full windows (B, W, .), W >= length + span - 1.
        length: the epochs of a sub-window.
        span: how many of the last epochs get a sub-window.

    Returns:
        The batch keys with a time axis as (B * span, length, .), each window's sub-windows oldest first, and
        y, each sub-window's last epoch's beams.
    """
    out = {}
    for key in SUB_WINDOWED:
        if key in batch:  # unfold: (B, span, ., length) -> (B * span, length, .)
            x = batch[key][:, -(length + span - 1):].unfold(1, length, 1).transpose(2, 3)
            out[key] = x.reshape(-1, length, x.shape[-1])
    out["y"] = out["beams"][:, -1]
    return out


class Anchored(Estimator):
    """v_hat_k = n_k + R_k^T mean_{j=k-A+1..k} R_j (c_j - n_j): network n, the low frequencies of calibrated LS c.

    A smoother buys VRMSE with lag, and a network has a bias on trajectories unlike its training ones: both are
    low-frequency errors, which dead reckoning integrates (drift.py). Over a span of A epochs the network's own mean
    is replaced by calibrated LS's, whose errors are white, so that sum_k R_k v_hat_k over a stretch is calibrated LS's
    up to its ends: its drift tends to calibrated LS's, the floor of white noise, while within the span the
    network's smoothing stays. The means are taken in the frame of epoch k: R_k^T R_j is the yaw the gyro turned
    between j and k (`rotate`; a vehicle turns up to ~0.6 rad/s, and a mean in the body frame would leave the turning
    frame's share of the LS noise in the drift); without the IMU (variant II) the body frame. n_j is the network on the
    sub-window of W - A_max + 1 epochs ending at j; an epoch where LS is undefined (fewer than three beams) is left out.

    The network trains alone (A = 0: its last sub-window only); `tune_trained` chooses A from `spans` on the
    validation trajectories with the kept weights: the lowest VRMSE among the spans whose horizontal drift is at most
    LS's on the same trajectories, else the least drift (as report select=both picks estimators).

    Args:
        network: the learned estimator; it may not read inputs of the last epoch alone (UNSHIFTABLE).
        spans: the candidate spans A, in epochs, each from 1 to `window`.
        window: data.window, W epochs; the network's own window is W - max(spans) + 1.
        rotate: take the means in the frame of epoch k, turned by the gyro's yaw (needs the IMU); False: the body
            frame.
        beam_angle_deg: the beams' angle from the vertical (deg), for calibrated LS's beam matrix.
        azimuths_deg: the beams' azimuths (deg).

    Raises:
        ConfigError: a span outside 1..window, or a network that reads an input of the last epoch alone.
    """

    tuned_after_training = True
    tunes_on_draws = True  # one validation draw makes a trajectory's drift a single random-walk sample

    def __init__(self, network: Estimator, spans: Sequence[int], window: int, rotate: bool = True,
                 beam_angle_deg: float = 20.0, azimuths_deg=(45.0, 135.0, 225.0, 315.0)):
        super().__init__()
        self.spans = sorted(int(a) for a in spans)
        if not self.spans or self.spans[0] < 1 or self.spans[-1] > window:
            raise ConfigError(f"model.anchor.spans={list(spans)}: expected spans from 1 to data.window={window} epochs")
        if network.inputs & UNSHIFTABLE:
            raise ConfigError(f"model.anchor: the network {network.name} reads {sorted(network.inputs & UNSHIFTABLE)}, "
                              "which the batch holds for its last epoch only; anchoring needs it at every epoch")
        self.network = network
        self.anchor = CalibratedLeastSquares(beam_angle_deg, azimuths_deg)
        self.window, self.rotate = int(window), bool(rotate)
        self.length = self.window - self.spans[-1] + 1  # the network's own window
        self.register_fitted("fitted_span", torch.tensor(0))  # 0: the network alone (while training)
        # Its Python mirror is what forward reads: vmap (members.py) batches buffers, and an int() of one cannot be.
        self.span = 0
        self.register_load_state_dict_post_hook(lambda module, _: setattr(module, "span", int(module.fitted_span)))
        self.variants = network.variants
        self.name = f"{network.name}+anchor"
        self.inputs = network.inputs | {"beams", "mask", "y"} | ({"imu"} if rotate else set())

    def tune(self, validation, training=()) -> dict:
        """Calibrated LS's scale and bias from the training beams, and the network's own tuning.

        Args:
            validation: the validation batches.
            training: the training batches (calibrated LS fits eq. 44's scale and bias on them).

        Returns:
            The network's choice (Estimator.tune); calibrated LS's fit is fitted state, not a choice.
        """
        self.anchor.tune(validation, training)
        return self.network.tune(validation, training)

    def sub_windows(self, batch: dict[str, torch.Tensor], span: int) -> dict[str, torch.Tensor]:
        """The batch of the sub-windows of the network's own `length` epochs ending at each of the last `span` epochs
        (`sub_windows`)."""
        return sub_windows(batch, self.length, span)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, with the span chosen (0, the network alone, while training)."""
        return self.anchored(batch, self.span)

    def anchored(self, batch: dict[str, torch.Tensor], span: int, n: torch.Tensor | None = None) -> torch.Tensor:
        """v_hat of the batch with span A.

        Args:
            batch: the batch of full windows (B, W, .).
            span: A, in epochs; 0: the network alone.
            n: the network's velocities on the last >= A sub-windows (B, >= max(A, 1), 3); None: computed here.

        Returns:
            v_hat (B, 3), m/s.

        Raises:
            ValueError: the batch's window is not the one the estimator was built for.
        """
        if batch["beams"].shape[1] != self.window:
            raise ValueError(f"{self.name}: a window of {batch['beams'].shape[1]} epochs, built for {self.window}")
        b = batch["beams"].shape[0]
        if n is None:
            n = self.network(self.sub_windows(batch, max(span, 1))).reshape(b, max(span, 1), 3)
        n = n[:, -max(span, 1):]
        if span == 0:
            return n[:, -1]
        with torch.no_grad():
            c, defined = self.anchor.solve(batch["beams"][:, -span:].reshape(-1, 4),
                                           batch["mask"][:, -span:].reshape(-1, 4))
        c, defined = c.reshape(b, span, 3).to(n.dtype), defined.reshape(b, span, 1)
        difference = torch.where(defined, torch.nan_to_num(c) - n, torch.zeros_like(n))
        if self.rotate:  # into the frame of the last epoch: the yaw turned from j to k, sum of later increments
            increments = batch["imu"][:, -span:, YAW_RATE].double() * DT_S
            turned = increments.flip(1).cumsum(1).flip(1) - increments  # sum_{i=j+1..k}
            difference = (yaw(-turned).to(n.dtype) @ difference[..., None]).squeeze(-1)
        return n[:, -1] + difference.sum(1) / defined.sum(1).clamp_min(1)

    def tune_trained(self, validation, training=()) -> Tuned:
        """Choose A from `spans` on the validation draws, as the class says.

        The drift is the mean over the draws of the sum over the trajectories of each final drift.

        Args:
            validation: the validation draws, each a whole batch of ordered windows with R_k (rotation), dt_k (s),
                traj and y_full.
            training: unused.

        Returns:
            The choice {"span": A}, its validation VRMSE (m/s) and the tags anchor_span, anchor_val_drift_m and
            anchor_val_ls_drift_m.
        """
        widest = self.spans[-1]
        errors = {span: [] for span in [0, *self.spans]}
        with torch.no_grad():
            for batch in validation:  # the network once per batch on the widest span's sub-windows
                n = self.network(self.sub_windows(batch, widest)).reshape(len(batch["v"]), widest, 3)
                for span in errors:
                    errors[span].append(self.anchored(batch, span, n).double() - batch["v"].double())
            ls_drift = horizontal_drift(validation, [least_squares(batch["y_full"].double(), self.anchor.beam_matrix
                                                                   .double()) - batch["v"].double()
                                                     for batch in validation])
        scores = {span: (vrmse_of(e), horizontal_drift(validation, e)) for span, e in errors.items()}
        within = [span for span in scores if scores[span][1] <= ls_drift]
        span = min(within, key=lambda a: scores[a][0]) if within else min(scores, key=lambda a: scores[a][1])
        self.fitted_span.fill_(span)
        self.span = span
        self.tuning_scores, self.tuning_ls_drift = scores, ls_drift  # {A: (VRMSE, drift m)}, LS's drift (m)
        return Tuned({"span": span}, scores[span][0],
                     {"anchor_span": str(span), "anchor_val_drift_m": f"{scores[span][1]:.3f}",
                      "anchor_val_ls_drift_m": f"{ls_drift:.3f}"})


def horizontal_drift(batches, errors: list[torch.Tensor]) -> float:
    """Mean over the batches (draws) of the sum over their trajectories of each one's final drift (drift.py).

    A trajectory's final drift is |sum_k R_k e_k dt_k| (north, east); a batch holds whole trajectories.

    Args:
        batches: the validation draws, with rotation R_k (n, 3, 3), dt (n,) in s and traj (n,).
        errors: each batch's velocity errors e_k (n, 3), body frame, m/s.

    Returns:
        The drift, m.
    """
    total = 0.0
    for batch, error in zip(batches, errors, strict=True):
        ned = torch.einsum("bij,bj->bi", batch["rotation"].double(), error) * batch["dt"].double()[:, None]
        total += sum(float(ned[batch["traj"] == traj, :2].sum(0).norm()) for traj in torch.unique(batch["traj"]))
    return total / len(batches)
