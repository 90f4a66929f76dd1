"""The MLflow store that runs and reports write to: its URI, a server probe, its creation, the code's commit,
and the runs whose process died. No torch or Lightning here: the report command imports it too.

A run whose process died without ending it (kill -9, out of memory, a reboot) stays RUNNING in the store;
each run records which process runs it (host, pid, the pid's start time), and the next run or sweep on the
same host marks such runs KILLED. Runs of other hosts are left alone: their processes cannot be seen from here.

A store that fails (a tracking server that hangs, answers 5xx, slowly or not at all, a locked, broken or read-only
SQLite file or artifact folder, a full disk) ends the entry point with one line (StoreError, from `faults`). Every
HTTP call to a server is bounded twice: each read and the retries by MLflow's own variables, and the whole call
(connecting, sending, every byte of the answer, retries included) by a deadline of its own (DEADLINE_ENV,
`bound_http_calls`): a server that answers a byte at a time passes every per-read bound. A user raises either
(HTTP_BOUNDS) on a slow network.
"""

from __future__ import annotations

import errno
import logging
import os
import re
import socket
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path
from urllib.parse import urlparse

import mlflow
import requests  # MLflow's HTTP client
from filelock import FileLock
from mlflow.environment_variables import MLFLOW_TRACKING_INSECURE_TLS, MLFLOW_TRACKING_SERVER_CERT_PATH
from mlflow.tracking import MlflowClient
from mlflow.tracking.context.registry import resolve_tags
from mlflow.utils.git_utils import get_git_commit
from omegaconf import DictConfig
from sqlalchemy.engine import make_url

from ..config.files import not_a_regular_file
from ..errors import ConfigError, UserError, causes
from .deadline import DEADLINE_ENV, DEFAULT_DEADLINE_S, DeadlineExceeded, bound_http_calls, check_deadline, deadline

log = logging.getLogger(__name__)
PROBE_TIMEOUT_S = 3.0
# The bounds on a call to a tracking server. MLflow's defaults (120 s a read, 7 retries with backoff 2) make a dead
# server fail a call in ~4 min and a hung one in ~16: here ~41 s at most (20 s, twice, 1 s between). They bound
# each read, not the call: a server that sends a byte every few seconds would hold a call for ever, so the
# deadline bounds the whole call; at 45 s it leaves MLflow's own bounds to fail a dead or hung server and cuts only
# an answer that comes too slowly. A user on a slow network raises them by setting these variables, which are read
# at each call.
HTTP_BOUNDS = {"MLFLOW_HTTP_REQUEST_TIMEOUT": "20", "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1",
               "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1", DEADLINE_ENV: DEFAULT_DEADLINE_S}
# While a broken-off run is being ended: one short try, then the next run marks it (end_dead_runs).
ENDING_BOUNDS = {"MLFLOW_HTTP_REQUEST_TIMEOUT": "3", "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", DEADLINE_ENV: "3"}

KILLED_REASON = "killed_reason"  # tag: why a run ended KILLED
# MLflow 3's UI opens an experiment of this kind on its training runs (else on its GenAI tracing pages).
KIND = {"mlflow.experimentKind": "custom_model_development"}


def _not_sqlite_tracebacks(record: logging.LogRecord) -> bool:
    """False for MLflow's log of a failed SQLite statement (with its traceback): the entry point says it in a line.
    A filter, not a level: a logging.config.dictConfig of the `mlflow` logger resets its children's levels."""
    return not str(record.msg).startswith("SQLAlchemy database error")


def configure_mlflow() -> None:
    """What every command (run, sweep, report, predict, export, the MLflow model) sets before its first MLflow
    call: HTTP_BOUNDS where the user set none, the deadline on every HTTP call (bound_http_calls), no progress bar
    per artifact read (noise in a log; stderr kept for errors), MLflow's SQLite tracebacks out of the log. Once or
    many times alike."""
    for name, value in HTTP_BOUNDS.items():
        os.environ.setdefault(name, value)
    check_deadline(os.environ[DEADLINE_ENV])
    bound_http_calls()
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    logging.getLogger("mlflow.store.db.utils").addFilter(_not_sqlite_tracebacks)  # a filter is added once


def tracking_uri(cfg: DictConfig) -> str:
    """The store a run logs to: logger.mlflow.tracking_uri, else MLflow's default."""
    return cfg.logger.mlflow.tracking_uri or mlflow.get_tracking_uri()


def check_existing_store(uri: str) -> None:
    """A store to read runs from must exist: MLflow would silently create an empty one there (and find no runs)."""
    parsed = urlparse(uri)
    if parsed.scheme == "sqlite":
        database = make_url(uri).database
        if database and database != ":memory:":
            path = Path(database)
            if kind := not_a_regular_file(path):
                what = f"{path} is {kind}, not a store file"
            elif not path.is_file():
                what = f"{path.resolve()} does not exist"
            else:
                return
            raise ConfigError(f"tracking_uri={uri}: no MLflow store there ({what}; give the store the runs were "
                              "logged to, e.g. tracking_uri=sqlite:///path/to/mlflow.db)")
    elif parsed.scheme in ("", "file") and not Path(parsed.path or uri).exists():
        raise ConfigError(f"tracking_uri={uri}: no MLflow store there (no such folder)")


