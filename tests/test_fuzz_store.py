"""Seeded fuzz of the MLflow store under faults: the real entry points (`python -m dvl_deeponet.run`, 1 epoch,
and `python -m dvl_deeponet.report`) as processes, on a store that is broken, locked, read-only, on a full disk,
or behind a tracking server that hangs, answers 500 or dies after a random number of requests.

Every case ends within BOUND_S with either one `error:` line and exit status 2, or a correct result (exit 0, a
FINISHED run whose metrics are finite and plausible); never a traceback or a hang. Afterwards, where the store
can be read, no run is FINISHED with bad numbers, and none stays RUNNING once the next run would have looked
(store.end_dead_runs). The faults are real: bytes on disk, a second SQLite connection's lock, the immutable
flag (or permission bits when not root), RLIMIT_FSIZE in the child, a local HTTP proxy in front of a real
`mlflow server` (test_server's fixture, so those cases are marked `server`).
"""

from __future__ import annotations

import http.client
import http.server
import math
import os
import random
import resource
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import one_epoch_store, quick_drift
from helpers import forward
from mlflow.tracking import MlflowClient
from test_server import tracking_server  # noqa: F401 (the fixture: a real `mlflow server` on a free port)

from dvl_deeponet.config.checks import MAX_VELOCITY_ERROR
from dvl_deeponet.tracking import store

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

SEED = 25
CASES = 8  # SQLite faults: each once on a run (empty: on the report), then random ones on the report
SERVER_CASES = 4  # tracking-server faults after a random number of requests
BOUND_S = 120.0  # a case ends in this (a locked store waits MLflow's 20 s SQLite busy timeout once)
STOP_S = 30.0  # SIGTERM during a hung tracking call ends the process in this
HANG_S = 60.0  # a hung proxy request is answered (closed) after this at most
# A user's own (shorter) bound on each HTTP call to a hanging server, as docs/troubleshooting.md says; 500s and a
# dead server are failed by the framework's own bounds (store.HTTP_BOUNDS), not these.
HANG_ENV = {"MLFLOW_HTTP_REQUEST_TIMEOUT": "3", "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0"}


# ---------------------------------------------------------------- the entry points, as processes


def entry(kind: str, uri: str, tmp: Path, akit_root: Path, cache: Path, experiment: str = "dvl-deeponet") -> list[str]:
    """The command line of a run (1 epoch) or of a report, into or from the store `uri`."""
    if kind == "run":
        return [sys.executable, "-m", "dvl_deeponet.run", f"data.root={akit_root}", f"data.cache_dir={cache}",
                f"logger.mlflow.tracking_uri={uri}", f"logger.mlflow.experiment_name={experiment}",
                f"hydra.run.dir={tmp}/outputs", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
                "threads=1", *quick_drift(1)]
    return [sys.executable, "-m", "dvl_deeponet.report", f"tracking_uri={uri}", f"experiment_name={experiment}",
            f"out_dir={tmp}/report", f"data_root={akit_root}", f"cache_dir={cache}"]


def start(command: list[str], tmp: Path, env: dict[str, str] | None = None, limit: int | None = None):
    """Start `command` in tmp in a session of its own; RLIMIT_FSIZE `limit` bytes: a disk full at that size."""
    def preexec() -> None:
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # past it a write fails: EFBIG

    clean = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    return subprocess.Popen(command, cwd=tmp, env=clean | (env or {}), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=preexec)


def finish(proc: subprocess.Popen, what: str, bound: float = BOUND_S) -> tuple[int, str, str, float]:
    """(exit status, stdout, stderr, seconds) of proc; fails the test when it runs past `bound`."""
    begun = time.monotonic()
    try:
        out, err = proc.communicate(timeout=bound)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{what}: still running after {bound:.0f} s (a hang):\n{err[-3000:]}", pytrace=False)
    code = proc.returncode
    return (128 - code if code < 0 else code), out, err, time.monotonic() - begun


def assert_one_line_or_result(what: str, kind: str, code: int, out: str, err: str) -> None:
    """One `error:` line and exit 2, or (a run) exit 0; never a traceback."""
    print(f"{what}: exit {code}", *[line for line in err.splitlines() if line.startswith("error: ")])  # with -rP
    assert "Traceback" not in out + err, f"{what}: a traceback\n{err[-4000:]}"
    if code == 0 and kind == "run":
        return
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert code == 2 and len(errors) == 1, f"{what}: exit {code}, error lines {errors}\n{err[-3000:]}"


