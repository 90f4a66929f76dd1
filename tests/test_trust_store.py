"""What a run's record can be trusted with: every call to a tracking server ends within its deadline (not only each
read), whatever the server does after answering /health; and a resumed run that had nothing left to train logs
every summary metric a run that trained does."""

from __future__ import annotations

import http.client
import http.server
import re
import threading
import time

import pytest
import requests
from helpers import forward, runs_in
from mlflow.tracking import MlflowClient
from test_server import tracking_server  # noqa: F401 (the fixture: a real `mlflow server` on a free port)

from dvl_deeponet.errors import ConfigError
from dvl_deeponet.tracking import deadline as http_deadline
from dvl_deeponet.tracking import store

pytestmark = pytest.mark.slow  # end to end: processes, multiruns, stores, servers (python -m pytest -q -m slow)

DEADLINE_S = 3.0  # the deadline the tests set (DEADLINE_ENV): the default, 45 s, would make them slow
BYTE_EVERY_S = 0.5  # the trickle: far inside MLflow's per-read bound (20 s), so only a deadline ends a call
MARGIN_S = 4.0  # what a call past its deadline may take more: the watchdog's wake-up, the error's way out


def send_slowly(handler, answer: bytes) -> None:
    """Send `answer` a byte every BYTE_EVERY_S, then close the connection; until the client gives up."""
    try:
        for byte in answer:
            handler.wfile.write(bytes([byte]))
            handler.wfile.flush()
            time.sleep(BYTE_EVERY_S)
    except OSError:  # the client gave up: the deadline shut its socket
        pass
    handler.close_connection = True


class LocalServer(http.server.ThreadingHTTPServer):
    """An HTTP server on a free port of 127.0.0.1, serving from a thread of its own until closed."""

    daemon_threads = True

    def __init__(self, handler):
        super().__init__(("127.0.0.1", 0), handler)
        threading.Thread(target=self.serve_forever, daemon=True).start()

    @property
    def uri(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"

    def close(self) -> None:
        self.shutdown()
        self.server_close()


class Trickle(LocalServer):
    """A server on 127.0.0.1 that answers /health at once and every other request a byte at a time (`mode`):
    "status" trickles the status line, "body" sends whole headers and trickles the body, "upload" reads a
    request's body a kilobyte at a time, "fast" answers `{}` at once, "all" trickles /health's status line too.
    `started` holds when each slow request came."""

    def __init__(self, mode: str):
        self.mode, self.started, self.ports = mode, [], []  # ports: the client's port of each quick answer
        super().__init__(TrickleHandler)


class TrickleHandler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def handle_one(self) -> None:
        server: Trickle = self.server
        if server.mode == "upload" and self.path != "/health":
            server.started.append(time.monotonic())
            try:
                while self.rfile.read(1024):
                    time.sleep(BYTE_EVERY_S)
            except OSError:
                pass
            self.close_connection = True
            return
        self.rfile.read(int(self.headers.get("Content-Length") or 0))
        if (self.path == "/health" and server.mode != "all") or server.mode == "fast":
            server.ports.append(self.client_address[1])
            self.send_response(200)
            self.send_header("Content-Length", "2")
            self.end_headers()
            self.wfile.write(b"{}")
            return
        server.started.append(time.monotonic())
        head = b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 2000\r\n\r\n"
        if server.mode == "body":
            self.wfile.write(head)
        send_slowly(self, (head if server.mode in ("status", "all") else b"") + b" " * 2000)

    do_GET = do_POST = do_PUT = do_PATCH = do_DELETE = handle_one

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def trickle(monkeypatch):
    """Start a Trickle server (mode) with DEADLINE_S as the deadline of every HTTP call; closed after the test."""
    monkeypatch.setenv(http_deadline.DEADLINE_ENV, str(DEADLINE_S))
    store.configure_mlflow()
    servers = []

    def _start(mode: str) -> Trickle:
        servers.append(Trickle(mode))
        return servers[-1]

    yield _start
    for server in servers:
        server.close()


def timed(call) -> tuple[BaseException | None, float]:
    """What `call()` raised (None if nothing) and how long it took."""
    start = time.monotonic()
    try:
        call()
    except Exception as err:  # noqa: BLE001  the caller asserts what it is
        return err, time.monotonic() - start
    return None, time.monotonic() - start


# ---------------------------------------------------------------- the deadline of one call


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["status", "body"])
def test_an_mlflow_call_to_a_trickling_server_fails_at_its_deadline(trickle, mode):
    server = trickle(mode)
    store.check_tracking_server(server.uri)  # /health answers: the probe passes, as it did for the tester

    def call():
        with store.faults(server.uri):
            MlflowClient(server.uri).get_experiment_by_name("dvl-deeponet")

    err, took = timed(call)
    assert isinstance(err, store.StoreError), err
    assert DEADLINE_S - 0.5 < took < DEADLINE_S + MARGIN_S, took  # not a read's 20 s, nor a retry's deadline more
    assert f"within its deadline of {DEADLINE_S:g} s" in str(err) and f"raise {http_deadline.DEADLINE_ENV}" in str(err)
    assert len(server.started) == 1  # the retry MLflow allows is refused: the call's deadline has passed


