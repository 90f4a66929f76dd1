"""A learned estimator's uncertainty: a variance head beside it, trained by the Gaussian negative log-likelihood."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from .base import Estimator
from .covariance import whitened
from .deeponet import mlp


def gaussian_nll(v_hat: torch.Tensor, P: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """-log N(v; v_hat, P) per epoch: (3 log 2 pi + log det P + e^T P^-1 e) / 2, e = v - v_hat (docs/design.md).

    Args:
        v_hat: the estimates (B, 3).
        P: their covariances (B, 3, 3), positive definite.
        v: the true velocities (B, 3).

    Returns:
        (B,), nats.
    """
    z, log_det = whitened(v - v_hat, P)
    return 0.5 * (3 * math.log(2 * math.pi) + log_det + (z**2).sum(-1))


class VarianceHead(Estimator):
    """v_hat of the network it wraps, with a diagonal covariance diag(exp(s)) from a head s = g(B_k, m_k): an MLP over
    the window's branch rows (eq. 15) and the current beam mask, so a missing beam can widen it.

    The head is trained with the network by the Gaussian NLL of the network's estimate detached from the graph
    (`trains_covariance`; training.module adds it to eq. 34): the mean gets exactly the gradient it gets without
    the head, so the point estimate is the network's, and the head learns the spread of its errors on the training
    trajectories. A constant bias s_0 = log(sigma_0^2) starts it at a typical LS variance.

    Args:
        network: the learned estimator.
        in_channels: D of the branch rows B_k (eq. 15).
        window: W, the epochs of the branch window.
        hidden: the head's hidden widths, SiLU after each.
        initial_std: sigma_0 (m/s), the head's variance at initialization.
    """

    inputs_own = frozenset({"branch", "mask"})
    reports_covariance = True
    trains_covariance = True

    def __init__(self, network: Estimator, in_channels: int, window: int, hidden: Sequence[int] = (64, 64),
                 initial_std: float = 0.05):
        super().__init__()
        self.network = network
        self.variants = network.variants
        self.name = f"{network.name} with variance head"
        self.inputs = network.inputs | self.inputs_own
        self.in_features = in_channels * window + 4
        self.head = mlp((self.in_features, *hidden, 3), nn.SiLU, last_activation=False)
        with torch.no_grad():
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.fill_(2 * math.log(initial_std))

    def why_not(self, variant: str) -> str:
        return self.network.why_not(variant)

    def tune(self, validation, training=()) -> dict:
        """The network's model-based parts choose theirs (e.g. a residual's filter)."""
        return self.network.tune(validation, training)

    @property
    def tuned_after_training(self) -> bool:
        return self.network.tuned_after_training

    @property
    def tunes_on_draws(self) -> bool:
        return self.network.tunes_on_draws

    def tune_trained(self, validation, training=()):
        return self.network.tune_trained(validation, training)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The network's v_hat (B, 3), m/s."""
        return self.network(batch)

    def log_variance(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """s = g(B_k, m_k) (B, 3): the log variances, (m/s)^2, of the body axes."""
        features = torch.cat([batch["branch"].flatten(1), batch["mask"][:, -1].to(batch["branch"].dtype)], dim=1)
        return self.head(features).clamp(-30.0, 10.0)  # exp stays a finite, positive variance

    def velocity_covariance(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The network's v_hat and diag(exp(s)) (B, 3, 3)."""
        return self(batch), torch.diag_embed(self.log_variance(batch).exp())
