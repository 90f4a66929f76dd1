"""DVL-DeepONet (Sahoo & Klein): branch CNN over the sensor window, trunk MLP over tau, product, head."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Estimator


def mlp(sizes: Sequence[int], activation: type[nn.Module], last_activation: bool) -> nn.Sequential:
    """A multilayer perceptron of Linear layers, an activation after each.

    Args:
        sizes: the widths, input first (e.g. (1, 64, 128, 128) for the trunk).
        activation: the activation's class (e.g. nn.Tanh), one instance after each layer.
        last_activation: whether the last layer gets one too.

    Returns:
        The layers as an nn.Sequential.
    """
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(n_in, n_out))
        if last_activation or i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class Branch(nn.Module):
    """Branch encoder B_theta_b: three Conv1d layers over time on B_k^T (D x W), flatten, Linear to p.

    The paper gives the channels (32, 64, 64) but not kernel or activation: kernel 3 with 'same'
    padding (so any W >= 1 works) and ReLU are this implementation's choice. The authors' released code
    (models/deeponet_authors.py) adds `batch_norm` after each convolution, `silu` (SiLU after each convolution
    and after the projection) and, in its DVL-only network, `pool` (the mean over time before the projection).

    Args:
        in_channels: D of the branch rows B_k (eq. 15): 10 with the IMU, 4 for DVL only.
        window: W, the epochs of a window (the projection's input is channels[-1] x W, or channels[-1] with
            `pool`).
        channels: the Conv1d layers' output channels.
        kernel_size: their kernel, along time ('same' padding).
        p: the width of z_b.
        batch_norm: a BatchNorm1d after each convolution.
        silu: SiLU instead of ReLU after each convolution, and SiLU after the projection.
        pool: the mean over time before the projection.
    """

    def __init__(self, in_channels: int, window: int, channels=(32, 64, 64), kernel_size: int = 3, p: int = 128,
                 batch_norm: bool = False, silu: bool = False, pool: bool = False):
        super().__init__()
        layers: list[nn.Module] = []
        for n_in, n_out in zip((in_channels, *channels[:-1]), channels, strict=True):
            layers.append(nn.Conv1d(n_in, n_out, kernel_size, padding="same"))
            layers += [nn.BatchNorm1d(n_out)] if batch_norm else []
            layers.append(nn.SiLU() if silu else nn.ReLU())
        if pool:
            layers.append(nn.AdaptiveAvgPool1d(1))
        self.conv = nn.Sequential(*layers)
        self.project = nn.Linear(channels[-1] * (1 if pool else window), p)  # phi_b: vec(h_b^(3)) -> z_b
        if silu:
            self.project = nn.Sequential(self.project, nn.SiLU())

    def forward(self, branch: torch.Tensor) -> torch.Tensor:
        """z_b (B, p) of the branch rows (B, W, D)."""
        return self.project(self.conv(branch.transpose(1, 2)).flatten(1))


class DeepONet(Estimator):
    """v_hat = H_theta_h(B_theta_b(B_k) * T_theta_t(tau_k)) (eq. 27), variants I, II and III.

    Trunk: MLP 1-64-128-128 with tanh (z_t in R^p, p = 128). Head (Table 2 "128-64-3"): p -> 128 -> 64
    with SiLU, then a linear layer to the three velocity components.

    Args:
        in_channels: D of the branch rows B_k (eq. 15): 10 with the IMU, 4 for DVL only.
        window: W, the epochs of a window.
        branch_channels: the branch's Conv1d channels.
        kernel_size: their kernel, along time.
        p: the width of z_b and z_t.
        trunk_hidden: the trunk's hidden widths (tanh after each layer, the last included).
        head_hidden: the head's hidden widths (SiLU after each).
    """

    name = "deeponet"
    inputs = frozenset({"branch", "tau"})

    def __init__(
        self,
        in_channels: int,
        window: int,
        branch_channels: Sequence[int] = (32, 64, 64),
        kernel_size: int = 3,
        p: int = 128,
        trunk_hidden: Sequence[int] = (64, 128),
        head_hidden: Sequence[int] = (128, 64),
    ):
        super().__init__()
        self.branch = Branch(in_channels, window, tuple(branch_channels), kernel_size, p)
        self.trunk = mlp((1, *trunk_hidden, p), nn.Tanh, last_activation=True)
        self.head = mlp((p, *head_hidden, 3), nn.SiLU, last_activation=False)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, of the branch rows and tau (eq. 27)."""
        z = self.branch(batch["branch"]) * self.trunk(batch["tau"])  # z_k = z_b (.) z_t
        return self.head(z)
