"""The edge of the Hydra commands: a fault the user can fix is one `error:` line and exit status 2, never a traceback.

Light on purpose (Hydra and OmegaConf only): a bad override is answered without loading torch or Lightning.
"""

from __future__ import annotations

import errno
import gc
import logging
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from itertools import takewhile
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, InstantiationException, MissingConfigException, OverrideParseException
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException, ValidationError

from ..errors import ConfigError, UserError, causes

FULL_ERROR = "HYDRA_FULL_ERROR"  # set: Hydra raises instead of printing its own traceback and exiting 1
# A write refused by the system: a full disk or quota, a read-only or unsuitable folder, a name too long.
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR,
                errno.EEXIST, errno.ENAMETOOLONG, errno.EISDIR}
OUTPUT_OPTIONS = "hydra.run.dir (hydra.sweep.dir with -m)"
# OmegaConf's words for a value its schema's type refuses -> what the key expects (schema.py gives the types).
TYPE_HINTS = (("converted to Integer", "a whole number"), ("converted to Float", "a number"),
              ("not a valid bool", "true or false"), ("is not a ListConfig, list or tuple", "a list, e.g. [1,2]"),
              ("is not a subclass of", "a group of options (set one of its keys, {key}.KEY=value)"),
              ("is not Optional", "a value (it may not be null)"), ("converted to String", "a text"))
STUDY_FILE = "dvl_deeponet.training.search.JsonStorage"  # a search's study file (conf/hparams_search)
SYNTAX = ("overrides are key=value (a new key: +key=value); quote a value with spaces or brackets, "
          "e.g. data.root='/my data'")


def run_entry(main: Callable[[], Any]) -> None:
    """Call the hydra.main-decorated `main`: a user error, Hydra's composition error or a refused write ends in
    one `error:` line and exit status 2; anything else keeps its traceback. HYDRA_FULL_ERROR=1 in the
    environment keeps Hydra's own handling (every traceback in full)."""
    _Output.fresh, _Output.created = None, []  # until OutputFolder checks this command's folder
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
    """Inside a Hydra task: a user's error ends the process with its one `error:` line and exit status 2, before
    Hydra reports the job (Hydra writes "Error executing job with overrides: [...]" to stderr when a task raises);
    a bug keeps its traceback, and a job of a multirun (`single` False) raises for its launcher to report."""
    try:
        yield
    except Exception as err:
        message = user_message(err)  # a user error, or a write the system refused (a full disk)
        if message is None or not single:
            raise  # a launcher reports it as the job's failure (an exit would kill a Ray worker unexplained)
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def as_process(main: Callable[[], Any]) -> None:
    """Call `main` as the whole of its process (a console script, `python -m`), then leave the interpreter's final
    garbage collection undone: it walks every torch and Lightning object for ~2.5 s after the work is done, while
    the runs are ended and the files closed. Tests call `main` itself, whose objects stay collectable."""
    main()
    gc.freeze()  # the objects left are never collected: the process ends next


def remove_empty_created() -> None:
    """Remove the output folders this command created that are still empty, deepest first: a sweep that never
    started (e.g. no MLflow server answers) or a discarded run would leave multirun/DATE/TIME/ or outputs/DATE/
    behind, empty. A folder that existed before, or holds anything, stays."""
    for folder in _Output.created:
        try:
            folder.rmdir()  # refuses a folder that is not empty
        except OSError:
            pass
    _Output.created = []


def discard_unstarted() -> None:
    """Remove the run folder of a run whose task never began (Hydra's own writes failed, e.g. a full disk) if it
    was new or empty: its half-written .hydra/ would pass for an earlier run's. A task's failure of a single run
    never reaches here: the task ends the process itself (run.task)."""
    if _Output.fresh is not None and _Output.fresh.is_dir():
        close_file_logs(_Output.fresh)
        shutil.rmtree(_Output.fresh, ignore_errors=True)
    _Output.fresh = None


def close_file_logs(folder: Path) -> None:
    """Close and detach the logging handlers that write into `folder` (Hydra's run.log there): a later message of
    this process would otherwise try to reopen a file in a folder that is gone."""
    folder = Path(folder).resolve()
    loggers = [logging.getLogger(), *(logging.getLogger(n) for n in list(logging.Logger.manager.loggerDict))]
    for logger in loggers:
        for handler in list(logger.handlers):
            if isinstance(handler, logging.FileHandler) and Path(handler.baseFilename).resolve().is_relative_to(folder):
                logger.removeHandler(handler)
                handler.close()