def assert_store_left_right(what: str, uri: str, code: int, kind: str, before: frozenset[str] = frozenset()) -> None:
    """Where the store can be read: FINISHED runs only after exit 0, each finite and plausible; a run left
    RUNNING is found dead by the next run (end_dead_runs) and ends KILLED. `before`: the runs there already."""
    try:
        client = MlflowClient(uri)
        runs = client.search_runs([e.experiment_id for e in client.search_experiments()], max_results=1000)
    except Exception:
        return  # the fault is still there (garbage, a directory, ...): nothing in it to judge
    runs = [r for r in runs if r.info.run_id not in before]
    trained = [r for r in runs if r.data.tags.get("study") != "report"]
    finished = [r for r in trained if r.info.status == "FINISHED"]
    if kind == "run" and code != 0:
        assert not finished, f"{what}: exit {code} but a FINISHED run"
    for run in finished:
        assert "test/vrmse" in run.data.metrics, f"{what}: FINISHED without test/vrmse"
        for key, value in run.data.metrics.items():
            assert math.isfinite(value), f"{what}: FINISHED with {key}={value}"
            if key.endswith("/vrmse"):
                assert 0 <= value < MAX_VELOCITY_ERROR, f"{what}: FINISHED with {key}={value}"
    if any(r.info.status == "RUNNING" for r in runs):
        store.end_dead_runs(client)
        still = [r.info.run_name for r in runs if client.get_run(r.info.run_id).info.status == "RUNNING"]
        assert not still, f"{what}: runs left RUNNING that the next run does not mark: {still}"


# ---------------------------------------------------------------- SQLite faults


@pytest.fixture(scope="module")
def real_store(akit_root, parse_cache, tmp_path_factory) -> Path:
    """A real store holding one 1-epoch run: what a truncated copy is cut from, and a full disk grows."""
    uri, _, tmp = one_epoch_store(akit_root, parse_cache, tmp_path_factory.mktemp("real-store"),
                                  {"ls": ["model=ls"]})
    return tmp / "mlflow.db"


def garbage(rng: random.Random, path: Path, real: Path) -> None:
    head = b"SQLite format 3\x00" if rng.random() < 0.5 else b""  # a header alone does not make a database
    path.write_bytes(head + rng.randbytes(rng.randint(1, 65536)))


def empty(rng: random.Random, path: Path, real: Path) -> None:
    path.write_bytes(b"")  # SQLite takes an empty file for a new database: a correct result may follow


def directory(rng: random.Random, path: Path, real: Path) -> None:
    path.mkdir()


def truncated(rng: random.Random, path: Path, real: Path) -> None:
    data = real.read_bytes()
    path.write_bytes(data[:rng.randint(1, len(data) - 1)])


def locked(rng: random.Random, path: Path, real: Path):
    """A copy of the real store that another connection holds an exclusive lock on while the case runs."""
    shutil.copyfile(real, path)
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    return holder.close


def read_only(rng: random.Random, path: Path, real: Path):
    """A copy of the real store that cannot be written, or (half the cases) whose folder cannot be."""
    shutil.copyfile(real, path)
    return unwritable(path if rng.random() < 0.5 else path.parent)


def unwritable(path: Path):
    """Make `path` unwritable, even for root (the immutable flag; else permission bits); its undoing."""
    if os.geteuid() == 0:
        if subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode != 0:
            pytest.skip(f"no immutable flag on {path}'s file system: a root process can write any file")
        return lambda: subprocess.run(["chattr", "-i", str(path)], check=True)
    mode = path.stat().st_mode
    path.chmod(0o555 if path.is_dir() else 0o444)
    return lambda: path.chmod(mode)


def full_disk(rng: random.Random, path: Path, real: Path):
    """A new store, or a copy of the real one, on a 'disk' that fills at a random size (RLIMIT_FSIZE)."""
    if rng.random() < 0.5:
        shutil.copyfile(real, path)
    return rng.choice([16_384, 262_144, real.stat().st_size + rng.randint(0, 262_144)])