@pytest.mark.slow
def test_a_streamed_download_and_an_upload_fail_at_their_deadline(trickle):
    """The body requests reads after urllib3 returns (an artifact download) and a body sent to a server that reads
    it slowly (an artifact upload) are the call's too."""
    server = trickle("body")

    def download():
        answer = requests.get(f"{server.uri}/get-artifact", stream=True, timeout=20)
        for _ in answer.iter_content(64):
            pass

    err, took = timed(download)
    assert isinstance(err, http_deadline.DeadlineExceeded) and took < DEADLINE_S + MARGIN_S, (err, took)
    server = trickle("upload")
    err, took = timed(lambda: requests.put(f"{server.uri}/artifact", data=b"x" * (64 << 20), timeout=20))
    assert isinstance(err, http_deadline.DeadlineExceeded) and took < DEADLINE_S + MARGIN_S, (err, took)


@pytest.mark.slow
def test_calls_done_in_time_and_their_idle_connections_are_untouched(trickle):
    """A call answered in time is never cut, nor is its connection once the deadline has passed while it waits in
    the pool for the next call."""
    server = trickle("fast")
    session = requests.Session()
    assert session.get(f"{server.uri}/a", timeout=20).json() == {}
    time.sleep(DEADLINE_S + 1.0)  # the first call's deadline passes while its connection is idle
    assert session.get(f"{server.uri}/b", timeout=20).json() == {}
    with http_deadline.deadline(0.5):  # a call's own deadline (as the probe's): ample for a quick answer
        assert session.get(f"{server.uri}/c", timeout=20).json() == {}
    assert len(server.ports) == 3 and len(set(server.ports)) == 1  # one connection throughout: none was shut


@pytest.mark.slow
def test_the_server_probe_has_a_deadline_too(trickle):
    """/health itself trickling: the probe fails in its few seconds, one ConfigError."""
    server = trickle("all")
    err, took = timed(lambda: store.check_tracking_server(server.uri, timeout_s=1.0))
    assert isinstance(err, ConfigError) and "no MLflow tracking server answers" in str(err), err
    assert "within its deadline of 1 s" in str(err) and took < 1.0 + MARGIN_S, took


def test_the_deadline_is_a_setting_checked_at_the_start(monkeypatch):
    for value in ("soon", "0", "-3", "nan", "inf"):
        monkeypatch.setenv(http_deadline.DEADLINE_ENV, value)
        expected = rf"^{http_deadline.DEADLINE_ENV}={re.escape(value)}: expected a number of sec"
        with pytest.raises(ConfigError, match=expected):
            store.configure_mlflow()
    monkeypatch.setenv(http_deadline.DEADLINE_ENV, "120")  # a user on a slow network raises it
    store.configure_mlflow()
    assert http_deadline.deadline_s() == 120.0
    with store.ending():  # a run breaking off: one short try, its deadline short too
        assert http_deadline.deadline_s() == float(store.ENDING_BOUNDS[http_deadline.DEADLINE_ENV])
    assert http_deadline.deadline_s() == 120.0


