"""Vanilla-CNN baseline (Tables 4-5): DVL-DeepONet's branch CNN and head, without the trunk."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import Estimator
from .deeponet import Branch, mlp


class VanillaCNN(Estimator):
    """v_hat = head(branch(B_k)): the same branch and head as DeepONet, no trunk and (in its config) no L_LS.

    It isolates what the operator structure (the tau trunk and the product) and the LS constraint add;
    the head keeps DeepONet's 128-64-3 SiLU layers so that the two differ only in those.
    Serves the IMU + DVL (I) and DVL-only (II) scenarios, as in the paper, unless `variants` says more.

    Args:
        in_channels: D of the branch rows B_k (eq. 15): 10 with the IMU, 4 for DVL only.
        window: W, the epochs of a window.
        branch_channels: the branch's Conv1d channels.
        kernel_size: their kernel, along time.
        p: the width of the branch's output z_b.
        head_hidden: the head's hidden widths, SiLU after each.
        variants: the scenarios it serves (a residual on the Kalman filter serves III too).
    """

    name = "cnn"
    inputs = frozenset({"branch"})

    def __init__(
        self,
        in_channels: int,
        window: int,
        branch_channels: Sequence[int] = (32, 64, 64),
        kernel_size: int = 3,
        p: int = 128,
        head_hidden: Sequence[int] = (128, 64),
        variants: Sequence[str] = ("I", "II"),
    ):
        super().__init__()
        self.variants = tuple(variants)  # the paper's rows; a residual on the Kalman filter serves III too
        self.branch = Branch(in_channels, window, tuple(branch_channels), kernel_size, p)
        self.head = mlp((p, *head_hidden, 3), nn.SiLU, last_activation=False)

    def why_not(self, variant: str) -> str:
        """The paper compares it in the full-beam scenarios only; `variants` widens it."""
        return "the paper compares it in the full-beam scenarios only; estimator.variants widens it"

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat = head(branch(B_k)) (B, 3), m/s."""
        return self.head(self.branch(batch["branch"]))