FAULTS = [garbage, empty, directory, truncated, locked, read_only, full_disk]


def sqlite_cases() -> list[tuple[int, str, str]]:
    """(case, fault, entry point): every fault once on a run (an empty file, which SQLite takes for a new store, on
    the report only: on a run it is a whole 1-epoch training), then random ones on the report; seeded."""
    rng = random.Random(SEED)
    names = [f.__name__ for f in FAULTS]
    cases = [(fault, "run") for fault in names if fault != "empty"] + [("empty", "report")]
    cases += [(rng.choice(names), "report") for _ in range(CASES - len(cases))]
    return [(i, fault, kind) for i, (fault, kind) in enumerate(cases[:CASES])]


@pytest.mark.parametrize(("case", "fault", "kind"), sqlite_cases())
def test_a_sqlite_store_fault_is_one_line_or_a_correct_result(case, fault, kind, real_store, akit_root,
                                                              parse_cache, tmp_path):
    rng = random.Random(f"{SEED}-{case}")
    folder = tmp_path / "store"
    folder.mkdir()
    path = folder / "mlflow.db"
    made = next(f for f in FAULTS if f.__name__ == fault)(rng, path, real_store)
    limit = made if isinstance(made, int) else None
    undo = made if callable(made) else (lambda: None)
    uri, what = f"sqlite:///{path}", f"case {case}: {fault} store, {kind}"
    what += f", files up to {limit} B" if limit else ""
    try:
        proc = start(entry(kind, uri, tmp_path, akit_root, parse_cache), tmp_path, limit=limit)
        code, out, err, took = finish(proc, what)
        print(f"{what}: {took:.1f} s")
    finally:
        undo()
    assert_one_line_or_result(what, kind, code, out, err)
    if code == 2:
        assert str(folder) in err or "store" in err, f"{what}: the error does not name the store: {err[-500:]}"
    if path.is_file() and fault != "garbage" and fault != "truncated":
        assert_store_left_right(what, uri, code, kind, run_ids(real_store))


def run_ids(path: Path) -> frozenset[str]:
    """The runs of the store file `path`."""
    with sqlite3.connect(path) as db:
        return frozenset(row[0] for row in db.execute("SELECT run_uuid FROM runs"))


def test_the_report_on_a_missing_store_creates_none(akit_root, parse_cache, tmp_path):
    path = tmp_path / "typo" / "mlflow.db"
    (tmp_path / "typo").mkdir()
    code, out, err, _ = finish(start(entry("report", f"sqlite:///{path}", tmp_path, akit_root, parse_cache),
                                     tmp_path), "report on a missing store")
    assert_one_line_or_result("report on a missing store", "report", code, out, err)
    assert code == 2 and f"{path} does not exist" in err
    assert not path.exists()


# ---------------------------------------------------------------- tracking-server faults


class FaultyProxy(http.server.ThreadingHTTPServer):
    """An HTTP proxy on 127.0.0.1 in front of a real tracking server that, after `healthy` requests (counting
    those whose path holds `only`, if given), hangs every request (accepts and never answers), answers 500, or
    dies (stops listening and drops its connections)."""

    daemon_threads = True

    def __init__(self, target: str, healthy: int, mode: str, only: str = ""):
        super().__init__(("127.0.0.1", 0), ProxyHandler)
        self.target, self.healthy, self.mode, self.only = target.removeprefix("http://"), healthy, mode, only
        self.paths: list[str] = []
        self.count, self.lock = 0, threading.Lock()
        self.hanging, self.release = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)
        self.thread.start()

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"

    def faulty(self, path: str) -> bool:
        """Whether this request meets the fault."""
        with self.lock:
            self.paths.append(path)
            if self.count <= self.healthy:
                self.count += self.only in path
            return self.count > self.healthy

    def close(self) -> None:
        self.release.set()
        self.shutdown()
        self.server_close()


