"""Shared fixtures: the real A-KIT data, and runs through the real Hydra entry point.

The data is $DVL_DEEPONET_DATA if set, else ../shared/akit beside the repo, else the per-user download
cache (fetched there when the network allows). Every test that needs it carries the marker `data`; without
the data those tests fail with one message saying how to get it, and `-m "not data and not slow"` runs the fast rest.
A session that leaves a new file in the checkout (untracked or ignored; caches and the venv aside) fails: tests
write under tmp_path, never into the source tree.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import mlflow
import pytest
import torch
from filelock import FileLock
from helpers import runs_in
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

from dvl_deeponet import conf
from dvl_deeponet.data.akit import default_root
from dvl_deeponet.data.layout import ENV_ROOT, N_TRAJECTORIES, csv_path
from dvl_deeponet.errors import DataError

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "akit"
DOWNLOAD_TIMEOUT = 10.0  # seconds without data per file: offline, the download fails at once anyway
DATA_MISSING = pytest.StashKey[str]()  # the message of a failed akit_root, for the terminal summary
TREE = pytest.StashKey[set[str] | None]()  # the checkout's untracked and ignored files when the session began
WRITTEN = pytest.StashKey[list[str]]()  # the ones the session added
SCRATCH = {"__pycache__", ".pytest_cache", ".ruff_cache", ".venv"}  # what any run of the tools writes
HOW = (f"set {ENV_ROOT} to an A-KIT copy, or fetch one with `python -m dvl_deeponet.data.download root=DIR` "
       f"and set {ENV_ROOT}=DIR, or deselect these tests with -m \"not data and not slow\"")


def holds_akit(root: Path) -> bool:
    """Whether root has the three CSV files of every trajectory (a cheap check: no parsing)."""
    return all(csv_path(root, i, sensor).is_file()
               for i in range(1, N_TRAJECTORIES + 1) for sensor in ("DVL", "IMU", "GT"))


def find_akit(env: str | None, shared: Path, cache: Path) -> Path:
    """The data folder: env (no fallback when set), else shared, else cache, downloaded into when missing."""
    if env:
        if not holds_akit(Path(env)):
            raise DataError(f"{ENV_ROOT}={env} does not hold the A-KIT data "
                            "(TrajectoryN/{DVL,IMU,GT}_trajectoryN.csv for N = 1..13); " + HOW)
        return Path(env)
    for root in (shared, cache):
        if holds_akit(root):
            return root
    from dvl_deeponet.data.download import download_akit

    try:  # only reached without $DVL_DEEPONET_DATA and ../shared/akit
        return download_akit(cache, timeout=DOWNLOAD_TIMEOUT, progress=False)
    except DataError as err:
        raise DataError(f"no A-KIT data: not in {shared} nor in {cache}, and the download failed "
                        f"({str(err).partition('; ')[0]}); {HOW}") from None


@pytest.hookimpl(tryfirst=True)  # before -m deselects by marker
def pytest_collection_modifyitems(items) -> None:
    """Mark every test that needs the data (akit_root in its fixture closure) with `data`."""
    for item in items:
        if "akit_root" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.data)


@pytest.fixture(scope="session", autouse=True)
def outside_the_checkout(tmp_path_factory) -> None:
    """Every test and fixture runs in a scratch folder, so what a library writes to the working directory (MLflow's
    ./mlruns beside a new SQLite store, Hydra's outputs/) stays out of the checkout (pytest_sessionfinish)."""
    os.chdir(tmp_path_factory.mktemp("cwd"))


def forget_artifact_repos() -> None:
    """Empty MLflow's cache of artifact repositories, which it keeps for the whole process by run (or model) id alone,
    whatever the store: the runs of a copied store (copy_store) have their original's ids."""
    from mlflow.tracking._tracking_service import utils

    utils._artifact_repos_cache.clear()


@pytest.fixture(autouse=True)
def package_loggers_enabled() -> None:
    """Every test starts with the package's loggers enabled. The report's logging config (conf/report.yaml:
    hydra/*_logging: disabled) disables every logger that exists when it is applied: in the report's own process that
    is its choice, in this one (call_main, run_entry) it would hide the package's records from the tests after it."""
    for name, logger in logging.root.manager.loggerDict.items():
        if name.startswith("dvl_deeponet") and isinstance(logger, logging.Logger):
            logger.disabled = False


@pytest.fixture(autouse=True)
def fresh_artifact_repos() -> None:
    """Every test resolves the runs it reads in its own store, the original or a copy of it (forget_artifact_repos)."""
    forget_artifact_repos()


@pytest.fixture(scope="session")
def akit_root(request) -> Path:
    """The A-KIT data folder; a failure (not a skip) with one message when there is none."""
    try:
        return find_akit(os.environ.get(ENV_ROOT), SHARED, default_root())
    except DataError as err:
        message = str(err)
    request.config.stash[DATA_MISSING] = message
    pytest.fail(message, pytrace=False)  # outside the except: no "during handling..." chain in the report


def pytest_terminal_summary(terminalreporter, config) -> None:
    """Say once, at the end, why the data tests failed, and which files the session wrote into the checkout."""
    if message := config.stash.get(DATA_MISSING, None):
        terminalreporter.section("A-KIT data missing", red=True)
        terminalreporter.line(message)
    if written := config.stash.get(WRITTEN, None):
        terminalreporter.section("files written into the source tree", red=True)
        terminalreporter.line(f"the session left {len(written)} new file(s) in {REPO} (tests must write under "
                              "tmp_path; or something else wrote there meanwhile):")
        for path in written[:20]:
            terminalreporter.line(f"  {path}")
        if len(written) > 20:
            terminalreporter.line(f"  ... and {len(written) - 20} more")


def untracked_files(repo: Path) -> set[str] | None:
    """The checkout's untracked and ignored files, caches and the venv left out; None without git."""
    if not (repo / ".git").exists():  # e.g. an unpacked sdist: nothing to compare against
        return None
    try:
        done = subprocess.run(["git", "status", "--porcelain", "-z", "--ignored", "--untracked-files=all", "--",
                               ".", ":(exclude).venv"], cwd=repo, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    paths = {entry[3:] for entry in done.stdout.split("\0") if entry[:3] in ("?? ", "!! ")}
    return {p for p in paths if not SCRATCH & set(p.split("/")) and not p.endswith(".pyc")}


def pytest_sessionstart(session) -> None:
    """Note the checkout's untracked files; the controller only (xdist workers share its tree)."""
    if not hasattr(session.config, "workerinput"):
        session.config.stash[TREE] = untracked_files(REPO)


def pytest_sessionfinish(session) -> None:
    """Fail the session that left new files in the checkout: no test may write into the source tree."""
    before = session.config.stash.get(TREE, None)
    after = untracked_files(REPO) if before is not None else None
    if after is not None and (written := sorted(after - before)):
        session.config.stash[WRITTEN] = written
        if session.exitstatus == pytest.ExitCode.OK:
            session.exitstatus = pytest.ExitCode.TESTS_FAILED


def shared_tmp(tmp_path_factory) -> Path:
    """The folder every xdist worker of this session shares: the one above each worker's basetemp (popen-gwN), the
    basetemp itself without xdist."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def built_once(folder: Path, build: Callable[[Path], dict]) -> dict:
    """build(folder)'s result, built into the new folder by the first worker of the session that asks, read by the
    others (a file lock beside the folder; the result is JSON). A build that failed is not tried again."""
    done, failed = folder.with_name(f"{folder.name}.json"), folder.with_name(f"{folder.name}.failed")
    with FileLock(folder.with_name(f"{folder.name}.lock")):
        if failed.is_file():
            pytest.fail(failed.read_text(), pytrace=False)
        if done.is_file():
            return json.loads(done.read_text())
        folder.mkdir()
        try:
            result = build(folder)
        except BaseException as err:
            failed.write_text(f"building {folder} failed ({type(err).__name__}); the first test that needed it says "
                              "why")
            raise
        done.write_text(json.dumps(result))
        return result


@pytest.fixture(scope="session")
def parse_cache(tmp_path_factory) -> Path:
    """The session's parse cache, one for every xdist worker: an entry is written atomically (cache.write_atomic)."""
    folder = shared_tmp(tmp_path_factory) / "parse-cache"
    folder.mkdir(mode=0o700, exist_ok=True)  # private, else the loader distrusts it (cache.cache_distrust)
    return folder


@pytest.fixture
def compose_cfg(akit_root, parse_cache):
    """hydra.compose of the real (packaged) config, with the data read from akit_root."""

    def _compose(*overrides: str):
        GlobalHydra.instance().clear()
        with initialize_config_module(config_module=conf.CONFIG_MODULE, version_base="1.3"):
            return compose("config", overrides=[f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                                                *overrides], return_hydra_config=True)

    return _compose


def call_main(argv: list[str], main=None) -> int:
    """Call a Hydra entry point (default: dvl_deeponet.run) in-process with argv; its exit code (0 on return)."""
    if main is None:
        from dvl_deeponet.run import main
    GlobalHydra.instance().clear()
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(sys, "argv", argv)
            main()
        return 0
    except SystemExit as exc:
        return exc.code
    finally:
        GlobalHydra.instance().clear()
        if mlflow.active_run():
            mlflow.end_run()


@pytest.fixture
def run_cli(akit_root, parse_cache, tmp_path, monkeypatch):
    """Run `python -m dvl_deeponet.run OVERRIDES` in-process (short training), into a temporary MLflow store.

    Returns (exit code, tracking uri); the code is 0 when the run returned normally. draws: data.drift_draws, one
    where the config has five, since every redraw of the noise adds to a finished run's time; a test of the drift
    score itself gives its own, or None for the config's.
    """
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    monkeypatch.chdir(tmp_path)  # MLflow puts a SQLite store's artifacts in ./mlruns

    def _run(*overrides: str, epochs: int = 2, draws: int | None = 1):
        flags = [o for o in overrides if o.startswith("-")]  # e.g. -m: argparse wants flags before overrides
        overrides = [o for o in overrides if not o.startswith("-")]
        argv = ["dvl_deeponet.run", *flags, f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp_path}/outputs",
                f"hydra.sweep.dir={tmp_path}/multirun", f"trainer.max_epochs={epochs}",
                "trainer.enable_progress_bar=false", *quick_drift(draws), *overrides]
        return call_main(argv), uri

    return _run


def quick_drift(draws: int | None) -> list[str]:
    """The override of data.drift_draws a test run takes (none for None: the config's K draws)."""
    return [] if draws is None else [f"data.drift_draws={draws}"]


def one_epoch_store(akit_root: Path, parse_cache: Path, tmp: Path,
                    runs: dict[str, list[str]]) -> tuple[str, dict[str, str], Path]:
    """1-epoch runs of the entry point (one torch thread, one drift draw), one per {name: overrides}, into
    sqlite:///tmp/mlflow.db: (uri, {name: run id}, tmp)."""
    torch.set_num_threads(1)
    uri, ids = f"sqlite:///{tmp}/mlflow.db", {}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp)  # MLflow's default artifact root is ./mlruns: keep the artifacts out of the repository
        for name, overrides in runs.items():
            assert call_main(["dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={parse_cache}",
                              f"logger.mlflow.tracking_uri={uri}", f"hydra.run.dir={tmp}/{name}",
                              "trainer.max_epochs=1", "trainer.enable_progress_bar=false", *quick_drift(1),
                              *overrides]) == 0
            ids[name] = runs_in(uri)[-1].info.run_id  # the newest run: this one
    return uri, ids, tmp


