"""The private library APIs this program needs, in one place: each has no public equivalent that behaves the same.

Every item names the versions it was checked against; tests/test_compat.py fails when a library changes under it.
"""

from __future__ import annotations

from typing import Any

# ---------------------------------------------------------------- Lightning (checked: lightning 2.6.6)


def stop_at_batch_end(trainer) -> None:
    """Ask a running trainer stage to stop at the end of the current batch, as Lightning's own SIGTERM handler does.

    The public `trainer.should_stop` is not the same: mid-epoch it still runs the epoch's validation and writes
    its checkpoints (a part epoch's), and it does not stop a validation, test or predict loop. This flag makes
    every loop raise SIGTERMException at its next batch end, before any epoch-end hook.

    Args:
        trainer: the Lightning Trainer whose stage runs.
    """
    trainer._signal_connector.received_sigterm = True  # read back by the public trainer.received_sigterm


def dump_checkpoint(trainer) -> dict:
    """The checkpoint `trainer.save_checkpoint` would write now, as a dict, not written.

    The public save_checkpoint dumps and writes in one call; an epoch's checkpoint kept in memory, to be written
    later or never (training.checkpoints), needs the dump alone. The dump holds references to the live weights and
    optimizer state: copy it to keep it.

    Args:
        trainer: the Lightning Trainer whose fit runs.

    Returns:
        Lightning's checkpoint dict (weights, optimizer and loop states, callbacks' states, the module's additions).
    """
    return trainer._checkpoint_connector.dump_checkpoint(weights_only=False)


# ---------------------------------------------------------------- Optuna (checked: optuna 2.10.1)


def reseed_tpe(sampler, seed: Any) -> None:
    """Restart a TPESampler's two generators (its own and its start-up RandomSampler's) at `seed`.

    TPESampler has no public way to seed them after construction (reseed_rng takes no seed).

    Args:
        sampler: an optuna TPESampler.
        seed: anything numpy's RandomState takes as a seed, e.g. [seed, trial number].
    """
    import numpy as np

    sampler._rng = np.random.RandomState(seed)
    sampler._random_sampler._rng = np.random.RandomState(seed)


def contains(distribution, value: Any) -> bool:
    """Whether `value` (external form) is inside an Optuna distribution, as FrozenTrial's own validation asks it.

    Optuna's only public check is of a whole trial (optuna.trial.create_trial), with a message of its own.

    Args:
        distribution: an Optuna distribution.
        value: a parameter's value, as a trial's params hold it.

    Returns:
        True when the distribution contains it.
    """
    return bool(distribution._contains(distribution.to_internal_repr(value)))


# ---------------------------------------------------------------- Hydra (checked: hydra-core 1.3.8)


def locate(path: str) -> Any:
    """The object a dotted path names, exactly as hydra.utils.instantiate resolves a `_target_`.

    The public hydra.utils.get_object resolves the same way but logs every failure at ERROR level, and a refused
    target here is one `error:` line, not a log of Hydra's.

    Args:
        path: a dotted path, e.g. "dvl_deeponet.models.deeponet.DeepONet".

    Returns:
        The object it names (importing its module).

    Raises:
        ImportError: the path does not resolve (Hydra's own error for it).
        ValueError: a relative path (Hydra's own error for it).
    """
    from hydra._internal.utils import _locate

    return _locate(path)


# ---------------------------------------------------------------- torch (checked: torch 2.13.0)


def batch_norm_base() -> type:
    """The base class of every batch-norm layer (BatchNorm1d/2d/3d, their Lazy forms, SyncBatchNorm).

    torch has no public common base for them (nn.modules.batchnorm._BatchNorm is private).

    Returns:
        The class.
    """
    from torch import nn

    return nn.modules.batchnorm._BatchNorm


# ---------------------------------------------------------------- MLflow (checked: mlflow 3.18.2)


def end_async_logging_now(uri: str, run_id: str) -> None:
    """Stop the active store's asynchronous-logging thread at once, every batch queued so far still written.

    Ending a run (MlflowClient.set_terminated) stops that thread and joins it, but the thread sleeps in
    queue.get(timeout=1) between batches, so every run's end waited up to a second for nothing. Set its stop
    event, then wake it with an empty batch of the run (written as a no-op): it drains its queue and ends, and
    MLflow's own stop finds it done. Call it right before mlflow.end_run, with nothing logged in between.

    Args:
        uri: the tracking store's URI (MLflow keeps one store, and its queue, per URI).
        run_id: the active run (the empty batch is logged to it).
    """
    from mlflow.tracking import MlflowClient
    from mlflow.utils.async_logging.run_batch import RunBatch

    queue = MlflowClient(uri)._tracking_client.store._async_logging_queue
    if queue.is_active():
        with queue._lock:
            queue._stop_data_logging_thread_event.set()
            queue._queue.put(RunBatch(run_id=run_id, metrics=[], params=[], tags=[]))
