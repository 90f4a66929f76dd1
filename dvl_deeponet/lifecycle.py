"""How a run's process ends, so that a scheduler and the MLflow store can trust it.

A SIGTERM (what SLURM sends at a time limit) or SIGINT (Ctrl+C) stops a run cleanly: inside a trainer stage
at the end of the current batch (Lightning's own SIGTERM handling, so no checkpoint of a part epoch is
written and last.ckpt stays the last whole epoch), elsewhere at once. The MLflow run then ends KILLED (its
queued metrics written first) and the process exits with 128+signal (143, 130), as a shell reports a
killed process. A run whose process died without ending it (kill -9, out of memory, a reboot) stays RUNNING
in the store; each run records which process runs it (host, pid, the pid's start time), and the next run or
sweep on the same host marks such runs KILLED. Runs of other hosts are left alone: their processes cannot be
seen from here.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from lightning.pytorch.callbacks import Callback
from mlflow.tracking import MlflowClient

from .physics import epoch_seed

log = logging.getLogger(__name__)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
KILLED_REASON = "killed_reason"  # tag: why a run ended KILLED



class Stopped(SystemExit):
    """A stop signal ended the run: its code is 128+signal. A SystemExit, so that no `except Exception` on the way
    (Hydra's job runner, a launcher) turns it into an ordinary failure, and the process exits with that code."""


class _Stop:
    """This process's stop state (signal handlers are per process)."""

    signal: int | None = None  # the first stop signal received
    trainer = None  # the trainer whose stage runs, if one does


def received() -> int | None:
    """The stop signal this process received, if any."""
    return _Stop.signal


def stop_now() -> Stopped:
    """The exception that ends the process after the stop signal received."""
    return Stopped(128 + _Stop.signal)


def _on_signal(signum: int, frame) -> None:
    if _Stop.signal is not None:
        return  # already stopping: a second Ctrl+C must not cut short the flush and the KILLED status
    _Stop.signal = signum
    if _Stop.trainer is not None:
        # Lightning stops its loops at the end of the batch when this is set (its SIGTERM handler sets it too)
        _Stop.trainer._signal_connector.received_sigterm = True
        return
    raise stop_now()


def catch_stop_signals() -> dict:
    """From now on SIGTERM and SIGINT stop this process cleanly; the handlers they had (only the main thread
    can set them: elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    _Stop.signal = None
    return {signum: signal.signal(signum, _on_signal) for signum in STOP_SIGNALS}


def restore_signals(handlers: dict) -> None:
    """Give the stop signals back the handlers catch_stop_signals returned."""
    for signum, handler in handlers.items():
        if handler is not None:  # None: set outside Python, cannot be set back
            signal.signal(signum, handler)


@contextmanager
def stop_signals() -> Iterator[None]:
    """Within: SIGTERM and SIGINT end in Stopped, whatever they interrupted (Lightning's SIGTERMException is a
    SystemExit with status 0: a scheduler would see success)."""
    handlers = catch_stop_signals()
    try:
        yield
    except BaseException as err:
        if _Stop.signal is None or isinstance(err, Stopped):
            raise
        raise stop_now() from err
    finally:
        restore_signals(handlers)


class StopAtBatchEnd(Callback):
    """While a trainer stage runs, a stop signal waits for the end of the batch (see _on_signal); one that came
    too late for the loops to see stops the run when the stage ends."""

    def setup(self, trainer, pl_module, stage: str) -> None:
        _Stop.trainer = trainer

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        _Stop.trainer = None

    def teardown(self, trainer, pl_module, stage: str) -> None:
        _Stop.trainer = None
        if _Stop.signal is not None:
            raise stop_now()


# ---------------------------------------------------------------- runs whose process died


class SeedEachEpoch(Callback):
    """Reseed the global RNG from (seed, epoch): dropout of a resumed epoch draws what it drew uninterrupted."""

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        torch.manual_seed(epoch_seed(self.seed, trainer.current_epoch))


def process_start(pid: int) -> str | None:
    """When process `pid` started (clock ticks after boot, /proc/PID/stat field 22): with the pid it names one
    process, even once the pid is reused. None when there is no such live process, or no /proc (not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    state, *fields = stat.rsplit(")", 1)[1].split()  # after the command name, which may hold spaces: field 3 on
    return None if state in "ZX" else fields[18]  # a zombie has ended, only not been waited for


def process_tags() -> dict[str, str]:
    """The tags that say which process runs a run: host, pid and (Linux) the pid's start time."""
    pid, start = os.getpid(), process_start(os.getpid())
    return {"host": socket.gethostname(), "pid": str(pid), **({"pid_start": start} if start else {})}


def end_killed(client: MlflowClient, run_id: str, reason: str) -> None:
    """End run `run_id` KILLED, with a tag saying why."""
    client.set_tag(run_id, KILLED_REASON, reason)
    client.set_terminated(run_id, "KILLED")


def end_dead_runs(client: MlflowClient) -> None:
    """Mark KILLED the RUNNING runs of this host whose process is gone. Runs of other hosts, and runs without a
    recorded start time (another OS, older code), are left alone: their processes cannot be checked."""
    host = socket.gethostname()
    experiments = [e.experiment_id for e in client.search_experiments()]
    running = client.search_runs(experiments, f"attributes.status = 'RUNNING' and tags.host = '{host}'",
                                 max_results=50000) if experiments else []
    for run in running:
        tags = run.data.tags
        if "pid_start" in tags and process_start(int(tags["pid"])) != tags["pid_start"]:
            log.info("MLflow run %s (%s): its process %s is gone; marked KILLED", run.info.run_id,
                     run.info.run_name, tags["pid"])
            end_killed(client, run.info.run_id, f"its process {tags['pid']} on {host} ended without ending the run "
                       f"(kill -9, out of memory, a reboot); found by process {os.getpid()}")
