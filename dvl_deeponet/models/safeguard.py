"""Safeguard: a learned estimate is trusted only where the Kalman filter's posterior finds it plausible."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from itertools import product

import torch

from .base import Estimator, Tuned, grid_vrmse
from .kalman import KalmanFilter

INF = math.inf
log = logging.getLogger(__name__)


def none_if_nan(x: torch.Tensor) -> float | None:
    """A fitted scalar as a float; NaN (not chosen) as None."""
    value = float(x)
    return None if math.isnan(value) else value


def gated(v_net: torch.Tensor, v_filter: torch.Tensor, P: torch.Tensor, k: float) -> torch.Tensor:
    """v_f + d min(1, k / m), d = v_net - v_f, m^2 = d^T P^-1 d: v_net pulled onto the filter's k-sigma ellipsoid."""
    d = v_net.double() - v_filter
    m = torch.linalg.solve(P, d[..., None]).squeeze(-1).mul(d).sum(-1).clamp_min(0).sqrt()
    scale = torch.where(m > k, k / m.clamp_min(1e-300), torch.ones_like(m))  # inside the ellipsoid: unchanged
    return v_filter + d * scale[:, None]


IMU_CHANNELS = slice(4, None)  # the branch row is [y_k || u_k] (eq. 15): the IMU after the four beams


