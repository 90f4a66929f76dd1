"""VelocityModule: the one LightningModule that trains and selects every trained estimator (scoring.testing tests
it, as it tests an estimator that is not trained)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import lightning as L
import torch

from ..data.inputs import checkpoint_inputs
from ..models.base import Estimator
from ..models.variance import gaussian_nll
from ..physics import beam_matrix
from ..scoring.batched import VRMSE
from .epochs import BestScore, EpochSums


def physics_loss(v_hat: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """L_LS = mean_k sum_i m_ik ((H v_hat_k)_i - y_ik)^2 (eq. 41; eq. 33 when every beam is available)."""
    return (mask * (v_hat @ H.T - y) ** 2).sum(dim=1).mean()


def velocity_loss(v_hat: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """L_vel = mean_k ||v_hat_k - v_k||^2 (eq. 30; eq. 40 under partial beams)."""
    return ((v_hat - v) ** 2).sum(dim=1).mean()


def displacement_loss(v_hat: torch.Tensor, v: torch.Tensor, rotation: torch.Tensor, dt: torch.Tensor,
                      chunk: int) -> torch.Tensor:
    """L_d = mean_c ||sum_{k in c} R_k (v_hat_k - v_k) dt_k||^2 / L over the runs c of L = chunk consecutive epochs
    (data.chunk): the position error a run's velocity errors integrate to. White errors give ~L_vel dt^2; an error
    that persists over the run counts L times more, which is what dead reckoning integrates."""
    error = torch.einsum("bij,bj->bi", rotation, v_hat - v) * dt[:, None]
    return (error.reshape(-1, chunk, 3).sum(dim=1) ** 2).sum(dim=1).mean() / chunk


class EpochSteps(L.LightningModule):
    """A LightningModule whose training_step is a whole epoch: an optimizer step per mini-batch of it.

    Lightning's per-batch loop (automatic optimization's closure, each per-batch hook called on every callback)
    cost ~0.6 ms of these models' ~4.5 ms steps (experiments/bench_overhead.py); its `dataloader_iter` step
    flavour with manual optimization pays it once an epoch. Each mini-batch is still zero_grad, forward,
    backward (manual_backward: its hooks), optimizer.step (LightningOptimizer: its hooks, the global step), in
    that order, so the numbers are those of one Lightning step per batch. Validation, checkpoints, logging,
    early stopping and resuming work per epoch as before.
    """

    def __init__(self, gradient_clip_norm: float | None = None):
        super().__init__()
        self.automatic_optimization = False
        self.gradient_clip_norm = gradient_clip_norm  # None: no clipping (Lightning's own is automatic-only)

    def step_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The loss of one mini-batch, to minimize (a subclass also keeps what it logs of it)."""
        raise NotImplementedError

    def training_step(self, dataloader_iter: Iterator) -> None:
        optimizer, trainer = self.optimizers(), self.trainer
        for batch, _, _ in dataloader_iter:
            loss = self.step_loss(batch)
            optimizer.zero_grad()
            self.manual_backward(loss)
            if self.gradient_clip_norm:  # the global norm of all gradients at most this (torch's clip_grad_norm_)
                self.clip_gradients(optimizer, gradient_clip_val=self.gradient_clip_norm,
                                    gradient_clip_algorithm="norm")
            optimizer.step()
            if trainer.received_sigterm or 0 <= trainer.max_steps <= trainer.global_step:
                break  # Lightning ends the epoch here: a stop signal without a checkpoint of the part epoch


