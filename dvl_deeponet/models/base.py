"""What every estimator declares: the variants it serves, the inputs it reads, how it is trained and tuned.

build, train, module, members and inference ask an estimator these questions through `Estimator` alone;
none of them probes an estimator (`hasattr`) or names a concrete class (`isinstance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Iterable
from typing import Any, NamedTuple, TypeVar

import torch
from torch import nn

from ..errors import ConfigError, VariantError

VARIANTS = ("I", "II", "III")
# The batch contract's model inputs (docs/design.md) a vehicle provides; "imu_raw" is read by BeamsNetV1 alone.
COMMON_INPUTS = frozenset({"branch", "tau", "beams", "mask", "y"})


Candidate = TypeVar("Candidate", bound=Hashable)


def vrmse_of(errors: list[torch.Tensor]) -> float:
    """VRMSE (eq. 47) over the batches' errors v_hat - v (n, 3), m/s; NaN without any."""
    return float(torch.cat(errors).pow(2).sum(1).mean().sqrt()) if errors else math.nan


def grid_vrmse(candidates: Iterable[Candidate],
               errors_of: Callable[[Candidate], Iterable[torch.Tensor]]) -> dict[Candidate, float]:
    """Each candidate setting's VRMSE (`vrmse_of`) of its errors on the validation batches, inf where it is not
    finite, so that a setting that diverges is never the choice, `min(scores, key=scores.get)`."""
    scores = {}
    for candidate in candidates:
        score = vrmse_of(list(errors_of(candidate)))
        scores[candidate] = score if math.isfinite(score) else math.inf
    return scores


class Tuned(NamedTuple):
    """What a tuning after training chose (`Estimator.tune_trained`): its settings and their validation VRMSE."""

    choice: dict[str, Any]
    validation_vrmse: float
    tags: dict[str, str]  # what the run's MLflow tags say of the choice (the report reads them)


