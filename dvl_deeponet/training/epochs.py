"""An epoch's bookkeeping, one implementation for a run alone (module.VelocityModule) and K seeds trained as one
(members.MemberStack): a value per term, or a value per member (K,)."""

from __future__ import annotations

import torch
from torch import nn


class EpochSums:
    """Epoch means of per-batch terms as sample-weighted sums: mean_t = sum_b n_b t_b / sum_b n_b.

    A self.log (or a Metric update) per step and term costs more than the step itself; one sum per term does not.
    """

    def __init__(self):
        self.totals: dict[str, torch.Tensor] = {}
        self.n = 0  # the samples summed so far (a batch's samples, the same for every member)

    def add(self, terms: dict[str, torch.Tensor], n: int) -> None:
        """Add one batch's terms, each weighted by its samples.

        Args:
            terms: {name: the batch mean}, a scalar or (K,) per member.
            n: the batch's samples.
        """
        for name, value in terms.items():
            self.totals[name] = self.totals.get(name, 0.0) + value.detach() * n
        self.n += n

    def means(self) -> dict[str, torch.Tensor]:
        """The epoch means, in the order the terms came; the sums start over.

        Returns:
            {name: mean}, a scalar or (K,).
        """
        means = {name: total / self.n for name, total in self.totals.items()}
        self.totals, self.n = {}, 0
        return means


class BestScore(nn.Module):
    """The lowest validation score so far, float32 (as Lightning keeps a module's metrics: val/vrmse to 1e-7).

    Its one state is `min_value`, the key torchmetrics' MinMetric keeps it under, so that a checkpoint holding a
    MinMetric's state loads.

    Args:
        size: the shape of the score: () for one run, (K,) for K members.
    """

    def __init__(self, size: tuple[int, ...] = ()):
        super().__init__()
        self.register_buffer("min_value", torch.full(size, float("inf")))

    def keep(self, score: torch.Tensor, epoch: int, best_epoch: torch.Tensor) -> torch.Tensor:
        """Keep `score` and `epoch` where the score is strictly lower than the best so far.

        Strictly lower, as ModelCheckpoint(mode=min) keeps a checkpoint; `score` is compared in its own dtype.

        Args:
            score: this epoch's score, shaped as `min_value`.
            epoch: the epoch.
            best_epoch: each score's best epoch so far, updated in place.

        Returns:
            Where the score improved (bool, shaped as `min_value`).
        """
        better = score < self.min_value
        self.min_value.copy_(torch.where(better, score.to(self.min_value.dtype), self.min_value))
        best_epoch.copy_(torch.where(better, epoch, best_epoch))
        return better
