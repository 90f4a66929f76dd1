"""dvl_deeponet.compat: each private library API still exists and behaves as the code relies on it."""

from __future__ import annotations

import logging

import lightning as L
import optuna
import pytest
import torch
from hydra.utils import get_object
from lightning.pytorch.callbacks import Callback
from lightning.pytorch.utilities.exceptions import SIGTERMException
from optuna.distributions import CategoricalDistribution, IntUniformDistribution, UniformDistribution
from optuna.samplers import TPESampler
from optuna.trial import TrialState
from torch import nn

from dvl_deeponet import compat


class Tiny(L.LightningModule):
    """A linear model on 8 batches of 2 samples, for a trainer stage of milliseconds."""

    def __init__(self):
        super().__init__()
        self.layer = nn.Linear(1, 1)

    def training_step(self, batch, batch_idx):
        return self.layer(batch).sum()

    def validation_step(self, batch, batch_idx):
        self.layer(batch)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.ones(16, 1), batch_size=2)

    val_dataloader = train_dataloader


class StopAt(Callback):
    """Calls compat.stop_at_batch_end at one batch of one loop; records which batches and epoch ends ran."""

    def __init__(self, loop: str, batch: int):
        self.loop, self.batch = loop, batch
        self.seen: list[tuple[str, int]] = []

    def _batch_end(self, trainer, loop: str, batch_idx: int) -> None:
        self.seen.append((loop, batch_idx))
        if (loop, batch_idx) == (self.loop, self.batch):
            compat.stop_at_batch_end(trainer)
            assert trainer.received_sigterm  # the public property reads the flag set

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self._batch_end(trainer, "train", batch_idx)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._batch_end(trainer, "val", batch_idx)

    def on_train_epoch_end(self, trainer, pl_module):
        self.seen.append(("train_epoch_end", trainer.current_epoch))


def fit(stop: StopAt) -> None:
    trainer = L.Trainer(max_epochs=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0, callbacks=[stop])
    with pytest.raises(SIGTERMException):
        trainer.fit(Tiny())


def test_the_stop_flag_ends_a_training_epoch_at_the_batch_end_without_its_epoch_end():
    stop = StopAt("train", 2)
    fit(stop)
    assert stop.seen == [("train", 0), ("train", 1), ("train", 2)]  # no validation, no epoch end (checkpoints)


def test_the_stop_flag_ends_a_validation_at_the_batch_end():
    stop = StopAt("val", 1)
    fit(stop)
    assert stop.seen == [*(("train", i) for i in range(8)), ("val", 0), ("val", 1)]


def test_the_dump_is_the_checkpoint_save_checkpoint_writes(tmp_path):
    trainer = L.Trainer(max_epochs=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0)
    trainer.fit(Tiny())
    dumped = compat.dump_checkpoint(trainer)
    trainer.save_checkpoint(tmp_path / "written.ckpt", weights_only=False)
    written = torch.load(tmp_path / "written.ckpt", weights_only=True)
    assert dumped.keys() == written.keys() and {"state_dict", "optimizer_states", "loops", "epoch"} <= dumped.keys()
    assert (dumped["epoch"], dumped["global_step"], dumped["loops"]) == (written["epoch"], written["global_step"],
                                                                        written["loops"])
    assert all(torch.equal(v, written["state_dict"][k]) for k, v in dumped["state_dict"].items())
    # references to the live weights: what keeps a dump must copy it
    assert dumped["state_dict"]["layer.weight"].data_ptr() == trainer.lightning_module.layer.weight.data_ptr()


