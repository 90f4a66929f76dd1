"""How a run's process ends on a stop signal, so that a scheduler and the MLflow store can trust it.

A SIGTERM (what SLURM sends at a time limit) or SIGINT (Ctrl+C) stops a run cleanly: inside a trainer stage
at the end of the current batch (Lightning's own SIGTERM handling: no checkpoint of a part epoch is written;
last.ckpt is written with the last whole epoch, training.checkpoints), elsewhere at once. The MLflow run then
ends KILLED (its queued metrics written first) and the process exits with 128+signal (143, 130), as a shell
reports a killed process, within EXIT_BOUND_S of the signal even when the store hangs (a scheduler's grace
before its SIGKILL, SLURM's KillWait, is 30 s by default). A run whose process died without a signal it could
catch, or that the store could not be told of in time: store.end_dead_runs.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from .. import compat

log = logging.getLogger(__name__)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
# After a stop signal, ending the run in the store gets this long; MLflow's in-flight calls (its background
# metric writer's among them) keep their own bounds, up to 45 s a call (store.HTTP_BOUNDS' deadline), so it
# cannot wait them.
EXIT_BOUND_S = 10.0


class Stopped(SystemExit):
    """A stop signal ended the run: its code is 128+signal.

    A SystemExit, so that no `except Exception` on the way (Hydra's job runner, a launcher) turns it into an
    ordinary failure, and the process exits with that code.

    Args:
        code: the exit status, 128 + the signal's number (143 for SIGTERM, 130 for SIGINT).
    """


class _Stop:
    """This process's stop state (signal handlers are per process)."""

    signal: int | None = None  # the first stop signal received
    trainer = None  # the trainer whose stage runs, if one does


def watch(trainer) -> None:
    """While `trainer`'s stage runs, a stop signal waits for the end of its current batch.

    Args:
        trainer: the Lightning Trainer whose stage runs; None: none does (a signal stops the process at once).
    """
    _Stop.trainer = trainer


def received() -> int | None:
    """The stop signal this process received, if any.

    Returns:
        The signal's number, or None.
    """
    return _Stop.signal


def stop_now() -> Stopped:
    """The exception that ends the process after the stop signal received.

    Returns:
        Stopped with the code 128 + the signal's number.
    """
    return Stopped(128 + _Stop.signal)


def _on_signal(signum: int, frame) -> None:
    if _Stop.signal is not None:
        return  # already stopping: a second Ctrl+C must not cut short the flush and the KILLED status
    _Stop.signal = signum
    if _Stop.trainer is not None:
        compat.stop_at_batch_end(_Stop.trainer)  # as Lightning's own SIGTERM handler does
        return
    raise stop_now()


@contextmanager
def bounded_ending(what: str) -> Iterator[None]:
    """Within, after a stop signal: what takes longer than EXIT_BOUND_S is cut short.

    The process then exits at once with 128+signal (os._exit: interpreter exit would join the threads still waiting
    on the store), after a warning naming `what`.

    Args:
        what: what is being done, for the warning (e.g. ending the MLflow run).
    """
    timer = threading.Timer(EXIT_BOUND_S, _exit_now, args=(what,))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def _exit_now(what: str) -> None:
    log.warning("%s took longer than %.0f s after the stop signal: the process exits now; the next run on this "
                "host marks the run KILLED", what, EXIT_BOUND_S)
    for handler in logging.getLogger().handlers:
        handler.flush()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(128 + _Stop.signal)


def catch_stop_signals() -> dict:
    """From now on SIGTERM and SIGINT stop this process cleanly.

    Only the main thread can set signal handlers: elsewhere nothing changes.

    Returns:
        {signal: the handler it had}, for restore_signals; {} outside the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}
    _Stop.signal = None
    return {signum: signal.signal(signum, _on_signal) for signum in STOP_SIGNALS}


def restore_signals(handlers: dict) -> None:
    """Give the stop signals back the handlers catch_stop_signals returned.

    Args:
        handlers: {signal: handler} as catch_stop_signals returned it; a None handler (set outside Python) is
            left as it is.
    """
    for signum, handler in handlers.items():
        if handler is not None:  # None: set outside Python, cannot be set back
            signal.signal(signum, handler)


@contextmanager
def stop_signals() -> Iterator[None]:
    """Within: SIGTERM and SIGINT end in Stopped, whatever they interrupted.

    Lightning's SIGTERMException is a SystemExit with status 0: a scheduler would see success.
    """
    handlers = catch_stop_signals()
    try:
        yield
    except BaseException as err:
        if _Stop.signal is None or isinstance(err, Stopped):
            raise
        raise stop_now() from err
    finally:
        restore_signals(handlers)