class Estimator(nn.Module):
    """An estimator maps a batch of the batch contract to velocities (B, 3).

    Its protocol, each with a default here:
    - `variants`: the scenarios it can serve (`check_variant`, `why_not`);
    - `inputs`: the batch keys its forward reads (inference provides exactly these);
    - `loss(batch)`: its own training loss, or None for the module's eq. 34 (`own_loss` says which);
    - `learnable`: whether it has parameters to train;
    - `tune(validation, training)`: model-based parts choose their settings before training;
    - `tune_trained(validation, training)`: parts chosen after training, with the kept weights
      (`tuned_after_training` says whether there are any; `tunes_on_draws`: on the drift score's K validation draws);
    - `fitted_state()`: what tuning chose, as buffers of its state_dict (`register_fitted`), so a checkpoint holds
      it and the config stays the run's input;
    - `estimate(batch)`: v_hat and its covariance (B, 3, 3), recalibrated on validation (`add_calibration`), or
      None: `reports_covariance` says whether it has one (`velocity_covariance` is its own, before recalibration).
    """

    variants: tuple[str, ...] = VARIANTS
    name: str = "estimator"
    inputs: frozenset[str] = COMMON_INPUTS
    tuned_after_training: bool = False
    tunes_on_draws: bool = False  # tune_trained gets the validation trajectories' K noise draws, a whole batch each
    fitted_names: tuple[str, ...] = ()  # its own fitted buffers (register_fitted); its parts keep theirs
    reports_covariance: bool = False  # velocity_covariance gives a covariance; False: None, never a made-up one
    trains_covariance: bool = False  # its covariance has weights, trained by the Gaussian NLL (models.variance)

    def check_variant(self, variant: str) -> None:
        """Stop before training when asked for a scenario the estimator cannot serve."""
        if variant not in VARIANTS:
            raise ConfigError(f"variant={variant}: expected one of {', '.join(VARIANTS)}")
        if variant not in self.variants:
            raise VariantError(
                f"model={self.name} cannot serve variant={variant}: it serves variant "
                f"{' or '.join(self.variants)} ({self.why_not(variant)})"
            )

    def why_not(self, variant: str) -> str:
        return "see its docstring"

    @property
    def learnable(self) -> bool:
        """Model-based estimators have no parameters: they skip fit and go straight to test."""
        return any(p.requires_grad for p in self.parameters())

    def loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | None:
        """Its own loss terms and their total ("loss"), e.g. one trained on beams; None: the module's eq. 34."""
        return None

    @property
    def own_loss(self) -> bool:
        """Whether `loss` is its own (overridden) rather than the module's eq. 34."""
        return type(self).loss is not Estimator.loss

    def tune(self, validation: list[dict[str, torch.Tensor]], training: Iterable = ()) -> dict[str, Any]:
        """Choose the settings of model-based parts on validation batches, before training; returns the choice
        (the keys of its config node); {} when there is nothing to choose."""
        return {}

    def tune_trained(self, validation: list[dict[str, torch.Tensor]], training: Iterable = ()) -> Tuned | None:
        """Choose the settings that depend on the trained weights (with the kept checkpoint loaded); None when
        there are none (`tuned_after_training` is False)."""
        return None

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """v_hat (B, 3) and its own covariance (B, 3, 3), (m/s)^2, before recalibration; None: it reports none."""
        return self(batch), None

    def estimate(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """v_hat (B, 3), m/s, and its covariance (B, 3, 3), (m/s)^2, times the scale recalibrated on validation
        (`add_calibration`; eq. of docs/design.md "Uncertainty"); None when the estimator reports none."""
        v, P = self.velocity_covariance(batch)
        if P is not None and self.calibrated:
            P = P * self.covariance_scale.to(P.dtype)
        return v, P

    def add_calibration(self) -> None:
        """The recalibration fitted on the validation trajectories (scoring.uncertainty.fit_calibration), as fitted
        state: `covariance_scale` c (P -> c P) and `error_correlation` rho, the first-order Gauss-Markov correlation
        of consecutive epochs' whitened errors, which the position covariance integrates."""
        self.register_fitted("covariance_scale", torch.tensor(1.0, dtype=torch.float64))
        self.register_fitted("error_correlation", torch.tensor(0.0, dtype=torch.float64))

    @property
    def calibrated(self) -> bool:
        """Whether it holds a recalibration (`add_calibration`)."""
        return "covariance_scale" in self.fitted_names

    def register_fitted(self, name: str, value: torch.Tensor) -> None:
        """A buffer of fitted state (chosen on validation or training data): saved with the weights."""
        self.register_buffer(name, value)
        self.fitted_names = (*self.fitted_names, name)

    def fitted_state(self) -> dict[str, torch.Tensor]:
        """Every fitted buffer of the estimator and its parts, by state_dict key."""
        return {f"{prefix}.{name}" if prefix else name: getattr(part, name)
                for prefix, part in self.named_modules() if isinstance(part, Estimator) for name in part.fitted_names}

    def load_fitted(self, state: dict[str, torch.Tensor]) -> None:
        """Take the fitted state of another estimator of the same config (`fitted_state()`), e.g. a seed's member."""
        unexpected = set(state) - set(self.fitted_state())
        if unexpected:
            raise ValueError(f"{self.name}: no fitted state {sorted(unexpected)}")
        self.load_state_dict(state, strict=False)

    def load_weights(self, state: dict[str, torch.Tensor]) -> None:
        """load_state_dict(strict); a checkpoint written before the fitted state was saved with the weights may lack
        it (its run's config holds the tuned values, as built)."""
        try:
            self.load_state_dict(state, strict=True)
        except RuntimeError:
            expected = set(self.state_dict())
            missing = expected - set(state)
            if not missing or not missing <= set(self.fitted_state()) or set(state) - expected:
                raise
            self.load_state_dict(state, strict=False)  # shapes are still checked: a RuntimeError as before