# The runs many modules read: DeepONet-I (and its seed 1, an ensemble with it), DeepONet-III, LS on variants I and
# II, 1 epoch on S1 each.
CANONICAL_RUNS = {"I": ["variant=I"], "I-seed1": ["variant=I", "seed=1"], "III": ["variant=III"], "ls": ["model=ls"],
                  "ls-II": ["model=ls", "variant=II"]}


def store_files(folder: Path) -> list[str]:
    """The files under a store's folder (its database, artifacts and run folders), relative, sorted."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="session")
def canonical_store(akit_root, parse_cache, tmp_path_factory):
    """CANONICAL_RUNS in one store, trained once for the session by the first xdist worker that asks and read by
    all: (uri, {name: run id}, folder). Read-only: a test that adds a run, an artifact or a file takes its own
    copy_store. A session whose tests changed it fails at its end."""
    folder = shared_tmp(tmp_path_factory) / "canonical-store"

    def build(folder: Path) -> dict:
        _, ids, _ = one_epoch_store(akit_root, parse_cache, folder, CANONICAL_RUNS)
        return {"ids": ids, "files": store_files(folder)}

    built = built_once(folder, build)
    uri = f"sqlite:///{folder}/mlflow.db"
    yield uri, built["ids"], folder
    changed = sorted(set(store_files(folder)) ^ set(built["files"]))
    runs = sorted(r.info.run_id for r in runs_in(uri))
    assert not changed and runs == sorted(built["ids"].values()), (
        f"a test wrote into the shared canonical_store ({len(runs)} runs; files added or removed: {changed[:10]}): "
        "take copy_store(canonical_store, folder) to change a store")


def subset(store: tuple[str, dict[str, str], Path], names: Iterable[str] | Mapping[str, str]):
    """The store with only the runs `names` listed (the others stay in it); {name: the store's name} renames them."""
    uri, ids, folder = store
    names = names if isinstance(names, Mapping) else {name: name for name in names}
    return uri, {name: ids[theirs] for name, theirs in names.items()}, folder


def copy_store(store: tuple[str, dict[str, str], Path], folder: Path) -> tuple[str, dict[str, str], Path]:
    """A copy of the store (uri, {name: run id}, folder) in the empty folder, a store of its own: its database's
    artifact locations (absolute paths into the first folder) point into the copy, so the copy's artifacts are the
    ones read and changed, and a new run's land there too (forget_artifact_repos). Its runs' logged configs still
    name the first store, as those of run folders copied elsewhere do."""
    _, ids, source = store
    shutil.copytree(source, folder, dirs_exist_ok=True)
    old, new = f"{source}/", f"{folder}/"
    with sqlite3.connect(folder / "mlflow.db") as db:
        tables = [row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        for table in tables:
            for column in (row[1] for row in db.execute(f'PRAGMA table_info("{table}")')
                           if any(t in row[2].upper() for t in ("CHAR", "TEXT", "CLOB"))):
                db.execute(f'UPDATE "{table}" SET "{column}" = replace("{column}", ?, ?) WHERE instr("{column}", ?)',
                           (old, new, old))
    db.close()
    forget_artifact_repos()
    return f"sqlite:///{folder}/mlflow.db", dict(ids), folder