class VelocityModule(EpochSteps):
    """Loss lambda_vel L_vel + lambda_LS L_LS (eq. 34; eq. 42), with module.lambda_drift also + lambda_d L_d (the
    displacement error of runs of consecutive epochs, `displacement_loss`), and the validation score it is selected
    on, for any estimator.

    An estimator's own `Estimator.loss(batch) -> dict` (terms and a "loss" key), e.g. one that is trained on
    beams rather than velocities, replaces eq. 34; the base estimator's (None) keeps it. One that trains a
    covariance (models.variance) adds the Gaussian NLL of its detached estimate, L_nll, which moves the head alone.
    """

    def __init__(
        self,
        estimator: Estimator,
        lambda_vel: float = 1.0,
        lambda_ls: float = 0.1,
        optimizer: Callable | None = None,
        beam_angle_deg: float = 20.0,
        azimuths_deg: Sequence[float] = (45.0, 135.0, 225.0, 315.0),
        gradient_clip_norm: float | None = None,
        lr_scheduler: Callable | None = None,
        lambda_drift: float = 0.0,
        drift_chunk: int = 1,
    ):
        super().__init__(gradient_clip_norm)
        self.lambda_drift = lambda_drift  # > 0: eq. 34 + lambda_d L_d on training batches of runs of drift_chunk epochs
        self.drift_chunk = drift_chunk
        self.estimator = estimator
        self.scheduler_factory = lr_scheduler  # e.g. ReduceLROnPlateau, stepped on val/loss after each validation
        self.lambda_vel = lambda_vel
        self.lambda_ls = lambda_ls
        self.optimizer_factory = optimizer
        self.register_buffer("beam_matrix", beam_matrix(beam_angle_deg, azimuths_deg).float(), persistent=False)
        self.train_sums = EpochSums()
        self.val_vrmse = VRMSE()  # model selection needs VRMSE alone; the full set is computed on test
        self.val_sums = EpochSums()  # the validation loss terms' epoch means, for the scheduler
        # The kept checkpoint's score and epoch (ModelCheckpoint keeps the same minimum); saved in every
        # checkpoint, so a resumed run goes on from its best so far.
        self.val_vrmse_best = BestScore()
        self.register_buffer("best_epoch", torch.tensor(0))
        self.datamodule = None  # the data it is fitted on (training.fit): its input state goes into every checkpoint

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.estimator(batch)

    def losses(self, batch: dict[str, torch.Tensor], v_hat: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Loss terms and their total; `v_hat` saves a forward pass where the caller has it."""
        own = self.estimator.loss(batch)
        if own is not None:
            return own
        P = None
        if self.estimator.trains_covariance:
            v_hat, P = self.estimator.velocity_covariance(batch)
        v_hat = self(batch) if v_hat is None else v_hat
        terms = {
            "loss_vel": velocity_loss(v_hat, batch["v"]),
            "loss_ls": physics_loss(v_hat, batch["y"], batch["mask"][:, -1], self.beam_matrix),
        }
        terms["loss"] = self.lambda_vel * terms["loss_vel"] + self.lambda_ls * terms["loss_ls"]
        if self.lambda_drift and "rotation" in batch:  # training batches only: runs of data.chunk epochs with R_k, dt_k
            terms["loss_drift"] = displacement_loss(v_hat, batch["v"], batch["rotation"], batch["dt"], self.drift_chunk)
            terms["loss"] = terms["loss"] + self.lambda_drift * terms["loss_drift"]
        if P is not None:  # the variance head's NLL of the detached estimate: the mean's gradient stays eq. 34's
            terms["loss_nll"] = gaussian_nll(v_hat.detach(), P, batch["v"]).mean()
            terms["loss"] = terms["loss"] + terms["loss_nll"]
        return terms

    def step_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        terms = self.losses(batch)
        self.train_sums.add(terms, len(batch["v"]))
        return terms["loss"]

    def on_train_epoch_end(self) -> None:
        n = self.train_sums.n
        # "step" is the x axis of the logged curves (Lightning takes it as the logger's step): the epoch
        self.log_dict({f"train/{name}": mean for name, mean in self.train_sums.means().items()}
                      | {"step": float(self.current_epoch)}, batch_size=n)  # epoch means, logged once

    def validation_step(self, batch, batch_idx):
        bs, v_hat = len(batch["v"]), self(batch)
        if self.estimator.learnable:
            terms = self.losses(batch, v_hat)
            self.log_dict({f"val/{k}": v for k, v in terms.items()}, batch_size=bs)
            if self.scheduler_factory is not None:  # its only reader
                self.val_sums.add(terms, bs)
        self.val_vrmse.update(v_hat, batch["v"])
        self.log("val/vrmse", self.val_vrmse, batch_size=bs)

    def on_validation_epoch_end(self) -> None:
        # float64 VRMSE against the float32 best so far, as before (members.MemberStack compares float32)
        self.val_vrmse_best.keep(self.val_vrmse.compute(), self.current_epoch, self.best_epoch)
        if self.val_sums.n:  # summed only with a scheduler (validation_step)
            validation_loss = self.val_sums.means()["loss"]
            if not self.trainer.sanity_checking:
                self.lr_schedulers().step(validation_loss)  # manual optimization: Lightning steps no scheduler
        self.log_dict({"val/vrmse_best": self.val_vrmse_best.min_value.clone(),
                       "val/best_epoch": self.best_epoch.float(), "step": float(self.current_epoch)})

    def configure_optimizers(self):
        factory = self.optimizer_factory or torch.optim.AdamW
        optimizer = factory(self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        return {"optimizer": optimizer, "lr_scheduler": self.scheduler_factory(optimizer)}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Beside the weights (and fitted state), what the inputs need: the data module's input state."""
        if self.datamodule is not None:
            checkpoint.update(checkpoint_inputs(self.datamodule))