class ProxyHandler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def handle_one(self) -> None:
        proxy: FaultyProxy = self.server
        body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        if proxy.faulty(self.path):
            if proxy.mode == "hang":
                proxy.hanging.set()
                proxy.release.wait(HANG_S)
                self.close_connection = True
                return
            if proxy.mode == "die":
                threading.Thread(target=proxy.shutdown, daemon=True).start()
                proxy.socket.close()  # no new connection is accepted
                self.close_connection = True
                return
            self.send_response(500)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        forward(self, proxy.target, body, HANG_S)

    do_GET = do_POST = do_PUT = do_DELETE = do_PATCH = handle_one

    def log_message(self, *args) -> None:
        pass


def server_cases() -> list[tuple[int, str, int, str]]:
    """(case, mode, healthy requests, entry point): each mode on a run, then random ones; seeded. Request 1
    is the probe of /health (0: the probe meets the fault); a 1-epoch run makes dozens more, a report a few."""
    rng = random.Random(f"{SEED}-server")
    modes = ["hang", "500", "die"]
    cases = []
    for i in range(SERVER_CASES):
        kind = "run" if i < len(modes) else rng.choice(["run", "report"])
        cases.append((i, modes[i] if i < len(modes) else rng.choice(modes),
                      rng.randint(0, 80 if kind == "run" else 4), kind))
    return cases


@pytest.mark.server
@pytest.mark.parametrize(("case", "mode", "healthy", "kind"), server_cases())
def test_a_tracking_server_fault_is_one_line_or_a_correct_result(case, mode, healthy, kind, tracking_server,  # noqa: F811
                                                                 akit_root, parse_cache, tmp_path):
    uri, _ = tracking_server
    proxy = FaultyProxy(uri, healthy, mode)
    what = f"case {case}: server {mode} after {healthy} requests, {kind}"
    experiment = f"fuzz-{case}"
    try:
        proc = start(entry(kind, proxy.uri, tmp_path, akit_root, parse_cache, experiment), tmp_path,
                     env=HANG_ENV if mode == "hang" else None)
        code, out, err, took = finish(proc, what)
        print(f"{what}: {took:.1f} s")
    finally:
        proxy.close()
    assert_one_line_or_result(what, kind, code, out, err)
    if code == 2:
        assert proxy.uri in err, f"{what}: the error does not name the server: {err[-500:]}"
    assert_store_left_right(what, uri, code, kind)  # the real server: readable again


@pytest.mark.server
def test_sigterm_during_a_hung_tracking_call_exits_143_and_the_run_is_marked(tracking_server,  # noqa: F811
                                                                              akit_root, parse_cache, tmp_path):
    uri, _ = tracking_server
    # From the run's second batch of values on, every request hangs: past the hyperparameters, the first call of
    # MLflow's background metric writer, whose bounds (20 s, twice: store.HTTP_BOUNDS) the run's end would wait
    # for. SIGTERM must not wait for them.
    proxy = FaultyProxy(uri, 1, "hang", only="/runs/log-batch")
    try:
        proc = start(entry("run", proxy.uri, tmp_path, akit_root, parse_cache, "fuzz-sigterm"), tmp_path)
        assert proxy.hanging.wait(BOUND_S), "the run logged no second batch"
        sent = time.monotonic()
        os.killpg(proc.pid, signal.SIGTERM)
        code, out, err, _ = finish(proc, "SIGTERM during a hung call", STOP_S)
        took = time.monotonic() - sent
        print(f"SIGTERM during a hung call: exit {code} {took:.1f} s after it")
    finally:
        proxy.close()
    assert code == 143, f"exit {code} after SIGTERM:\n{err[-3000:]}"
    assert "Traceback" not in out + err, err[-3000:]
    assert took < STOP_S
    client = MlflowClient(uri)
    [run] = client.search_runs([client.get_experiment_by_name("fuzz-sigterm").experiment_id])
    if run.info.status == "RUNNING":  # the hung server could not be told: the next run on this host tells it
        store.end_dead_runs(client)
    assert client.get_run(run.info.run_id).info.status in ("KILLED", "FAILED")


