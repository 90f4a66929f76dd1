"""Residual form: a learned estimator corrects a physics estimate instead of replacing it."""

from __future__ import annotations

import torch

from .base import Estimator


class Residual(Estimator):
    """v_hat = v_physics + network(batch): LS (variants I, II) or the Kalman filter (any beams) plus a correction.

    A poor extrapolation of the network can then only move the estimate by what it learned to correct,
    never leave the physics solution far behind. The physics part has no trained parameters.

    Args:
        network: the learned correction.
        physics: the physics estimator (its parameters frozen); it serves the variants both serve.
    """

    def __init__(self, network: Estimator, physics: Estimator):
        super().__init__()
        self.network = network
        self.physics = physics.requires_grad_(False)
        self.variants = tuple(v for v in network.variants if v in physics.variants)
        self.name = f"{network.name}+{physics.name}"
        self.inputs = network.inputs | physics.inputs

    def tune(self, validation, training=()) -> dict:
        """The physics part's choice (e.g. the Kalman filter's process noise); the network is trained instead.

        Args:
            validation: the validation batches.
            training: the training batches.

        Returns:
            The physics part's choice.
        """
        return self.physics.tune(validation, training)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_physics + network(batch) (B, 3), m/s; no gradient through the physics part."""
        with torch.no_grad():
            v_physics = self.physics(batch)
        return v_physics + self.network(batch)