def check_tracking_server(uri: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Fail in seconds when an http(s) tracking server does not answer: MLflow itself retries for minutes. Through
    requests, as MLflow calls it (its proxies, certificates), and within `timeout_s` in all (a deadline)."""
    if not uri.startswith(("http://", "https://")):
        return
    bound_http_calls()
    verify = False if MLFLOW_TRACKING_INSECURE_TLS.get() else (MLFLOW_TRACKING_SERVER_CERT_PATH.get() or True)
    try:
        with deadline(timeout_s):
            answer = requests.get(f"{uri.rstrip('/')}/health", timeout=timeout_s, verify=verify)
        answer.close()
    except (OSError, ValueError, DeadlineExceeded) as err:  # requests' errors are OSErrors
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: no MLflow tracking server answers "
                          f"({reason(err)})") from None
    if answer.status_code >= 500:  # MLflow would retry it for minutes
        raise ConfigError(f"logger.mlflow.tracking_uri={uri}: the tracking server answers {answer.status_code} "
                          f"{answer.reason} (see its log)")
    # else a server answered (e.g. 401 before authentication): MLflow takes it from here


class StoreError(UserError):
    """The MLflow store cannot be used: a tracking server that does not answer, a locked or broken SQLite file,
    a full disk. The message names the store, what went wrong and what to do."""


# What to do about a fault, by words of its message (SQLite's, the HTTP client's through MLflow, the deadline's);
# {option} is the option that names the store.
ADVICE = (
    (("database is locked",), "another process holds the store's lock: wait for it to end, or log to another store "
                              "with {option}"),
    (("file is not a database", "malformed", "no such table", "not a database"),
     "it is not an intact MLflow SQLite store: give another store with {option}, or restore the file from a copy"),
    (("readonly", "read-only", "unable to open", "permission denied", "operation not permitted"),
     "the store (its database file, its folder or its artifact folder) cannot be written: make it writable, or "
     "log to another store with {option}"),
    (("disk is full", "no space left", "file too large", "disk quota", "disk i/o error"),
     "the disk under the store is full (or failing): free space, or log to another store with {option}"),
    (("within its deadline",), "the tracking server answers too slowly or not in full: check it and the network "
                               f"(on a slow network raise {DEADLINE_ENV}, the seconds one call may take in all)"),
    (("api request to",), "check that the tracking server runs and answers (on a slow network raise "
                          "MLFLOW_HTTP_REQUEST_TIMEOUT and MLFLOW_HTTP_REQUEST_MAX_RETRIES)"),
)
# MLflow's messages of a store call that failed (the cause is inside the text, not chained: its writer thread)
STORE_MESSAGES = ("API request to", "The following failures occurred while performing one or more async logging")
# An OSError of a write the system refused in the store's own code (MLflow's, SQLAlchemy's, its file lock): a full
# disk, a read-only one, a file or folder that may not be written. Elsewhere such a write is of the run's outputs
# (cli.messages.write_message, whose advice is the output folder).
STORE_OS_ERRORS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)
STORE_PACKAGES = ("mlflow", "sqlalchemy", "filelock")
STORE_OPTION = "logger.mlflow.tracking_uri"  # the option of a run's store (the report's is tracking_uri)


def fault(err: BaseException) -> str | None:
    """What to do about err when it is a fault of the store (see ADVICE; {option} left in), else None (a bug:
    its traceback)."""
    from sqlalchemy.exc import SQLAlchemyError

    chain = list(causes(err))
    stored = any(isinstance(e, (SQLAlchemyError, sqlite3.Error, DeadlineExceeded))
                 or str(e).startswith(STORE_MESSAGES)
                 or (isinstance(e, OSError) and e.errno in STORE_OS_ERRORS and raised_in_store(e)) for e in chain)
    if not stored:
        return None
    text = " ".join(str(e) for e in chain).lower()
    return next((advice for words, advice in ADVICE if any(w in text for w in words)), "check the store")


def raised_in_store(err: BaseException) -> bool:
    """Whether `err` passed through the store's code (MLflow's store or artifact writes, SQLAlchemy, the store's
    file lock), not only through this package's own writes (a checkpoint on a full disk under the outputs is
    cli.messages.write_message's, not the store's)."""
    tb = err.__traceback__
    while tb is not None:
        if tb.tb_frame.f_globals.get("__name__", "").split(".")[0] in STORE_PACKAGES:
            return True
        tb = tb.tb_next
    return False


def reason(err: BaseException) -> str:
    """The first line of what went wrong: a missed deadline's own words, else the innermost message of err (SQLite's
    or the HTTP client's)."""
    chain = list(causes(err))
    inner = next((e for e in chain if isinstance(e, DeadlineExceeded)), chain[-1])
    text = str(inner).strip() or type(inner).__name__
    text = re.sub(r"^The following failures occurred.*?\[\w+\(['\"]", "", text)  # an async write: its own words
    return text.splitlines()[0][:300]