def test_the_framework_bounds_mlflow_http_calls_a_user_can_raise_them():
    """What every entry point calls before MLflow (store.configure_mlflow) bounds its HTTP calls, unless the user
    set them; importing the package changes nothing (no environment, no warning filter)."""
    bounds = "print(os.environ.get('MLFLOW_HTTP_REQUEST_TIMEOUT'), os.environ.get('MLFLOW_HTTP_REQUEST_MAX_RETRIES'))"
    silenced = ("print(sum(f[1] is not None and f[1].pattern in noise.DEPENDENCY_WARNINGS "
                "for f in warnings.filters))")
    code = ("import os, warnings; from dvl_deeponet import mlflow_model; from dvl_deeponet.cli import noise; "
            "from dvl_deeponet.training import job; from dvl_deeponet.tracking import runs, store; "
            f"{bounds}; {silenced}; store.configure_mlflow(); {bounds}")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    framework = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True, check=True)
    imported, configured = framework.stdout.splitlines()[:2], framework.stdout.splitlines()[2]
    assert imported == ["None None", "0"]  # importing train, tracking, store, the MLflow model: no side effect
    assert configured.split() == [store.HTTP_BOUNDS["MLFLOW_HTTP_REQUEST_TIMEOUT"],
                                  store.HTTP_BOUNDS["MLFLOW_HTTP_REQUEST_MAX_RETRIES"]]
    assert int(configured.split()[0]) * (int(configured.split()[1]) + 1) <= 60  # not MLflow's 16 min
    raised = clean | {"MLFLOW_HTTP_REQUEST_TIMEOUT": "300"}
    code = f"import os; from dvl_deeponet.tracking import store; store.configure_mlflow(); {bounds}"
    user = subprocess.run([sys.executable, "-c", code], env=raised, capture_output=True, text=True, check=True)
    assert user.stdout.split()[0] == "300"


def test_a_run_breaking_off_gets_one_short_try_and_the_bounds_come_back(monkeypatch):
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "300")
    monkeypatch.delenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", raising=False)
    with store.ending():
        assert {k: os.environ.get(k) for k in store.ENDING_BOUNDS} == store.ENDING_BOUNDS
    assert os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] == "300" and "MLFLOW_HTTP_REQUEST_MAX_RETRIES" not in os.environ


@pytest.mark.parametrize("fault", ["truncated"])  # garbage is the same class (not a database), found the same way
def test_a_multirun_on_a_broken_store_is_one_line_before_any_job(fault, real_store, akit_root, parse_cache, tmp_path):
    path = tmp_path / "mlflow.db"
    next(f for f in FAULTS if f.__name__ == fault)(random.Random(SEED), path, real_store)
    python, module, run, *overrides = entry("run", f"sqlite:///{path}", tmp_path, akit_root, parse_cache)
    command = [python, module, run, "-m", *overrides, "seed=0,1", f"hydra.sweep.dir={tmp_path}/multirun"]
    code, out, err, _ = finish(start(command, tmp_path), f"multirun on a {fault} store")
    assert_one_line_or_result(f"multirun on a {fault} store", "report", code, out, err)  # no run: the line
    # no job began: the sweep folder (made by the output folder's check, which comes first) holds nothing
    assert f"MLflow store sqlite:///{path}" in err and not any((tmp_path / "multirun").glob("*"))


def test_predict_export_and_report_bound_mlflow_http_calls(tmp_path):
    """Each of these entry points sets the bounds before its first MLflow call (here each fails soon after)."""
    missing = f"sqlite:///{tmp_path / 'none.db'}"
    code = f"""import os
from omegaconf import OmegaConf
from dvl_deeponet import export, predict
from dvl_deeponet.report import compose

def bounded(call):
    os.environ.pop("MLFLOW_HTTP_REQUEST_TIMEOUT", None)
    try:
        call()
    except Exception:
        pass
    print(os.environ.get("MLFLOW_HTTP_REQUEST_TIMEOUT"))

bounded(lambda: predict.main(["input={tmp_path}/none", "output={tmp_path}/p.csv", "run_id=abc",
                              "tracking_uri={missing}"]))
bounded(lambda: export.main(["run_id=abc", "tracking_uri={missing}"]))
bounded(lambda: compose.report(OmegaConf.create({{"study": "no-such-study", "tracking_uri": "{missing}"}})))
"""
    clean = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    done = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True, text=True, check=True)
    assert done.stdout.split() == [store.HTTP_BOUNDS["MLFLOW_HTTP_REQUEST_TIMEOUT"]] * 3, done.stderr[-2000:]
