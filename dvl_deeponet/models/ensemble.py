"""Seed ensemble: several trained members of one estimator, averaged."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Estimator
from .covariance import mixture


class SeedEnsemble(Estimator):
    """v_hat = (1/N) sum_n v_hat_n: the mean of N members that differ only in their training seed.

    The members share the inputs (normalizer, window, noise model: they come from the training
    trajectories and the noise seed, not the training seed), so one batch serves them all.

    Args:
        members: the trained members, one per seed; it serves the variants all of them serve.
    """

    def __init__(self, members: Sequence[Estimator]):
        super().__init__()
        self.members = nn.ModuleList(members)
        self.variants = tuple(v for v in members[0].variants if all(v in m.variants for m in members))
        self.name = f"{members[0].name} ensemble of {len(members)}"
        self.inputs = frozenset().union(*(m.inputs for m in members))
        self.reports_covariance = all(m.reports_covariance for m in members)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The members' mean v_hat (B, 3), m/s."""
        return torch.stack([member(batch) for member in self.members]).mean(dim=0)

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The members' mean v_hat and the covariance of their equal mixture (deep ensembles): the mean of the
        members' covariances plus their estimates' spread, (1/N) sum_n (v_n - v_hat)(v_n - v_hat)^T; None unless
        every member reports one."""
        estimates = [member.estimate(batch) for member in self.members]
        v = torch.stack([e[0] for e in estimates])
        if not self.reports_covariance:
            return v.mean(dim=0), None
        return mixture(v, torch.stack([e[1] for e in estimates]))
