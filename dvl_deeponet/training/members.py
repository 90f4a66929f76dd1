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
from ..scoring.batched import VRMSE
from .build import checkpoint_dir
from .checkpoints import AtomicCheckpointIO
from .epochs import BestScore, EpochSums
from .module import EpochSteps, VelocityModule

# Modules whose forward draws random numbers or mixes the samples of a batch: a member's result would then
# depend on what the other members draw, or on a batching rule vmap does not have (LSTM).
UNSTACKABLE = (nn.Dropout, compat.batch_norm_base(), nn.RNNBase)


def not_vectorizable(estimator: Estimator, module=None) -> str | None:
    """Why the members of `estimator` cannot be stacked into one vectorized model.

    Args:
        estimator: the estimator the members share.
        module: the VelocityModule that trains it; None: only the estimator is judged.

    Returns:
        The reason (gradient clipping or a scheduler, an own loss, or a module in UNSTACKABLE); None: they can.
    """
    if module is not None and (module.gradient_clip_norm or module.scheduler_factory is not None):
        return "module.gradient_clip_norm and module.lr_scheduler act on one model's gradients and loss"
    if estimator.own_loss:
        return f"{estimator.name} has its own training loss"
    if estimator.trains_covariance:
        return f"{estimator.name} trains a covariance by the Gaussian NLL beside eq. 34"
    for name, part in estimator.named_modules():
        if isinstance(part, UNSTACKABLE):
            return f"{estimator.name} has a {type(part).__name__} ({name})"
    return None


class MemberBatches:
    """The members' mini-batches of one epoch, stacked (K, B, ...): member k in its own order (seed_k, epoch).

    The samples (and resampled training noise) are the data module's, the same for every member.

    Args:
        loaders: one TensorBatches per member, each ordering the same samples by its own seed.
        epoch: gives the trainer's current epoch.
    """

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
    """K VelocityModules of one estimator trained as one.

    Loss sum_k (lambda_vel L_vel + lambda_LS L_LS)_k (eq. 34 per member), validation VRMSE and best epoch per
    member, each member's epoch history for its MLflow run.

    Args:
        members: one VelocityModule per seed, each built for its seed (their estimators' fitted state is the
            first's, tuned once for all).
    """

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
        """The stacked parameters and buffers by the estimator's state_dict names, for functional_call."""
        params = dict(zip(self.names, self.stacked, strict=True))
        buffers = {name: getattr(self, f"buffer{i}") for i, name in enumerate(self.buffer_names)}
        return params, buffers

    def member_losses(self, params, buffers, batch: Batch) -> dict[str, torch.Tensor]:
        """One member's loss terms (eq. 34, VelocityModule.losses) and its velocities.

        Args:
            params: the member's parameters by name.
            buffers: its buffers by name.
            batch: its batch.

        Returns:
            Its loss terms and "v_hat" (B, 3).
        """
        template = self.template[0]
        v_hat = functional_call(template.estimator, (params, buffers), (batch,))
        return template.losses(batch, v_hat) | {"v_hat": v_hat}

    def losses(self, batch: Batch, shared: bool) -> dict[str, torch.Tensor]:
        """Every member's loss terms and velocities, vmapped.

        Args:
            batch: the members' batches stacked (K, B, ...), or one batch for all.
            shared: whether `batch` is one batch for all (validation).

        Returns:
            The terms (K,) and "v_hat" (K, B, 3).
        """
        return vmap(self.member_losses, in_dims=(0, 0, None if shared else 0))(*self.state(), batch)

    def accumulate(self, prefix: str, terms: dict[str, torch.Tensor], n: int) -> None:
        """Add the members' loss terms of a batch into `prefix`'s epoch sums.

        Args:
            prefix: "train" or "val".
            terms: the members' terms (K,) ("v_hat" is left out).
            n: the batch's samples.
        """
        self.sums[prefix].add({name: value for name, value in terms.items() if name != "v_hat"}, n)

    def epoch_means(self, prefix: str) -> dict[str, torch.Tensor]:
        """The epoch's means of `prefix`'s terms, per member; its sums start over.

        Args:
            prefix: "train" or "val".

        Returns:
            {prefix/term: (K,)}.
        """
        return {f"{prefix}/{name}": mean for name, mean in self.sums[prefix].means().items()}

    def step_loss(self, batch: Batch) -> torch.Tensor:
        """The sum of the members' losses: each member's parameters receive the gradient of its own loss alone."""
        terms = self.losses(batch, shared=False)
        self.accumulate("train", terms, batch["v"].shape[1])
        return terms["loss"].sum()  # each member's parameters receive the gradient of its own loss alone

    def on_train_epoch_end(self) -> None:
        """Add the epoch's training means to each member's history."""
        means = self.epoch_means("train")
        for k, history in enumerate(self.history):
            history[-1].update({name: float(value[k]) for name, value in means.items()})

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        """Every member's validation terms and VRMSE on the one batch."""
        terms = self.losses(batch, shared=True)
        self.accumulate("val", terms, len(batch["v"]))
        for metric, v_hat in zip(self.val_vrmse, terms["v_hat"], strict=True):
            metric.update(v_hat, batch["v"])

    def on_validation_epoch_end(self) -> None:
        """Keep each member's best epoch and weights, and its validation metrics in its history."""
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
        """Member k's best epoch into `module`: weights, kept score and epoch.

        Args:
            k: the member's index.
            module: a VelocityModule built for its seed.

        Returns:
            `module`, loaded.
        """
        state = module.estimator.state_dict()  # its buffers are its own: nothing trains them
        state |= {name: getattr(self, f"best{i}")[k] for i, name in enumerate(self.names)}
        module.estimator.load_state_dict(state)
        module.best_epoch.fill_(int(self.best_epoch[k]))
        module.val_vrmse_best.min_value.fill_(self.val_best.min_value[k])
        return module

    def configure_optimizers(self):
        """One optimizer over the stacked parameters (the members' factory; AdamW by default)."""
        return (self.optimizer_factory or torch.optim.AdamW)(self.parameters())


def save_member_checkpoint(cfg, module: VelocityModule, datamodule) -> str:
    """Write member `cfg.seed`'s best epoch as the Lightning checkpoint a run of that seed alone keeps and tests.

    trainer.test and predict load it alone.

    Args:
        cfg: the member's config (its seed).
        module: its VelocityModule, its best epoch loaded (`MemberStack.unstack`).
        datamodule: the data module, whose input state the checkpoint holds.

    Returns:
        The checkpoint's path: weights, kept score and epoch, the data module's input state.
    """
    path = checkpoint_dir(cfg) / f"best-epoch={int(module.best_epoch)}-seed={cfg.seed}.ckpt"
    # Lightning's keys for a checkpoint it reads back, written by the runs' own writer (whole or not at all)
    AtomicCheckpointIO().save_checkpoint({"epoch": int(module.best_epoch), "global_step": 0,
                                          "pytorch-lightning_version": L.__version__,
                                          "state_dict": module.state_dict()} | checkpoint_inputs(datamodule), path)
    return str(path)