def user_message(err: BaseException) -> str | None:
    """The one line that tells the user what to fix, or None for an error that is no user's (a bug)."""
    # a UserError anywhere in the chain (e.g. inside Hydra's instantiate) is the cause
    if user := next((e for e in causes(err) if isinstance(e, UserError)), None):
        return str(user)
    if isinstance(err, (HydraException, OmegaConfBaseException)):
        return hydra_message(err)
    if isinstance(err, OSError) and err.errno in WRITE_ERRNOS:
        return write_message(err)
    if isinstance(err, ValueError) and from_hydra(err):  # e.g. an override `=5`
        return f"the command line: {first_line(err)}; {SYNTAX}"
    return None


def hydra_message(err: BaseException) -> str:
    """Hydra's composition error in one line: which override or option, and what to do."""
    if isinstance(err, MissingConfigException) and err.options is not None:
        group, _, name = str(err.missing_cfg_file or "").rpartition("/")
        return (f"{group}={name}: no such option of {group} (one of {', '.join(err.options)}); see "
                f"conf/{group}/ or --help")
    if isinstance(err, OverrideParseException):
        return f"{lines(err)}; {SYNTAX}"
    if isinstance(err, InstantiationException):
        return f"{lines(err)} (HYDRA_FULL_ERROR=1 shows where)"
    cause = err.__cause__
    if (merging := re.match(r"Error merging override (\S+)", str(err))) and isinstance(cause, ValidationError):
        return type_message(merging[1], cause)
    unknown = re.match(r"Could not override '(.+?)'", str(err))
    if unknown and re.search(r"not in (struct|'\w+')", str(cause)):  # a plain node, or a schema's (schema.py)
        append = re.search(r"use (\+\S+)", str(err))
        return (f"{unknown[1]}: no such option; check its spelling (--cfg job lists every option)"
                + (f", or add it as a new key with {append[1]}" if append else ""))
    return lines(err) + (f" ({first_line(cause)})" if cause is not None else "")


def type_message(override: str, err: ValidationError) -> str:
    """An override of the wrong type for its schema (dvl_deeponet/schema.py) in one line: what the key expects."""
    said = first_line(err)
    expected = next((what for hint, what in TYPE_HINTS if hint in said), None)
    key = override.split("=", 1)[0]
    return f"{override}: expected {expected.format(key=key)} ({said})" if expected else f"{override}: {said}"


def write_message(err: OSError) -> str:
    """A refused write in one line: the file, why, and which option puts the outputs elsewhere."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        todo = f"free space there, or write the outputs elsewhere with {OUTPUT_OPTIONS}"
    elif err.errno == errno.ENAMETOOLONG:
        todo = f"shorten the run name (logger.mlflow.run_name) or give a shorter {OUTPUT_OPTIONS}"
    else:
        todo = f"give a folder that can be written with {OUTPUT_OPTIONS}"
    where = err.filename2 or err.filename  # a copy's destination, else the file
    return f"cannot write {where or f'in {_Output.folder}'} ({err.strerror}); {todo}"


def from_hydra(err: BaseException) -> bool:
    """Whether `err` was raised inside Hydra or OmegaConf (composing the config), not in this package's code."""
    tb = err.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    name = tb.tb_frame.f_globals.get("__name__", "") if tb is not None else ""
    return name.split(".")[0] in ("hydra", "omegaconf")


def lines(err: BaseException) -> str:
    """An exception's message on one line, without Hydra's pointers to its documentation and search path."""
    kept = []
    for line in str(err).splitlines():
        if line.startswith(("See https://", "Config search path")):
            break
        if line.strip():
            kept.append(line.strip())
    return "; ".join(kept)


