"""The run's output folder (and a search's study file), checked by a Hydra callback before Hydra writes into it; the
folders a command made and left empty are removed, and those of a run that never started are discarded."""

from __future__ import annotations

import logging
import os
import shutil
from itertools import takewhile
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from ..errors import ConfigError

STUDY_FILE = "dvl_deeponet.training.search.JsonStorage"  # a search's study file (conf/hparams_search)


def remove_empty_created() -> None:
    """Remove the output folders this command created that are still empty, deepest first.

    A sweep that never started (e.g. no MLflow server answers) or a discarded run would leave multirun/DATE/TIME/
    or outputs/DATE/ behind, empty. A folder that existed before, or holds anything, stays.
    """
    for folder in Output.created:
        try:
            folder.rmdir()  # refuses a folder that is not empty
        except OSError:
            pass
    Output.created = []


def discard_unstarted() -> None:
    """Remove the run folder of a run whose task never began, if it was new or empty.

    The task never began when Hydra's own writes failed (e.g. a full disk): its half-written .hydra/ would pass for
    an earlier run's. A task's failure of a single run never reaches here: the task ends the process itself
    (run.task).
    """
    if Output.fresh is not None and Output.fresh.is_dir():
        close_file_logs(Output.fresh)
        shutil.rmtree(Output.fresh, ignore_errors=True)
    Output.fresh = None


def close_file_logs(folder: Path) -> None:
    """Close and detach the logging handlers that write into `folder` (Hydra's run.log there).

    A later message of this process would otherwise try to reopen a file in a folder that is gone.

    Args:
        folder: the folder about to be removed; handlers writing anywhere below it are closed.
    """
    folder = Path(folder).resolve()
    loggers = [logging.getLogger(), *(logging.getLogger(n) for n in list(logging.Logger.manager.loggerDict))]
    for logger in loggers:
        for handler in list(logger.handlers):
            if isinstance(handler, logging.FileHandler) and Path(handler.baseFilename).resolve().is_relative_to(folder):
                logger.removeHandler(handler)
                handler.close()


def run_folder(path: Path) -> bool:
    """Whether `path` holds a run (Hydra's record .hydra/, a checkpoints/ folder) or a sweep (multirun.yaml).

    That is what resume, predict and the report read, and what a new run there would replace.

    Args:
        path: the folder.

    Returns:
        True for .hydra/ or multirun.yaml in it, or a checkpoints/ folder that is not empty; False for an empty
        folder.
    """
    checkpoints = path / "checkpoints"
    return ((path / ".hydra").exists() or (path / "multirun.yaml").exists()
            or (checkpoints.is_dir() and any(checkpoints.iterdir())))


def check_output_dir(folder: str, option: str, sweep: bool = False) -> None:
    """Refuse an output folder that is an earlier run's or cannot be written; create it otherwise.

    Hydra would create it a moment later. The folder is remembered for messages, and so are the folders created,
    for run_entry to remove if the command leaves them empty.

    Args:
        folder: the output folder (hydra.run.dir or hydra.sweep.dir), resolved.
        option: the option that set it, for the message.
        sweep: whether it is a sweep's folder, refused when any folder in it holds a run.

    Raises:
        ConfigError: the folder (or, for a sweep, one in it) holds an earlier run, a part of its path is too long
            a name, or it cannot be created or written.
    """
    path = Path(folder)
    Output.folder = folder
    check_name_lengths(path, option)
    Output.fresh = None if sweep or (path.is_dir() and any(path.iterdir())) else path
    if path.is_dir():
        held = [path] + (sorted(p for p in path.iterdir() if p.is_dir()) if sweep else [])
        if taken := next((p for p in held if run_folder(p)), None):
            raise ConfigError(f"{option}={folder}: {taken} holds an earlier run (its .hydra/config.yaml, "
                              "checkpoints or multirun.yaml would be replaced); give a new folder, or leave "
                              f"{option} out for a fresh timestamped one (a resume: ckpt_path=.../last.ckpt "
                              "alone, its checkpoints go on in their own folder)")
    # the folders mkdir makes, deepest first: what run_entry removes again if the command leaves them empty
    Output.created += [p.absolute() for p in takewhile(lambda p: not is_folder(p), (path, *path.parents))]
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
    """Check that every part of `path` fits in a file name of its file system (NAME_MAX, 255 bytes on most).

    Args:
        path: the folder to be created.
        option: the option that set it, for the message.

    Raises:
        ConfigError: a part longer than the file system's limit, in bytes.
    """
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
    """path.is_dir(), False where the path itself is unusable (e.g. a name too long).

    Args:
        path: the path.

    Returns:
        Whether it is an existing folder.
    """
    try:
        return path.is_dir()
    except OSError:
        return False


def resolved(config: DictConfig, key: str) -> str:
    """`key` of the composed config, resolved as run_job will resolve it (${now:} is cached, so it agrees).

    Args:
        config: the composed config, Hydra's node included; set as HydraConfig's, as run_job sets it next.
        key: the dotted key, e.g. hydra.run.dir.

    Returns:
        Its resolved value as text.
    """
    HydraConfig.instance().set_config(config)  # ${hydra:...} resolves against it, as run_job sets it next
    return str(OmegaConf.select(config, key, throw_on_missing=True))


class Output:
    """The output folder this process checked last (a write that fails without a file name is said to be in it),
    that folder again if it was new or empty (what Hydra writes there before the task may be discarded), and the
    folders this command created."""

    folder = "the output folder"
    fresh: Path | None = None
    created: list[Path] = []  # the folders check_output_dir made in this command, deepest first


def check_study_file(config: DictConfig) -> None:
    """Check a search's study file (hparams_search.storage): one it can go on from and no other search holds.

    It is checked (and held) before the sweep's MLflow parent run opens, not when the sweeper starts after it.

    Args:
        config: the composed config of the multirun; without a training.search.JsonStorage there is nothing to do.

    Raises:
        ConfigError: the study file cannot be read as one, or another search holds it (search.JsonStorage).
    """
    storage = OmegaConf.select(config, "hydra.sweeper.storage")
    if isinstance(storage, DictConfig) and storage.get("_target_") == STUDY_FILE:
        from hydra.utils import instantiate  # Optuna comes with the storage: imported by a search only

        instantiate(storage)  # the sweeper's own instance reuses its lock


