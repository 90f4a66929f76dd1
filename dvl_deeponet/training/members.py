"""Seed ensembles trained as one model: the members' parameters stacked on a leading member dimension.

`members=K` trains seeds s .. s+K-1. Where the estimator allows it (`not_vectorizable` says why not) they are
one MemberStack: parameters stacked with torch.func.stack_module_state, every forward vmapped over the member
dimension (torch.func.functional_call + vmap). Adam/AdamW and their weight decay act elementwise and the loss is
the sum of the members' losses, so each member gets exactly the update it gets alone; each sees its own batch
order (seed_k, epoch) and keeps its own best validation epoch. Member k then is the run of seed s+k: the same
initialization, batches and updates, to float rounding (tests/test_members.py).
"""

from __future__ import annotations

from collections.abc import Callable

import lightning as L
import torch
from torch import nn
from torch.func import functional_call, stack_module_state, vmap

from .. import compat
from ..data.batch import Batch
from ..data.inputs import TensorBatches, checkpoint_inputs
from ..models.base import Estimator
from ..scoring.metrics import VRMSE
from .build import checkpoint_dir
from .checkpoints import AtomicCheckpointIO
from .epochs import BestScore, EpochSums
from .module import EpochSteps, VelocityModule

# Modules whose forward draws random numbers or mixes the samples of a batch: a member's result would then
# depend on what the other members draw, or on a batching rule vmap does not have (LSTM).
UNSTACKABLE = (nn.Dropout, compat.batch_norm_base(), nn.RNNBase)


def not_vectorizable(estimator: Estimator, module=None) -> str | None:
    """Why the members of `estimator` (trained by the VelocityModule `module`) cannot be stacked, or None."""
    if module is not None and (module.gradient_clip_norm or module.scheduler_factory is not None):
        return "module.gradient_clip_norm and module.lr_scheduler act on one model's gradients and loss"
    if estimator.own_loss:
        return f"{estimator.name} has its own training loss"
    for name, part in estimator.named_modules():
        if isinstance(part, UNSTACKABLE):
            return f"{estimator.name} has a {type(part).__name__} ({name})"
    return None


class MemberBatches:
    """The members' mini-batches of one epoch, stacked (K, B, ...): member k in its own order (seed_k, epoch).

    The samples (and resampled training noise) are the data module's, the same for every member."""

    def __init__(self, loaders: list[TensorBatches], epoch: Callable[[], int]):
        self.loaders = loaders
        self.epoch = epoch  # the trainer's epoch

    def __len__(self) -> int:
        return len(self.loaders[0])

    def __iter__(self):
        first = self.loaders[0]
        epoch = self.epoch()
        samples = first.make(epoch)
        orders = torch.stack([loader.order(epoch) for loader in self.loaders])
        for i in range(0, first.size, first.batch_size):
            rows = orders[:, i : i + first.batch_size]
            yield {k: v[rows] for k, v in samples.items()}