def first_line(err: BaseException) -> str:
    """The first line of an exception's message."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


# ---------------------------------------------------------------- the output folders, checked before Hydra writes


def run_folder(path: Path) -> bool:
    """Whether `path` holds a run (Hydra's record .hydra/, a checkpoints/ folder) or a sweep (multirun.yaml):
    what resume, predict and the report read, and what a new run there would replace. An empty folder is none."""
    checkpoints = path / "checkpoints"
    return ((path / ".hydra").exists() or (path / "multirun.yaml").exists()
            or (checkpoints.is_dir() and any(checkpoints.iterdir())))


def check_output_dir(folder: str, option: str, sweep: bool = False) -> None:
    """Refuse an output folder that is an earlier run's (or, for a sweep, holds one) or that cannot be written;
    create it otherwise (Hydra would, a moment later)."""
    path = Path(folder)
    _Output.folder = folder
    check_name_lengths(path, option)
    _Output.fresh = None if sweep or (path.is_dir() and any(path.iterdir())) else path
    if path.is_dir():
        held = [path] + (sorted(p for p in path.iterdir() if p.is_dir()) if sweep else [])
        if taken := next((p for p in held if run_folder(p)), None):
            raise ConfigError(f"{option}={folder}: {taken} holds an earlier run (its .hydra/config.yaml, "
                              "checkpoints or multirun.yaml would be replaced); give a new folder, or leave "
                              f"{option} out for a fresh timestamped one (a resume: ckpt_path=.../last.ckpt "
                              "alone, its checkpoints go on in their own folder)")
    # the folders mkdir makes, deepest first: what run_entry removes again if the command leaves them empty
    _Output.created += [p.absolute() for p in takewhile(lambda p: not is_folder(p), (path, *path.parents))]
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.touch()
        probe.unlink()
    except OSError as err:
        why = "it is a file" if path.is_file() else err.strerror
        raise ConfigError(f"{option}={folder}: cannot create or write that folder ({why}); give a folder that "
                          "can be written") from None


def check_name_lengths(path: Path, option: str) -> None:
    """Every part of `path` fits in a file name of its file system (NAME_MAX, 255 bytes on most)."""
    existing = next((p for p in path.absolute().parents if is_folder(p)), Path("/"))
    try:
        limit = os.pathconf(existing, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    for part in path.parts:
        if len(os.fsencode(part)) > limit:
            raise ConfigError(f"{option}: the folder name {part[:40]}... is {len(os.fsencode(part))} bytes, more "
                              f"than the {limit} a file name may have; shorten the run name "
                              f"(logger.mlflow.run_name, or the overrides that make it) or give {option}")


def is_folder(path: Path) -> bool:
    """path.is_dir(), False where the path itself is unusable (e.g. a name too long)."""
    try:
        return path.is_dir()
    except OSError:
        return False


def resolved(config: DictConfig, key: str) -> str:
    """`key` of the composed config, resolved as run_job will resolve it (${now:} is cached, so it agrees)."""
    HydraConfig.instance().set_config(config)  # ${hydra:...} resolves against it, as run_job sets it next
    return str(OmegaConf.select(config, key, throw_on_missing=True))


class _Output:
    """The output folder this process checked last (a write that fails without a file name is said to be in it),
    that folder again if it was new or empty (what Hydra writes there before the task may be discarded), and the
    folders this command created."""

    folder = "the output folder"
    fresh: Path | None = None
    created: list[Path] = []  # the folders check_output_dir made in this command, deepest first


class OutputFolder(Callback):
    """Hydra callback, the first: the run's (sweep's) output folder, and a search's study file, are checked before
    Hydra writes .hydra/ into it (and before tracking.SweepRun opens the sweep's MLflow run)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        with refusing():
            check_output_dir(resolved(config, "hydra.run.dir"), "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        with refusing():
            sweep = resolved(config, "hydra.sweep.dir")
            run_name = str(OmegaConf.select(config, "logger.mlflow.run_name", default="run"))
            check_name_lengths(Path(sweep, f"0-{run_name}"), "hydra.sweep.dir")  # a job's folder: <num>-<name>
            check_output_dir(sweep, "hydra.sweep.dir", sweep=True)
            check_study_file(config)


def check_study_file(config: DictConfig) -> None:
    """A search's study file (hparams_search.storage) is one it can go on from and no other search holds: checked
    (and held) before the sweep's MLflow parent run opens, not when the sweeper starts after it."""
    storage = OmegaConf.select(config, "hydra.sweeper.storage")
    if isinstance(storage, DictConfig) and storage.get("_target_") == STUDY_FILE:
        from hydra.utils import instantiate  # Optuna comes with the storage: imported by a search only

        instantiate(storage)  # the sweeper's own instance reuses its lock


@contextmanager
def refusing() -> Iterator[None]:
    """A user error inside a Hydra callback ends the command (one line, exit 2): Hydra turns a callback's
    exception into a warning and goes on, but a SystemExit passes."""
    try:
        yield
    except Exception as err:
        message = user_message(err)  # e.g. an interpolation of hydra.run.dir that does not resolve
        if message is None:
            raise
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(2) from None
