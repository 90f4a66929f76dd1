"""An epoch's bookkeeping, one implementation for a run alone (module.VelocityModule) and K seeds trained as one
(members.MemberStack): a value per term, or a value per member (K,)."""

from __future__ import annotations

import torch
from torch import nn


class EpochSums:
    """Epoch means of per-batch terms as sample-weighted sums: mean_t = sum_b n_b t_b / sum_b n_b.

    A self.log (or a Metric update) per step and term costs more than the step itself; one sum per term does not."""

    def __init__(self):
        self.totals: dict[str, torch.Tensor] = {}
        self.n = 0  # the samples summed so far (a batch's samples, the same for every member)

    def add(self, terms: dict[str, torch.Tensor], n: int) -> None:
        """Add one batch of `n` samples: each term (its batch mean, scalar or (K,)) weighted by n."""
        for name, value in terms.items():
            self.totals[name] = self.totals.get(name, 0.0) + value.detach() * n
        self.n += n

    def means(self) -> dict[str, torch.Tensor]:
        """The epoch means, in the order the terms came; the sums start over."""
        means = {name: total / self.n for name, total in self.totals.items()}
        self.totals, self.n = {}, 0
        return means


class BestScore(nn.Module):
    """The lowest validation score so far, float32 (as Lightning keeps a module's metrics: val/vrmse to 1e-7).

    Its one state is `min_value`, the key of torchmetrics' MinMetric that held it before: old checkpoints load."""

    def __init__(self, size: tuple[int, ...] = ()):
        super().__init__()
        self.register_buffer("min_value", torch.full(size, float("inf")))

    def keep(self, score: torch.Tensor, epoch: int, best_epoch: torch.Tensor) -> torch.Tensor:
        """Where `score` is strictly lower than the best so far (ModelCheckpoint(mode=min) keeps a checkpoint so),
        keep it and `epoch` (into `best_epoch`); which values improved. `score` is compared in its own dtype."""
        better = score < self.min_value
        self.min_value.copy_(torch.where(better, score.to(self.min_value.dtype), self.min_value))
        best_epoch.copy_(torch.where(better, epoch, best_epoch))
        return better