def test_reseeding_a_tpe_sampler_fixes_both_its_generators():
    """Two samplers started at different seeds draw alike once reseeded alike, in the random start-up trials
    (the RandomSampler's generator) and after them (TPE's own)."""

    def draws(initial_seed: int, seed: list[int]) -> list[float]:
        sampler = TPESampler(seed=initial_seed, n_startup_trials=2)
        study = optuna.create_study(sampler=sampler)
        values = []
        for _ in range(4):
            trial = study.ask()
            compat.reseed_tpe(sampler, [*seed, trial.number])
            x = trial.suggest_float("x", 0.0, 1.0)
            values.append(x)
            study.tell(trial, (x - 0.3) ** 2)
        return values

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    assert draws(1, [7]) == draws(2, [7])
    assert draws(1, [7])[0] != draws(1, [8])[0] and draws(1, [7])[3] != draws(1, [8])[3]


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")  # create_trial
@pytest.mark.parametrize("distribution, value", [
    (UniformDistribution(0.0, 1.0), 0.5), (UniformDistribution(0.0, 1.0), 1.5), (UniformDistribution(0.0, 1.0), -0.1),
    (IntUniformDistribution(1, 5), 3), (IntUniformDistribution(1, 5), 7),
    (CategoricalDistribution(["a", "b"]), "b"), (CategoricalDistribution([1, 2]), 2),
])
def test_contains_agrees_with_optunas_own_trial_validation(distribution, value):
    try:
        optuna.trial.create_trial(state=TrialState.COMPLETE, value=0.0, params={"p": value},
                                  distributions={"p": distribution})
        valid = True
    except ValueError as err:
        assert "isn't contained in the distribution" in str(err)
        valid = False
    assert compat.contains(distribution, value) is valid


def test_locate_resolves_as_hydras_public_lookup_without_logging(caplog):
    for path in ("torch.optim.Adam", "dvl_deeponet.compat.locate", "torch.nn.modules.linear.Linear"):
        assert compat.locate(path) is get_object(path)
    with caplog.at_level(logging.DEBUG):
        with pytest.raises(ImportError):
            compat.locate("torch.optim.NoSuchOptimizer")
    assert caplog.records == []


def test_the_batch_norm_base_covers_every_batch_norm_layer_of_torch():
    base = compat.batch_norm_base()
    for layer in (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.LazyBatchNorm1d, nn.LazyBatchNorm2d,
                  nn.LazyBatchNorm3d, nn.SyncBatchNorm):
        assert issubclass(layer, base)
    for layer in (nn.InstanceNorm1d, nn.LayerNorm, nn.GroupNorm, nn.Linear):
        assert not issubclass(layer, base)


def test_the_run_logger_writes_through_its_pending_writes(tmp_path):
    """tracking.RunLogger's wait_for_writes waits for what MLflow's asynchronous log_batch returns: every parameter
    and metric goes through its PendingWrites client, which holds the handle."""
    from mlflow.tracking import MlflowClient

    from dvl_deeponet.tracking.logger import RunLogger

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    run_id = MlflowClient(uri).create_run(MlflowClient(uri).create_experiment("e")).info.run_id
    logger = RunLogger(tracking_uri=uri, run_id=run_id)
    logger.log_hyperparams({"lr": 0.1})
    logger.log_metrics({"val/loss": 0.5}, step=0)
    logger.write_unwritten()
    assert len(logger.writes.pending) == 2  # the parameters' write and the epoch's metrics
    logger.wait_for_writes()
    data = MlflowClient(uri).get_run(run_id).data
    assert (data.params, data.metrics) == ({"lr": "0.1"}, {"val/loss": 0.5})


def test_ending_mlflows_async_logging_at_once_keeps_every_queued_batch(tmp_path, monkeypatch):
    """compat.end_async_logging_now: the queue's lock, stop event and queue are where it expects them; the thread it
    wakes writes every batch queued before, then ends, and ending the run after it loses nothing."""
    from mlflow.entities import Metric
    from mlflow.tracking import MlflowClient

    from dvl_deeponet import compat

    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    run_id = client.create_run(client.create_experiment("e")).info.run_id
    for step in range(20):
        client.log_batch(run_id, [Metric("m", float(step), 0, step)], synchronous=False)
    queue = client._tracking_client.store._async_logging_queue
    assert queue.is_active()
    compat.end_async_logging_now(uri, run_id)
    queue._batch_logging_thread.join()  # it ends on its own, its queue drained
    assert queue._queue.empty()
    client.set_terminated(run_id)
    assert sorted(m.step for m in client.get_metric_history(run_id, "m")) == list(range(20))
    assert client.get_run(run_id).info.status == "FINISHED"