@pytest.mark.slow
def test_a_run_on_a_server_that_trickles_after_health_fails_in_one_line(trickle, run_cli, capsys):
    """The tester's server: /health answers, then every request trickles (it held a run 382 s). The run fails one
    deadline after its first call to the store, with one `error:` line and exit 2."""
    server = trickle("status")
    start = time.monotonic()
    code, _ = run_cli("model=ls", f"logger.mlflow.tracking_uri={server.uri}", epochs=0)
    ended = time.monotonic()
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: MLflow store {server.uri}: ") and "Traceback" not in err
    assert f"within its deadline of {DEADLINE_S:g} s" in lines[0]
    assert server.started, "the run made no call to the store"
    assert ended - server.started[0] < DEADLINE_S + MARGIN_S  # from its first call to the store
    assert ended - start < 120  # the whole run, its data loading included


class TrickleOnce(LocalServer):
    """A proxy on 127.0.0.1 in front of a real tracking server that trickles the first request whose path holds
    `only` (its status line, a byte at a time) and forwards every other one."""

    def __init__(self, target: str, only: str):
        self.target, self.only, self.trickled = target.removeprefix("http://"), only, []
        self.lock = threading.Lock()
        super().__init__(TrickleOnceHandler)


class TrickleOnceHandler(http.server.BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def handle_one(self) -> None:
        proxy: TrickleOnce = self.server
        body = self.rfile.read(int(self.headers.get("Content-Length") or 0))
        with proxy.lock:
            slow = proxy.only in self.path and not proxy.trickled
            if slow:
                proxy.trickled.append(time.monotonic())
        if slow:
            send_slowly(self, b"HTTP/1.1 200 OK\r\nContent-Length: 2\r\n\r\n{}")
            return
        forward(self, proxy.target, body, 60)

    do_GET = do_POST = do_PUT = do_PATCH = do_DELETE = handle_one

    def log_message(self, *args) -> None:
        pass


@pytest.mark.slow
@pytest.mark.server
def test_a_run_whose_call_misses_its_deadline_fails_in_one_line_and_marks_itself(tracking_server,  # noqa: F811
                                                                                run_cli, capsys, monkeypatch):
    """Past its creation, one call of the run trickles (its first batch of values, written in MLflow's background):
    the run fails one line, and ends FAILED in the store, as after any other fault of the store."""
    uri, _ = tracking_server
    monkeypatch.setenv(http_deadline.DEADLINE_ENV, str(DEADLINE_S))
    proxy = TrickleOnce(uri, only="/runs/log-batch")
    try:
        code, _ = run_cli("model=ls", f"logger.mlflow.tracking_uri={proxy.uri}", "logger.mlflow.experiment_name=slow",
                          epochs=0)
        ended = time.monotonic()
    finally:
        proxy.close()
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: MLflow store {proxy.uri}: ") and "Traceback" not in err
    assert f"within its deadline of {DEADLINE_S:g} s" in lines[0], lines[0]
    assert proxy.trickled and ended - proxy.trickled[0] < DEADLINE_S + MARGIN_S
    client = MlflowClient(uri)
    [run] = client.search_runs([client.get_experiment_by_name("slow").experiment_id])
    assert run.info.status == "FAILED"


# ---------------------------------------------------------------- a resumed run with nothing left to train

# What an epoch logs (its training and validation curves): a run that trains no epoch has none of them.
EPOCH_CURVES = re.compile(r"train/.*|val/loss.*|val/vrmse")


def test_a_resumed_run_with_nothing_left_to_train_logs_every_summary_metric(run_cli, tmp_path):
    code, uri = run_cli(f"hydra.run.dir={tmp_path}/first", epochs=2)
    assert code == 0
    last = tmp_path / "first" / "checkpoints" / "last.ckpt"  # written after the final epoch
    code, _ = run_cli(f"hydra.run.dir={tmp_path}/resumed", f"ckpt_path={last}", epochs=2)
    assert code == 0
    trained, resumed = runs_in(uri)
    assert resumed.info.status == "FINISHED" and resumed.data.tags["resumed_from"] == str(last)
    summary = {key for key in trained.data.metrics if not EPOCH_CURVES.fullmatch(key)}
    assert {"val/vrmse_best", "val/best_epoch", "test/vrmse", "time/run_s"} <= summary
    assert sorted(summary - set(resumed.data.metrics)) == []
    for key in ("val/vrmse_best", "val/best_epoch"):
        assert resumed.data.metrics[key] == trained.data.metrics[key], key
    # the trained run's kept epoch stays its epoch curve's alone: logged once an epoch, no summary point
    history = MlflowClient(uri).get_metric_history(trained.info.run_id, "val/best_epoch")
    assert [m.step for m in history] == [0, 1]
