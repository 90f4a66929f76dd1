"""MissBeamNet (Yona & Klein 2024): an LSTM regresses the missing beams, LS (eq. 4) gives the velocity."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..physics import beam_matrix, least_squares
from .base import Estimator


def missing_beam_loss(beams_hat: torch.Tensor, y_full: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared beam error over the missing beams only (m = 0); zero when none is missing.

    Args:
        beams_hat: the regressed beams (B, 4), m/s.
        y_full: the noisy beams before masking (B, 4), m/s.
        mask: the current epoch's availability (B, 4).

    Returns:
        The loss, (m/s)^2.
    """
    missing = 1 - mask
    return (missing * (beams_hat - y_full) ** 2).sum() / missing.sum().clamp(min=1)


class MissBeamNet(Estimator):
    """Beam recovery for variant III as the DVL-DeepONet paper describes MissBeamNet (Yona & Klein 2024).

    An LSTM runs over the W-epoch window ending at the current epoch k; each step sees the measured
    beams (0 where missing) and their mask, 4 + 4 = 8 features. As in the authors' LSTM variant
    (github.com/ansfl/MissBeamNet, Missbeam_lstm.py) its outputs at all steps are flattened, dropped out
    (0.25) and mapped to a 7-unit LeakyReLU bottleneck, which is concatenated with the current beams
    (and, since here the missing set changes from epoch to epoch, the current mask) before a linear
    layer regresses the four current beams. The measured beams are kept, the regressed ones fill the
    gaps (m = 0), and LS turns the completed vector into velocity; with all four beams measured the
    output is exactly LS. Defaults follow that code: hidden 500, one layer, window 6 (set by
    conf/model/missbeamnet.yaml). The authors trained each model for one fixed set of missing beams
    with Adam at 1e-4; here one model serves every outage pattern (the mask is an input) and the
    project's protocol applies (100 epochs, batch 128, Adam 1e-3).

    Trained on beams, not velocities (`loss`): the MSE between the regressed beams and the noisy
    beams before masking (`y_full`) on the missing beams only. Those are the only regressed values
    that reach the velocity, and they are what the MissBeamNet paper regresses; a loss on the
    measured beams too would train a denoiser whose output is always discarded.

    Inputs are divided by the fixed `beam_scale` (m/s), outputs multiplied by it; no statistic is
    computed from data.

    Not vectorized (`members=K`, members.py): its dropout draws come from each seed's own (seed, epoch) stream,
    its loss is its own and vmap has no LSTM batching rule, so its seeds train one after another.

    Args:
        window: W, the epochs the LSTM runs over.
        hidden_size: the LSTM's hidden width.
        num_layers: its layers.
        bottleneck: the LeakyReLU bottleneck's width.
        dropout: the dropout's p on the flattened LSTM outputs.
        beam_scale: the fixed scale (m/s) inputs are divided by and outputs multiplied by.
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).
    """

    variants = ("III",)
    name = "missbeamnet"
    inputs = frozenset({"beams", "mask", "y"})  # its loss also reads the target y_full

    def __init__(
        self,
        window: int,
        hidden_size: int = 500,
        num_layers: int = 1,
        bottleneck: int = 7,
        dropout: float = 0.25,
        beam_scale: float = 1.0,
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
    ):
        super().__init__()
        self.beam_scale = float(beam_scale)
        self.lstm = nn.LSTM(input_size=8, hidden_size=hidden_size, num_layers=num_layers, batch_first=True)
        self.dropout = nn.Dropout(dropout)
        self.bottleneck = nn.Sequential(nn.Linear(hidden_size * window, bottleneck), nn.LeakyReLU())
        self.regress = nn.Linear(bottleneck + 8, 4)
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg).float(), persistent=False)

    def why_not(self, variant: str) -> str:
        """It regresses missing beams; with all four beams it is LS."""
        return "it regresses missing beams; with all four beams it is identical to LS, use model=ls"

    def regress_beams(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The regressed current beams, at every beam (only the missing ones are used).

        Args:
            batch: the batch (beams, mask (B, W, 4), y).

        Returns:
            (B, 4), m/s.
        """
        history = torch.cat([batch["beams"] / self.beam_scale, batch["mask"]], dim=-1)  # (B, W, 8)
        out, _ = self.lstm(history)
        z = self.bottleneck(self.dropout(out.flatten(1)))
        current = torch.cat([batch["y"] / self.beam_scale, batch["mask"][:, -1]], dim=-1)
        return self.regress(torch.cat([z, current], dim=-1)) * self.beam_scale

    def complete_beams(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The current beams: measured where m = 1, regressed where m = 0.

        Args:
            batch: the batch.

        Returns:
            (B, 4), m/s.
        """
        return torch.where(batch["mask"][:, -1] > 0, batch["y"], self.regress_beams(batch))

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s: LS (eq. 4) of the completed beams."""
        return least_squares(self.complete_beams(batch), self.beam_matrix)

    def loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Its own loss: the missing beams' MSE against y_full (`missing_beam_loss`).

        Args:
            batch: the training batch (with y_full).

        Returns:
            {"loss": it, "loss_beams": it}.
        """
        loss_beams = missing_beam_loss(self.regress_beams(batch), batch["y_full"], batch["mask"][:, -1])
        return {"loss": loss_beams, "loss_beams": loss_beams}