class MemberStack(EpochSteps):
    """K VelocityModules of one estimator trained as one: loss sum_k (lambda_vel L_vel + lambda_LS L_LS)_k (eq. 34
    per member), validation VRMSE and best epoch per member, each member's epoch history for its MLflow run."""

    def __init__(self, members: list[VelocityModule]):
        super().__init__()
        first = members[0]
        # A list, not a registered submodule: its estimator's structure for functional_call, its loss (eq. 34)
        self.template = [first]
        params, buffers = stack_module_state([m.estimator for m in members])
        shared = first.estimator.fitted_state()  # tuned once for all members: functional_call takes the template's
        buffers = {name: value for name, value in buffers.items() if name not in shared}
        self.names, self.buffer_names = list(params), list(buffers)
        self.stacked = nn.ParameterList(nn.Parameter(p.detach()) for p in params.values())
        for i, value in enumerate(buffers.values()):
            self.register_buffer(f"buffer{i}", value)
        for i, p in enumerate(params.values()):  # the best epoch's weights of every member
            self.register_buffer(f"best{i}", p.detach().clone())
        self.optimizer_factory = first.optimizer_factory
        size = len(members)
        self.val_best = BestScore((size,))
        self.register_buffer("best_epoch", torch.zeros(size, dtype=torch.long))
        self.val_vrmse = nn.ModuleList(VRMSE() for _ in members)
        self.sums = {"train": EpochSums(), "val": EpochSums()}  # their means per member (K,), as VelocityModule's
        self.history: list[list[dict[str, float]]] = [[] for _ in members]  # per member: a dict per epoch, in order

    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
        params = dict(zip(self.names, self.stacked, strict=True))
        buffers = {name: getattr(self, f"buffer{i}") for i, name in enumerate(self.buffer_names)}
        return params, buffers

    def member_losses(self, params, buffers, batch: Batch) -> dict[str, torch.Tensor]:
        """One member's loss terms (eq. 34, VelocityModule.losses) and its velocities."""
        template = self.template[0]
        v_hat = functional_call(template.estimator, (params, buffers), (batch,))
        return template.losses(batch, v_hat) | {"v_hat": v_hat}

    def losses(self, batch: Batch, shared: bool) -> dict[str, torch.Tensor]:
        """Every member's terms (K,) and velocities (K, B, 3); `shared`: one batch for all (validation)."""
        return vmap(self.member_losses, in_dims=(0, 0, None if shared else 0))(*self.state(), batch)

    def accumulate(self, prefix: str, terms: dict[str, torch.Tensor], n: int) -> None:
        """The members' loss terms (K,) of a batch of `n` samples into `prefix`'s epoch sums."""
        self.sums[prefix].add({name: value for name, value in terms.items() if name != "v_hat"}, n)

    def epoch_means(self, prefix: str) -> dict[str, torch.Tensor]:
        """The epoch's means of `prefix`'s terms, per member (K,), keyed `prefix/term`; its sums start over."""
        return {f"{prefix}/{name}": mean for name, mean in self.sums[prefix].means().items()}

    def step_loss(self, batch: Batch) -> torch.Tensor:
        terms = self.losses(batch, shared=False)
        self.accumulate("train", terms, batch["v"].shape[1])
        return terms["loss"].sum()  # each member's parameters receive the gradient of its own loss alone

    def on_train_epoch_end(self) -> None:
        means = self.epoch_means("train")
        for k, history in enumerate(self.history):
            history[-1].update({name: float(value[k]) for name, value in means.items()})

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        terms = self.losses(batch, shared=True)
        self.accumulate("val", terms, len(batch["v"]))
        for metric, v_hat in zip(self.val_vrmse, terms["v_hat"], strict=True):
            metric.update(v_hat, batch["v"])

    def on_validation_epoch_end(self) -> None:
        vrmse = torch.stack([metric.compute().float() for metric in self.val_vrmse])
        for metric in self.val_vrmse:
            metric.reset()
        better = self.val_best.keep(vrmse, self.current_epoch, self.best_epoch)
        for i, p in enumerate(self.stacked):
            best = getattr(self, f"best{i}")
            best[better] = p.detach()[better]
        means = self.epoch_means("val")
        for k, history in enumerate(self.history):
            history.append({"val/vrmse": float(vrmse[k]), "val/vrmse_best": float(self.val_best.min_value[k]),
                            "val/best_epoch": float(self.best_epoch[k])}
                           | {name: float(value[k]) for name, value in means.items()})

    def unstack(self, k: int, module: VelocityModule) -> VelocityModule:
        """Member k's best epoch into `module` (built for its seed): weights, kept score and epoch."""
        state = module.estimator.state_dict()  # its buffers are its own: nothing trains them
        state |= {name: getattr(self, f"best{i}")[k] for i, name in enumerate(self.names)}
        module.estimator.load_state_dict(state)
        module.best_epoch.fill_(int(self.best_epoch[k]))
        module.val_vrmse_best.min_value.fill_(self.val_best.min_value[k])
        return module

    def configure_optimizers(self):
        return (self.optimizer_factory or torch.optim.AdamW)(self.parameters())


def save_member_checkpoint(cfg, module: VelocityModule, datamodule) -> str:
    """Member `cfg.seed`'s best epoch as the Lightning checkpoint a run of that seed alone keeps and tests
    (weights, kept score and epoch, the data module's input state); trainer.test and predict load it alone."""
    path = checkpoint_dir(cfg) / f"best-epoch={int(module.best_epoch)}-seed={cfg.seed}.ckpt"
    # Lightning's keys for a checkpoint it reads back, written by the runs' own writer (whole or not at all)
    AtomicCheckpointIO().save_checkpoint({"epoch": int(module.best_epoch), "global_step": 0,
                                          "pytorch-lightning_version": L.__version__,
                                          "state_dict": module.state_dict()} | checkpoint_inputs(datamodule), path)
    return str(path)
