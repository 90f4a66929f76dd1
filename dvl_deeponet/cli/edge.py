"""The edge of the Hydra commands: a fault the user can fix is one `error:` line and exit status 2, never a traceback.

Light on purpose (Hydra and OmegaConf only): a bad override is answered without loading torch or Lightning.
"""

from __future__ import annotations

import gc
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hydra.errors import HydraException
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from .extras import check_plugins
from .folders import (
    Output,
    check_name_lengths,
    check_output_dir,
    check_study_file,
    discard_unstarted,
    remove_empty_created,
    resolved,
)
from .messages import user_message

FULL_ERROR = "HYDRA_FULL_ERROR"  # set: Hydra raises instead of printing its own traceback and exiting 1


def run_entry(main: Callable[[], Any]) -> None:
    """Call the hydra.main-decorated `main`, a user's fault ending in one `error:` line and exit status 2.

    A user error, Hydra's composition error or a refused write ends so; anything else keeps its traceback.
    HYDRA_FULL_ERROR=1 in the environment keeps Hydra's own handling (every traceback in full). Either way the
    output folders the command created and left empty are removed.

    Args:
        main: the hydra.main-decorated task, called without arguments (Hydra reads the command line).
    """
    Output.fresh, Output.created = None, []  # until OutputFolder checks this command's folder
    if os.environ.get(FULL_ERROR) == "1":
        try:
            main()
        finally:
            remove_empty_created()
        return
    os.environ[FULL_ERROR] = "1"
    try:
        main()
    except Exception as err:
        message = user_message(err)
        if message is None:
            raise
        if isinstance(err, OSError) and not isinstance(err, HydraException):  # a write, not a missing config
            discard_unstarted()
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)
    finally:
        os.environ.pop(FULL_ERROR, None)
        remove_empty_created()


@contextmanager
def one_line_errors(single: bool = True) -> Iterator[None]:
    """Within a Hydra task: a user's error ends the process with its one `error:` line and exit status 2.

    It ends before Hydra reports the job (Hydra writes "Error executing job with overrides: [...]" to stderr when a
    task raises); a bug keeps its traceback.

    Args:
        single: whether the task is a single run; a job of a multirun (False) raises instead, for its launcher to
            report as the job's failure (an exit would kill a Ray worker unexplained).
    """
    try:
        yield
    except Exception as err:
        message = user_message(err)  # a user error, or a write the system refused (a full disk)
        if message is None or not single:
            raise  # a launcher reports it as the job's failure (an exit would kill a Ray worker unexplained)
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def as_process(main: Callable[[], Any]) -> None:
    """Call `main` as the whole of its process (a console script, `python -m`), skipping the final collection.

    The interpreter's final garbage collection is left undone: it walks every torch and Lightning object after the
    work is done, while the runs are ended and the files closed. Tests call `main` itself, whose objects stay
    collectable.

    Args:
        main: the command's entry, called without arguments.
    """
    main()
    gc.freeze()  # the objects left are never collected: the process ends next


# ---------------------------------------------------------------- the output folders, checked before Hydra writes


class OutputFolder(Callback):
    """Hydra callback, the first: the output folder and a search's study file, checked before Hydra writes.

    The run's (sweep's) output folder and a search's study file are checked before Hydra writes .hydra/ into it
    (and before tracking.sweep.SweepRun opens the sweep's MLflow run).
    """

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        """Check hydra.run.dir."""
        with refusing():
            check_output_dir(resolved(config, "hydra.run.dir"), "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        """Check the launcher's and sweeper's extras, hydra.sweep.dir, its jobs' folder names and a study file."""
        with refusing():
            check_plugins(config)  # Hydra would find a missing plugin only after the sweep's MLflow run has opened
            sweep = resolved(config, "hydra.sweep.dir")
            run_name = str(OmegaConf.select(config, "logger.mlflow.run_name", default="run"))
            check_name_lengths(Path(sweep, f"0-{run_name}"), "hydra.sweep.dir")  # a job's folder: <num>-<name>
            check_output_dir(sweep, "hydra.sweep.dir", sweep=True)
            check_study_file(config)


@contextmanager
def refusing() -> Iterator[None]:
    """Within a Hydra callback: a user error ends the command (one line, exit 2).

    Hydra turns a callback's exception into a warning and goes on, but a SystemExit passes.
    """
    try:
        yield
    except Exception as err:
        message = user_message(err)  # e.g. an interpolation of hydra.run.dir that does not resolve
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
