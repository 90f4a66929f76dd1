"""What every estimator declares: the variants it serves, the inputs it reads, how it is trained and tuned.

build, train, module, members and inference ask an estimator these questions through `Estimator` alone;
none of them probes an estimator (`hasattr`) or names a concrete class (`isinstance`).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, NamedTuple

import torch
from torch import nn

from ..errors import ConfigError, VariantError

VARIANTS = ("I", "II", "III")
# The batch contract's model inputs (docs/design.md) a vehicle provides; "imu_raw" is read by BeamsNetV1 alone.
COMMON_INPUTS = frozenset({"branch", "tau", "beams", "mask", "y"})


class Tuned(NamedTuple):
    """What a tuning after training chose (`Estimator.tune_trained`): its settings and their validation VRMSE."""

    choice: dict[str, Any]
    validation_vrmse: float


class Estimator(nn.Module):
    """An estimator maps a batch of the batch contract to velocities (B, 3).

    Its protocol, each with a default here:
    - `variants`: the scenarios it can serve (`check_variant`, `why_not`);
    - `inputs`: the batch keys its forward reads (inference provides exactly these);
    - `loss(batch)`: its own training loss, or None for the module's eq. 34 (`own_loss` says which);
    - `learnable`: whether it has parameters to train;
    - `tune(validation, training)`: model-based parts choose their settings before training;
    - `tune_trained(validation, training)`: parts chosen after training, with the kept weights
      (`tuned_after_training` says whether there are any).
    """

    variants: tuple[str, ...] = VARIANTS
    name: str = "estimator"
    inputs: frozenset[str] = COMMON_INPUTS
    tuned_after_training: bool = False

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