@contextmanager
def faults(uri: str, option: str = STORE_OPTION) -> Iterator[None]:
    """Within: a fault of the store at `uri` ends in a StoreError (one line: the store, the fault, what to do;
    `option` is the option that gives the store, named in the advice)."""
    try:
        yield
    except UserError:
        raise
    except Exception as err:
        advice = fault(err)
        if advice is None:
            raise
        raise StoreError(f"MLflow store {uri}: {reason(err)}; {advice.format(option=option)}") from err


@contextmanager
def ending() -> Iterator[None]:
    """Within: MLflow's calls to a tracking server get one short try (ENDING_BOUNDS), while a run breaks off."""
    # Only these variables are set back: unittest.mock.patch.dict would clear the whole environment and refill
    # it on exit, while MLflow's background writer thread may be reading it.
    before = {name: os.environ.get(name) for name in ENDING_BOUNDS}
    os.environ.update(ENDING_BOUNDS)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def git_commit() -> str:
    """The commit of the code that ran (MLflow's own lookup), or 'unknown' outside a git checkout."""
    return get_git_commit(Path(__file__).parent) or "unknown"


def prepare_store(uri: str, experiment_name: str, tags: dict[str, str] | None = None) -> str:
    """Create the store and the experiment (if new) before any run; the experiment's id. `tags` (its description,
    its runs view: ui.py) are set where the experiment lacks them, so that an older store gets them too and a
    description edited in the UI stays. Its callers turn a fault of the store into a StoreError (`faults`)."""
    tags = tags or {}
    with store_lock(uri):
        client = MlflowClient(uri)
        experiment = client.get_experiment_by_name(experiment_name)  # the first use creates a new store
        if experiment is None:
            return client.create_experiment(experiment_name, tags=KIND | tags)
        for key, value in tags.items():
            if key not in experiment.tags:
                client.set_experiment_tag(experiment.experiment_id, key, value)
        return experiment.experiment_id


_warming: dict[str, threading.Thread] = {}  # SQLite stores being opened in the background (warm_store)


def warm_store(uri: str) -> None:
    """Begin opening an existing SQLite store in a thread of its own, while the run's data loads: MLflow's engine
    and schema check take 0.5-3 s, and MLflow keeps the store it opened for every later call on the URI.

    Reads only: a store that does not exist yet is created by the run itself (prepare_store, under its lock), and
    none is created for a run that fails on its data first. A fault here is left to the run's own opening, which
    meets it again and ends in its one line (`faults`). A tracking server needs no warming.
    """
    database = make_url(uri).database if uri.startswith("sqlite:") else None
    if not database or not Path(database).is_file() or uri in _warming:
        return

    def open_store() -> None:
        try:
            MlflowClient(uri).search_experiments(max_results=1)
        except Exception:  # the run's own opening meets it again, and says it
            pass

    _warming[uri] = threading.Thread(target=open_store, name="mlflow-store", daemon=True)
    _warming[uri].start()


def warmed(uri: str) -> None:
    """Wait for the background opening of `uri` (warm_store), if one was begun: the run then uses what it opened."""
    thread = _warming.pop(uri, None)
    if thread is not None:
        thread.join()


def start_run(experiment_id: str, started: float, run_name: str, tags: dict[str, str]) -> mlflow.ActiveRun:
    """mlflow.start_run of a run that began at `started` (time.time()), so that MLflow's duration counts the whole
    command or job and not only its logging: start_run takes no start time, so the run is created first, with the
    tags start_run would add (user, source, git commit; `tags` win)."""
    created = MlflowClient().create_run(experiment_id, start_time=int(1000 * started), tags=resolve_tags(tags),
                                        run_name=run_name)
    mlflow.set_experiment(experiment_id=experiment_id)  # start_run(run_id) refuses a run of another active one
    return mlflow.start_run(run_id=created.info.run_id)


def store_lock(uri: str) -> FileLock | nullcontext:
    """One process at a time creates a SQLite store: MLflow's schema migrations, run by several processes at once
    on a new file, break it (table _alembic_tmp_... already exists). Once it exists, SQLite serialises writers
    itself (MLflow waits up to 20 s for its lock). Servers and other databases need no lock here."""
    database = make_url(uri).database if uri.startswith("sqlite:") else None
    if not database or database == ":memory:":
        return nullcontext()
    return FileLock(f"{database}.lock")  # its folder exists: config.files.check_tracking_uri, before any store is used


# ---------------------------------------------------------------- runs whose process died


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
