"""Extended loosely coupled (ELC) beam recovery: virtual beams for the missing ones, then LS (eq. 4)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..errors import ConfigError
from ..physics import beam_matrix, least_squares
from .base import Estimator

ASSUMPTIONS = ("zero_sway", "last_velocity")

#: Relative singular-value cutoff of the zero-sway solve. Well above float rounding (the mirror beam pairs
#: 1-4 and 2-3 have identical x-z rows up to 1 ulp) and far below any genuinely informative geometry.
ZERO_SWAY_RTOL = 1e-6


def zero_sway_velocity(y: torch.Tensor, mask: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """Minimum-norm LS velocity with v_y = 0 from the available beams: [v_x, v_z] = pinv(M H_xz) M y.

    Unique when the available beams span the x-z plane (two beams that are not mirror images across
    it, or three or more). With only the mirror pair 1-4 or 2-3, or a single beam, only c v_x + C v_z
    is observed and pinv returns the minimum-norm [v_x, v_z]; with no beam it returns 0.

    Args:
        y: the beams (B, 4), m/s (a missing beam's value is ignored).
        mask: their availability (B, 4), 1 measured, 0 missing.
        H: the beam matrix (4, 3) (eq. 1).

    Returns:
        [v_x, 0, v_z] (B, 3), m/s.
    """
    A = mask[..., None] * H[:, [0, 2]]  # M H_xz (B, 4, 2): a missing beam contributes a zero row
    v_xz = (torch.linalg.pinv(A, rtol=ZERO_SWAY_RTOL) @ (mask * y)[..., None]).squeeze(-1)
    return torch.stack([v_xz[:, 0], torch.zeros_like(v_xz[:, 0]), v_xz[:, 1]], dim=1)


class ELC(Estimator):
    """Extended loosely coupled approach (Cohen & Klein 2024, after Tal et al. 2017), variant III.

    At an epoch with missing beams each missing beam j is replaced by a virtual beam b_j . v_virt and
    LS (eq. 4) is solved on the completed four-beam vector; an epoch with all beams is plain LS. The
    virtual velocity follows the `assumption`:

    - ``zero_sway``: v_virt is the LS velocity with v_y = 0 fitted to the available beams
      (`zero_sway_velocity`). When two non-mirror beams are available it fits them exactly, so the
      virtual beams carry no sway and the output has v_y = 0; with three beams (one missing) the
      measured beams keep their sway information and v_y is generally not zero. With the mirror pairs
      1-4 / 2-3 the zero-sway problem is underdetermined and the minimum-norm solution puts most of
      the forward speed into v_z: this is where ELC fails badly.
    - ``last_velocity``: v_virt = v_hat_{k-1}, the ELC estimate of the previous epoch. Batches carry a
      window, so v_hat_{k-1} comes from running ELC sequentially over the window history
      (beams/mask[:, :-1]) from its first epoch. No estimate precedes the window's first epoch: when
      beams are missing there it falls back to ``zero_sway``. A larger ``data.window`` gives a longer
      history; the default window 2 already suffices when outages hit every second epoch (the epoch
      before an outage then has all four beams, so v_hat_{k-1} is the same plain LS a run over the
      whole trajectory would give). With ``data.window=1`` it is ``zero_sway`` at every outage.

    Any number of missing beams (0-4) is served; with all four missing, ``zero_sway`` returns 0 and
    ``last_velocity`` repeats v_hat_{k-1}.

    `clip` (off by default) bounds every output component: ``[lo, hi]`` with scalars, or with
    three-element lists for per-axis bounds (m/s). With ``last_velocity`` the clipped estimate is the
    one fed back. An earlier draft of the DVL-DeepONet paper clipped the model-based outputs to the
    ground-truth velocity range of the data (reporting RMSE above 200 m/s without it); that range comes
    from the targets, so it is an option here, never a default.

    Args:
        assumption: ``zero_sway`` or ``last_velocity``, the virtual velocity's.
        clip: None, or [lo, hi] bounds of every output component (m/s), scalars or three-element lists.
        beam_angle_deg: the beams' angle from the vertical (deg), for H.
        azimuths_deg: the beams' azimuths (deg).

    Raises:
        ConfigError: an unknown assumption, or a clip that is not [lo, hi] with lo <= hi.
    """

    variants = ("III",)
    name = "elc"

    def __init__(
        self,
        assumption: str = "zero_sway",
        clip: Sequence | None = None,
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
    ):
        super().__init__()
        if assumption not in ASSUMPTIONS:
            raise ConfigError(f"elc.assumption={assumption}: expected one of {', '.join(ASSUMPTIONS)}")
        self.assumption = assumption
        # last_velocity runs ELC over the window's beams for v_hat_{k-1}; zero_sway needs the current epoch alone
        self.inputs = frozenset({"mask", "y"} | ({"beams"} if assumption != "zero_sway" else set()))
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg), persistent=False)
        self.clip = None if clip is None else self._bounds(clip)

    @staticmethod
    def _bounds(clip: Sequence) -> tuple[torch.Tensor, torch.Tensor]:
        if len(clip) != 2:
            raise ConfigError(f"elc.clip={list(clip)}: expected null or [lo, hi] (scalars or 3-element lists)")
        lo, hi = (torch.as_tensor(b, dtype=torch.float64).expand(3).clone() for b in clip)
        if (lo > hi).any():
            raise ConfigError(f"elc.clip={list(clip)}: lower bound above upper bound")
        return lo, hi

    def why_not(self, variant: str) -> str:
        """ELC is a method for missing beams; with four beams it is LS."""
        return "ELC is a method for missing beams; with four beams it is identical to LS, use model=ls"

    def _complete(self, y: torch.Tensor, mask: torch.Tensor, v_prev: torch.Tensor | None) -> torch.Tensor:
        """Measured beams kept where m = 1, virtual beams b_j . v_virt where m = 0 (float64)."""
        H = self.beam_matrix.double()
        v_virt = zero_sway_velocity(y, mask, H) if v_prev is None else v_prev
        return mask * y + (1 - mask) * (v_virt @ H.T)

    def velocity(self, y: torch.Tensor, mask: torch.Tensor, v_prev: torch.Tensor | None) -> torch.Tensor:
        """One epoch (float64): complete the missing beams with virtual ones, then LS (eq. 4).

        Args:
            y: the beams (B, 4), m/s.
            mask: their availability (B, 4).
            v_prev: the virtual velocity v_hat_{k-1} (B, 3), m/s; None: the zero-sway velocity.

        Returns:
            v_hat (B, 3), m/s, clipped where `clip` is set.
        """
        v = least_squares(self._complete(y, mask, v_prev), self.beam_matrix.double())
        if self.clip is not None:
            v = torch.clamp(v, self.clip[0].to(v), self.clip[1].to(v))
        return v

    def previous_velocity(self, batch: dict[str, torch.Tensor]) -> torch.Tensor | None:
        """v_hat_{k-1} from ELC run sequentially over the window history (zero_sway at its first epoch).

        Args:
            batch: the batch (beams, mask (B, W, 4)).

        Returns:
            (B, 3) float64, m/s; None for zero_sway or W = 1.
        """
        if self.assumption == "zero_sway" or batch["beams"].shape[1] < 2:
            return None
        beams, mask = batch["beams"].double(), batch["mask"].double()
        v = None  # the window's first epoch has no predecessor: zero_sway there
        for t in range(beams.shape[1] - 1):
            v = self.velocity(beams[:, t], mask[:, t], v)
        return v

    def complete_beams(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The current beam vector with measured beams kept and virtual beams in the gaps.

        Args:
            batch: the batch (y, mask, and beams for last_velocity).

        Returns:
            (B, 4), m/s, in y's dtype.
        """
        y, m = batch["y"].double(), batch["mask"][:, -1].double()
        return self._complete(y, m, self.previous_velocity(batch)).to(batch["y"].dtype)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, of the current epoch's completed beams."""
        v = self.velocity(batch["y"].double(), batch["mask"][:, -1].double(), self.previous_velocity(batch))
        return v.to(batch["y"].dtype)
