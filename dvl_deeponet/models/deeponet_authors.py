"""DVL-DeepONet as the authors' released notebooks build it (ansfl/DVL-DeepONet; protocol=authors).

Each of its differences from models/deeponet.py is a switch of its own, so an ablation turns them off one at a time;
with all of them off it is that network exactly (`batch_norm`, `silu`, `pool`, `head_norm`, `pattern_branches`,
`corrupt_p`, `normalized_target`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from itertools import combinations

import torch
from torch import nn

from ..physics import beam_matrix
from .base import Estimator
from .deeponet import Branch, mlp

# The missing-beam patterns of one branch each: none, each single beam, each pair (the notebooks' eleven modes).
PATTERNS = ((), *((i,) for i in range(4)), *combinations(range(4), 2))


def pattern_table() -> torch.Tensor:
    """The index in PATTERNS of each missing-beam bit code.

    Returns:
        (16,) long: entry sum_i 2^i [beam i missing] holds its pattern's index; -1: three or four missing.
    """
    table = torch.full((16,), -1, dtype=torch.long)
    for index, missing in enumerate(PATTERNS):
        table[sum(1 << i for i in missing)] = index
    return table


def head(p: int, hidden: Sequence[int], head_norm: bool, dropout: float) -> nn.Sequential:
    """H_theta_h: p -> hidden -> 3 with SiLU.

    Args:
        p: the width of z_k.
        hidden: the hidden widths.
        head_norm: LayerNorm first, and dropout after the first layer.
        dropout: the dropout's p (with `head_norm`).

    Returns:
        The head's layers.
    """
    layers = mlp((p, *hidden, 3), nn.SiLU, last_activation=False)
    if not head_norm:
        return layers
    return nn.Sequential(nn.LayerNorm(p), *layers[:2], nn.Dropout(dropout), *layers[2:])


class AuthorsDeepONet(Estimator):
    """v_hat = H(B_j(B_k) * T(tau_k)) (eq. 27) with the released code's choices, each a switch:

    - `batch_norm`, `silu`, `pool`: the branch's layers (models/deeponet.Branch; `pool` in the DVL-only network);
    - `head_norm`: LayerNorm before the head and `dropout` after its first layer;
    - `pattern_branches`: one branch per missing-beam pattern (PATTERNS), a window routed by its current epoch's
      mask, its missing beams 0 in normalized space (the training mean) in every epoch of the window;
    - `corrupt_p`: in training, a window has 1 or 2 of its beams removed with this probability (pattern drawn
      uniformly among the ten), redrawn each time it is seen (with one branch: its missing beams at 0 too);
    - `normalized_target`: the head outputs the velocity standardized with the training targets' mean and std
      (fitted state, `tune`), and its own loss is MSE in that space + lambda_ls MSE(H v_hat - y) (the notebooks').

    Args:
        in_channels: D of the branch rows B_k (eq. 15): 10 with the IMU, 4 for DVL only.
        window: W, the epochs of a window.
        branch_channels: each branch's Conv1d channels.
        kernel_size: their kernel, along time.
        p: the width of z_b and z_t.
        trunk_hidden: the trunk's hidden widths (tanh).
        head_hidden: the head's hidden widths (SiLU).
        batch_norm: a BatchNorm1d after each convolution.
        silu: SiLU in the branch (after each convolution and the projection).
        pool: the mean over time before the branch's projection.
        head_norm: LayerNorm before the head and dropout after its first layer.
        dropout: that dropout's p.
        pattern_branches: one branch per missing-beam pattern.
        corrupt_p: the probability that a training window loses 1 or 2 beams.
        normalized_target: the head outputs the standardized velocity, trained by the notebooks' loss.
        lambda_ls: the weight of MSE(H v_hat - y) in that loss.
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).
    """

    name = "deeponet_authors"

    def __init__(
        self,
        in_channels: int,
        window: int,
        branch_channels: Sequence[int] = (32, 64, 64),
        kernel_size: int = 3,
        p: int = 128,
        trunk_hidden: Sequence[int] = (64, 128),
        head_hidden: Sequence[int] = (128, 64),
        batch_norm: bool = True,
        silu: bool = True,
        pool: bool = False,
        head_norm: bool = True,
        dropout: float = 0.1,
        pattern_branches: bool = False,
        corrupt_p: float = 0.0,
        normalized_target: bool = True,
        lambda_ls: float = 0.1,
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
    ):
        super().__init__()
        self.masked = bool(pattern_branches or corrupt_p)  # reads the mask: missing beams at the training mean
        self.inputs = frozenset({"branch", "tau", *(["mask"] if self.masked else [])})
        self.branches = nn.ModuleList(
            Branch(in_channels, window, tuple(branch_channels), kernel_size, p, batch_norm, silu, pool)
            for _ in (PATTERNS if pattern_branches else PATTERNS[:1]))
        self.trunk = mlp((1, *trunk_hidden, p), nn.Tanh, last_activation=True)
        self.head = head(p, head_hidden, head_norm, dropout)
        self.p = p
        self.corrupt_p = float(corrupt_p)
        self.normalized_target = bool(normalized_target)
        self.lambda_ls = float(lambda_ls)
        self.register_buffer("patterns", pattern_table(), persistent=False)
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg).float(), persistent=False)
        self.register_fitted("velocity_mean", torch.zeros(3))
        self.register_fitted("velocity_std", torch.ones(3))

    def tune(self, validation, training: Iterable = ()) -> dict:
        """normalized_target: the training targets' per-axis mean and std (fitted state; nothing is chosen).

        Args:
            validation: unused.
            training: the training batches, their targets v; none: the statistics stay as they are (mean 0,
                std 1).

        Returns:
            {}: nothing chosen.
        """
        v = [batch["v"] for batch in training]
        if self.normalized_target and v:  # no training batches: the statistics stay as they are (mean 0, std 1)
            v = torch.cat(v).double()
            self.velocity_mean.copy_(v.mean(0))
            self.velocity_std.copy_(v.std(0, correction=0))  # the population std, as the notebooks
        return {}

    def route(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """The branch input with missing beams at 0 (normalized), and each window's branch.

        In training with `corrupt_p`, the windows' beams are removed first (`corruption`).

        Args:
            batch: the batch (branch, mask).

        Returns:
            (the branch rows (B, W, D), each window's branch index (B,) by its current epoch's pattern; -1: three
            or four beams missing).

        Raises:
            ValueError: with one branch per pattern, a window whose current epoch has fewer than two beams.
        """
        x, mask = batch["branch"], batch["mask"] > 0
        if self.training and self.corrupt_p:
            mask = mask & self.corruption(len(x), x.device)[:, None, :]
        x = torch.cat([torch.where(mask, x[..., :4], torch.zeros_like(x[..., :4])), x[..., 4:]], dim=-1)
        code = ((~mask[:, -1]).long() << torch.arange(4, device=x.device)).sum(-1)
        index = self.patterns[code]
        if len(self.branches) > 1 and (index < 0).any():
            raise ValueError("a window's current epoch has fewer than two beams: no branch serves it")
        return x, index

    def corruption(self, n: int, device) -> torch.Tensor:
        """The beams each window keeps: with probability corrupt_p it loses one of the ten patterns' beams.

        Args:
            n: the windows.
            device: the tensors' device.

        Returns:
            (n, 4) bool, False for a removed beam; the pattern drawn uniformly among the ten.
        """
        keep = torch.ones(n, 4, dtype=torch.bool, device=device)
        hit = torch.rand(n, device=device) < self.corrupt_p
        drawn = torch.randint(1, len(PATTERNS), (n,), device=device)
        for index, missing in enumerate(PATTERNS[1:], start=1):
            rows = hit & (drawn == index)
            keep[rows.nonzero()[:, :1], list(missing)] = False
        return keep

    def branch(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """z_b of each window, from its pattern's branch.

        Args:
            batch: the batch (branch, and mask where the estimator reads it).

        Returns:
            (B, p).
        """
        if not self.masked:
            return self.branches[0](batch["branch"])
        x, index = self.route(batch)
        if len(self.branches) == 1:
            return self.branches[0](x)
        z = x.new_zeros(len(x), self.p)
        for j, branch in enumerate(self.branches):
            rows = (index == j).nonzero()[:, 0]
            if len(rows):
                z[rows] = branch(x[rows])
        return z

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s (eq. 27), taken back from the standardized space with `normalized_target`."""
        out = self.head(self.branch(batch) * self.trunk(batch["tau"]))  # z_k = z_b (.) z_t
        if not self.normalized_target:
            return out
        return out * self.velocity_std.float() + self.velocity_mean.float()

    def loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | None:
        """The notebooks' loss with `normalized_target`, else None (the module's eq. 34).

        Args:
            batch: the training batch (with v and the last epoch's y and mask).

        Returns:
            loss_vel_standardized (the MSE of the standardized velocity), loss_beams (MSE(H v_hat - y) over the
            measured beams) and loss = the first + lambda_ls the second; None without `normalized_target`.
        """
        if not self.normalized_target:
            return None
        v_hat = self(batch)
        std = self.velocity_std.float()
        mask = batch["mask"][:, -1]
        terms = {"loss_vel_standardized": (((v_hat - batch["v"]) / std) ** 2).mean(),
                 "loss_beams": (mask * (v_hat @ self.beam_matrix.T - batch["y"]) ** 2).sum() / mask.sum().clamp(min=1)}
        terms["loss"] = terms["loss_vel_standardized"] + self.lambda_ls * terms["loss_beams"]
        return terms
