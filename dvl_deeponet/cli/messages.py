"""A user's fault as the one line that says what to fix: every library error the commands meet (Hydra's composition,
OmegaConf's types, a refused write, a UserError anywhere in the chain) is mapped here and nowhere else."""

from __future__ import annotations

import errno
import re

from hydra.errors import HydraException, InstantiationException, MissingConfigException, OverrideParseException
from omegaconf.errors import OmegaConfBaseException, ValidationError

from ..errors import UserError, causes
from .extras import missing_extra_message
from .folders import Output

# A write refused by the system: a full disk or quota, a read-only or unsuitable folder, a name too long.
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR,
                errno.EEXIST, errno.ENAMETOOLONG, errno.EISDIR}


OUTPUT_OPTIONS = "hydra.run.dir (hydra.sweep.dir with -m)"


# OmegaConf's words for a value its schema's type refuses -> what the key expects (schema.py gives the types).
TYPE_HINTS = (("converted to Integer", "a whole number"), ("converted to Float", "a number"),
              ("not a valid bool", "true or false"), ("is not a ListConfig, list or tuple", "a list, e.g. [1,2]"),
              ("is not a subclass of", "a group of options (set one of its keys, {key}.KEY=value)"),
              ("is not Optional", "a value (it may not be null)"), ("converted to String", "a text"))


SYNTAX = ("overrides are key=value (a new key: +key=value); quote a value with spaces or brackets, "
          "e.g. data.root='/my data'")


def user_message(err: BaseException) -> str | None:
    """The one line that tells the user what to fix.

    Args:
        err: the exception a command raised.

    Returns:
        The message of a UserError anywhere in its chain, of an extra of the install that is missing (cli.extras),
        of Hydra's or OmegaConf's composition error, of a write the system refused, or of a malformed override; None
        for an error that is no user's (a bug).
    """
    # a UserError anywhere in the chain (e.g. inside Hydra's instantiate) is the cause
    if user := next((e for e in causes(err) if isinstance(e, UserError)), None):
        return str(user)
    if extra := missing_extra_message(err):  # e.g. Hydra's "Could not load 'hydra/launcher/submitit_slurm'"
        return extra
    if isinstance(err, (HydraException, OmegaConfBaseException)):
        return hydra_message(err)
    if isinstance(err, OSError) and err.errno in WRITE_ERRNOS:
        return write_message(err)
    if isinstance(err, ValueError) and from_hydra(err):  # e.g. an override `=5`
        return f"the command line: {first_line(err)}; {SYNTAX}"
    return None


def hydra_message(err: BaseException) -> str:
    """Hydra's composition error in one line: which override or option, and what to do.

    Args:
        err: a HydraException or OmegaConf error raised while composing the config.

    Returns:
        The message, e.g. an unknown option of a group with the group's options, or a misspelt key.
    """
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
    """An override of the wrong type for its schema (config/schema.py) in one line: what the key expects.

    Args:
        override: the override as given (key=value).
        err: OmegaConf's ValidationError for it.

    Returns:
        "key=value: expected ... (OmegaConf's words)", or the override and OmegaConf's words alone when TYPE_HINTS
        has no hint for them.
    """
    said = first_line(err)
    expected = next((what for hint, what in TYPE_HINTS if hint in said), None)
    key = override.split("=", 1)[0]
    return f"{override}: expected {expected.format(key=key)} ({said})" if expected else f"{override}: {said}"


def write_message(err: OSError) -> str:
    """A refused write in one line: the file, why, and which option puts the outputs elsewhere.

    Args:
        err: the OSError of the write (its errno one of WRITE_ERRNOS).

    Returns:
        The message; a write without a file name is said to be in the output folder checked last.
    """
    if err.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        todo = f"free space there, or write the outputs elsewhere with {OUTPUT_OPTIONS}"
    elif err.errno == errno.ENAMETOOLONG:
        todo = f"shorten the run name (logger.mlflow.run_name) or give a shorter {OUTPUT_OPTIONS}"
    else:
        todo = f"give a folder that can be written with {OUTPUT_OPTIONS}"
    where = err.filename2 or err.filename  # a copy's destination, else the file
    return f"cannot write {where or f'in {Output.folder}'} ({err.strerror}); {todo}"


def from_hydra(err: BaseException) -> bool:
    """Whether `err` was raised inside Hydra or OmegaConf (composing the config), not in this package's code.

    Args:
        err: the exception.

    Returns:
        True when the innermost frame of its traceback is in a hydra or omegaconf module.
    """
    tb = err.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    name = tb.tb_frame.f_globals.get("__name__", "") if tb is not None else ""
    return name.split(".")[0] in ("hydra", "omegaconf")


def lines(err: BaseException) -> str:
    """An exception's message on one line, without Hydra's pointers to its documentation and search path.

    Args:
        err: the exception.

    Returns:
        Its non-blank lines, stripped and joined by '; ', up to a "See https://" or "Config search path" line.
    """
    kept = []
    for line in str(err).splitlines():
        if line.startswith(("See https://", "Config search path")):
            break
        if line.strip():
            kept.append(line.strip())
    return "; ".join(kept)


def first_line(err: BaseException) -> str:
    """The first line of an exception's message.

    Args:
        err: the exception.

    Returns:
        The message's first line; its type's name when the message is empty.
    """
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__