def imu_features(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """The current epoch's normalized IMU input u_k (B, 6); (B, 0) for the DVL-only branch."""
    return batch["branch"][:, -1, IMU_CHANNELS].double()


def mahalanobis(x: torch.Tensor, mean: torch.Tensor, precision: torch.Tensor) -> torch.Tensor:
    """sqrt((x - mean)^T precision (x - mean)) per row."""
    d = x - mean
    return ((d @ precision) * d).sum(-1).clamp_min(0).sqrt()


class FilterGate(Estimator):
    """The network's velocity where it lies within k standard deviations of the beam-space Kalman filter's
    posterior (v_f, P), else moved onto that ellipsoid (`gated`): k = inf is the network alone, k = 0 the filter.

    The filter sees only this epoch's window of beams (reference=beams: the current epoch's beams alone, which
    cannot lag behind a manoeuvre the way a random-walk filter does), so the gate asks whether the beams can
    explain the network's answer; on inputs unlike the training data (a manoeuvre never seen, an IMU that reads gravity)
    a network can be confidently wrong while the beams still say where the velocity is. `tune_trained` chooses
    the filter's process noise from its grid, then k from `grid`, by VRMSE on the validation trajectories with
    the kept weights (build.tune_trained): every setting comes from validation data. While training, k is None
    and the gate is open, so the network learns as it would without it.

    The input guard closes the gate (k = 0, the filter alone) on epochs whose IMU input u_k lies farther from
    the training inputs than a quantile q of the training epochs' own Mahalanobis distances: outside the
    training distribution the network extrapolates. Its mean, precision and threshold come from the training
    trajectories; q is chosen from `guard_grid` (null: no guard) together with k on validation, a tie going
    to the earlier entry. The DVL-only branch has no IMU and no guard.
    """

    REFERENCES = ("filter", "beams")
    tuned_after_training = True

    def __init__(self, network: Estimator, filter: KalmanFilter, k: float | None = None, reference: str = "filter",
                 grid: Sequence[float] = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0, INF),
                 guard_quantile: float | None = None, guard_grid: Sequence[float | None] = (None,),
                 guard_mean: Sequence[float] | None = None, guard_precision: Sequence[Sequence[float]] | None = None,
                 guard_threshold: float | None = None):
        super().__init__()
        self.network = network
        self.filter = filter
        # Fitted state (chosen on validation and training data), saved in the checkpoint; NaN: not chosen (None)
        for name in ("fitted_k", "fitted_quantile", "fitted_threshold"):
            self.register_fitted(name, torch.tensor(math.nan, dtype=torch.float64))
        self.register_fitted("fitted_mean", torch.zeros(0, dtype=torch.float64))
        self.register_fitted("fitted_precision", torch.zeros(0, 0, dtype=torch.float64))
        self.register_load_state_dict_pre_hook(take_guard_sizes)
        self.k = None if k is None else float(k)
        self.grid = [float(g) for g in grid]
        if any(g < 0 or math.isnan(g) for g in self.grid) or (k is not None and not float(k) >= 0):
            raise ValueError(f"k={k} and grid={list(grid)} must be >= 0 (inf: the network alone)")
        if reference not in self.REFERENCES:
            raise ValueError(f"reference={reference!r}: expected one of {', '.join(self.REFERENCES)}")
        self.reference = reference
        self.guard_grid = [None if q is None else float(q) for q in guard_grid]
        if any(q is not None and not 0 < q <= 1 for q in self.guard_grid):
            raise ValueError(f"guard_grid={list(guard_grid)}: quantiles must be in (0, 1], or null (no guard)")
        self.guard_quantile = guard_quantile
        if guard_quantile is not None and guard_threshold is not None:  # given: an older run logged them
            self.guard = (torch.tensor(guard_mean, dtype=torch.float64),
                          torch.tensor(guard_precision, dtype=torch.float64), float(guard_threshold))
        self.variants = tuple(v for v in network.variants if v in filter.variants)
        self.name = f"{network.name}+gate"
        self.inputs = network.inputs | {"beams", "mask", "branch"}  # branch: the guard's IMU input u_k

    @property
    def k(self) -> float | None:
        return none_if_nan(self.fitted_k)

    @k.setter
    def k(self, k: float | None) -> None:
        self.fitted_k.fill_(math.nan if k is None else k)

    @property
    def guard_quantile(self) -> float | None:
        return none_if_nan(self.fitted_quantile)

    @guard_quantile.setter
    def guard_quantile(self, q: float | None) -> None:
        self.fitted_quantile.fill_(math.nan if q is None else q)

    @property
    def guard(self) -> tuple[torch.Tensor, torch.Tensor, float] | None:
        """(mean, precision, threshold) of the training IMU inputs when the guard is on, else None."""
        threshold = none_if_nan(self.fitted_threshold)
        return None if threshold is None else (self.fitted_mean, self.fitted_precision, threshold)

    @guard.setter
    def guard(self, guard: tuple[torch.Tensor, torch.Tensor, float] | None) -> None:
        mean, precision, threshold = guard or (torch.zeros(0), torch.zeros(0, 0), math.nan)
        self.fitted_mean, self.fitted_precision = mean.double().clone(), precision.double().clone()
        self.fitted_threshold.fill_(threshold)

    def tune(self, validation, training=()) -> dict:
        """Before training only the network's parts choose (e.g. a residual's Kalman filter); the gate waits for the
        trained weights (`tune_trained`)."""
        return self.network.tune(validation, training)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        v_net = self.network(batch)
        if self.k is None or (self.k == INF and self.guard is None):
            return v_net
        outside = self.outside(batch, self.guard)
        v_ref, P = self.posterior(batch)
        v_filter = self.fallback(batch, v_ref) if outside is not None and outside.any() else None
        return self.combine(v_net.double(), v_ref, P, self.k, outside, v_filter).to(v_net.dtype)

    def posterior(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(v_f, P): the filter over the window, or (reference=beams) over the current epoch alone, which is LS
        with P = sigma^2 (H^T M H)^-1 where the beams observe v: the gate is then innovation gating on the beams."""
        beams, mask = batch["beams"].double(), batch["mask"].double()
        if self.reference == "beams":  # no memory: no lag behind a manoeuvre, whatever the process noise
            beams, mask = beams[:, -1:], mask[:, -1:]
        return self.filter.posterior(beams, mask, self.filter.process_noise)

    def fallback(self, batch: dict[str, torch.Tensor], v_ref: torch.Tensor) -> torch.Tensor:
        """The windowed filter's velocity, what the guard hands unfamiliar epochs to."""
        if self.reference == "filter":  # the reference is that filter already
            return v_ref
        return self.filter.posterior(batch["beams"].double(), batch["mask"].double(), self.filter.process_noise)[0]

    @staticmethod
    def outside(batch: dict[str, torch.Tensor], guard) -> torch.Tensor | None:
        """Which epochs' IMU input is beyond the guard's threshold; None without a guard."""
        if guard is None:
            return None
        mean, precision, threshold = guard
        return mahalanobis(imu_features(batch), mean, precision) > threshold

    @staticmethod
    def combine(v_net, v_ref, P, k: float, outside: torch.Tensor | None, v_filter: torch.Tensor | None
                ) -> torch.Tensor:
        """The gate with k around the reference (v_ref, P), the filter's v_filter on the epochs the guard marks."""
        v = gated(v_net, v_ref, P, k)
        return v if v_filter is None else torch.where(outside[:, None], v_filter, v)

    def training_distances(self, train_batches) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """Mean and precision of the training epochs' IMU inputs and their Mahalanobis distances; None without IMU."""
        x = torch.cat([imu_features(b) for b in train_batches])
        if x.shape[1] == 0:
            return None
        mean, precision = x.mean(0), torch.linalg.pinv(torch.cov(x.T))
        return mean, precision, mahalanobis(x, mean, precision)

    def tune_trained(self, batches: list[dict[str, torch.Tensor]], train_batches=()) -> Tuned:
        """Pick the filter's process noise, then (q, k) from `guard_grid` x `grid` by VRMSE on validation batches,
        the guard's statistics from `train_batches`; returns the choice (kept as fitted state) and the
        gated validation VRMSE.

        The VRMSE of every (q, k) stays in `tuning_scores`, the chosen one in `validation_vrmse`."""
        chosen = self.filter.tune(batches)  # the reference (or, reference=beams, the guard's fallback)
        training = self.training
        self.eval()
        with torch.no_grad():
            parts = [(self.network(b).double(), *self.posterior(b), b["v"].double()) for b in batches]
        self.train(training)
        fitted = self.training_distances(train_batches) if any(q is not None for q in self.guard_grid) else None
        guards = {None: None} | ({q: (*fitted[:2], float(torch.quantile(fitted[2], q)))
                                  for q in self.guard_grid if q is not None} if fitted is not None else {})
        filtered = [self.fallback(b, v_ref) if len(guards) > 1 else None  # only a guard hands epochs to it
                    for b, (_, v_ref, _, _) in zip(batches, parts, strict=True)]
        outside = {q: [self.outside(b, guards[q]) for b in batches] for q in self.guard_grid if q in guards}
        self.tuning_scores = grid_vrmse(product(outside, self.grid), lambda qk: (
            self.combine(v_net, v_ref, P, qk[1], out, None if out is None else v_f) - v
            for (v_net, v_ref, P, v), out, v_f in zip(parts, outside[qk[0]], filtered, strict=True)))
        self.guard_quantile, self.k = min(self.tuning_scores, key=self.tuning_scores.get)
        self.guard = guards[self.guard_quantile]
        self.validation_vrmse = self.tuning_scores[(self.guard_quantile, self.k)]
        choice = {"k": self.k, "filter.process_noise": chosen["process_noise"], "guard_quantile": self.guard_quantile}
        if self.guard is not None:
            mean, precision, threshold = self.guard
            choice |= {"guard_mean": mean.tolist(), "guard_precision": precision.tolist(), "guard_threshold": threshold}
        log.info("safeguard tuned on validation: k=%s, guard quantile %s (validation VRMSE per k at that quantile: %s)",
                 self.k, self.guard_quantile,
                 {k: round(v, 4) for (q, k), v in self.tuning_scores.items() if q == self.guard_quantile})
        tags = {"safeguard_k": str(self.k),  # inf: the network alone, 0: the filter alone
                "safeguard_guard": str(self.guard_quantile)}  # None: no input guard
        return Tuned(choice, self.validation_vrmse, tags)


def take_guard_sizes(gate: FilterGate, state_dict: dict, prefix: str, *args) -> None:
    """Before a state_dict loads into `gate`: its guard's statistics take the checkpoint's sizes (the IMU input's,
    0 until fitted), so that load_state_dict copies them instead of refusing a shape."""
    for name in ("fitted_mean", "fitted_precision"):
        if prefix + name in state_dict:
            setattr(gate, name, torch.empty_like(state_dict[prefix + name], dtype=torch.float64))
