"""A deadline on every HTTP call of the process, in all: connecting, sending, every byte of the answer, every retry.

MLflow bounds each read of a call to a tracking server (MLFLOW_HTTP_REQUEST_TIMEOUT) and the number of retries, not
the call: a server that answers a byte every few seconds passes every per-read bound and holds a run for ever.
`bound_http_calls` gives each call a deadline (DEADLINE_ENV, default DEFAULT_DEADLINE_S), after which one watchdog
thread shuts its socket and the call fails with DeadlineExceeded.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import os
import socket
import threading
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager

from ..errors import ConfigError

log = logging.getLogger(__name__)
# The most one HTTP call may take in all, in seconds. At 45 s it is just above the ~41 s worst case of the per-read
# bounds store.HTTP_BOUNDS sets (20 s, twice, 1 s between), so those still fail a dead or hung server, and this cuts
# only an answer that comes too slowly.
DEADLINE_ENV = "DVL_DEEPONET_HTTP_DEADLINE_S"
DEFAULT_DEADLINE_S = "45"


class DeadlineExceeded(Exception):
    """An HTTP call (to the tracking server, its artifact store) not done within its deadline (DEADLINE_ENV).
    Not an OSError: urllib3 would retry it, and requests would wrap it as a connection error."""


def check_deadline(value: str) -> float:
    """DEADLINE_ENV's value as seconds (> 0); else a ConfigError naming the variable."""
    try:
        seconds = float(value)
    except ValueError:
        seconds = math.nan
    if not math.isfinite(seconds) or seconds <= 0:
        raise ConfigError(f"{DEADLINE_ENV}={value}: expected a number of seconds > 0, the most one call to the "
                          f"tracking server may take in all (default {DEFAULT_DEADLINE_S})")
    return seconds


class _Calls(threading.local):
    """This thread's HTTP call in progress (its outermost urllib3 urlopen; its retries run inside), and the
    deadline `deadline()` set for its calls, if any."""

    current: _Call | None = None
    seconds: float | None = None


_CALLS = _Calls()


def deadline_s() -> float:
    """The deadline of an HTTP call starting now in this thread: deadline()'s, else DEADLINE_ENV's, else the
    default (a value set meanwhile that is no number of seconds: configure_mlflow refuses it at the start)."""
    if _CALLS.seconds is not None:
        return _CALLS.seconds
    try:
        return check_deadline(os.environ.get(DEADLINE_ENV, DEFAULT_DEADLINE_S))
    except ConfigError:
        return float(DEFAULT_DEADLINE_S)


@contextmanager
def deadline(seconds: float) -> Iterator[None]:
    """Within, in this thread: every HTTP call has `seconds` in all (e.g. the server probe's few)."""
    before, _CALLS.seconds = _CALLS.seconds, seconds
    try:
        yield
    finally:
        _CALLS.seconds = before


class _Call:
    """One HTTP call: its deadline, the connection its request uses and, once urllib3 returns, its answer (whose
    body requests reads afterwards). Expired by the watchdog when the deadline passes before it is done."""

    def __init__(self, method: str, url: str, seconds: float):
        self.method, self.url, self.seconds = method, url, seconds
        self.deadline = time.monotonic() + seconds
        self.connection = None  # urllib3's HTTPConnection of its current request
        self.response = None  # urllib3's HTTPResponse, until its body is read
        self.expired = False

    def exceeded(self) -> DeadlineExceeded:
        return DeadlineExceeded(f"{self.method} {self.url} was not answered in full within its deadline of "
                                f"{self.seconds:g} s ({DEADLINE_ENV})")

    def past(self) -> bool:
        """Whether it expired, or its deadline passed and the watchdog has yet to wake."""
        return self.expired or time.monotonic() >= self.deadline

    def use(self, connection) -> None:
        """The connection its next request goes out on (a retry may take another); refused once past."""
        with _Watchdog.lock:
            if self.past():
                self.expired = True
                raise self.exceeded()
            self.connection = connection
        if isinstance(connection.timeout, (int, float)):  # a new connection connects with it: within the deadline
            connection.timeout = max(min(connection.timeout, self.deadline - time.monotonic()), 0.001)

    def answered(self, response) -> None:
        """urllib3 returned its answer; what it has not read yet (the body, read by requests) stays bounded."""
        with _Watchdog.lock:
            self.response, expired = response, self.expired
        if expired:  # expired as urllib3 returned: its socket may have been out of reach
            response.close()
            raise self.exceeded()

    def expire(self) -> None:
        """Its deadline has passed: unless it is done, shut its socket, so that the read or write it is blocked
        in (each within MLflow's per-read bound) ends now and the call fails with DeadlineExceeded."""
        with _Watchdog.lock:
            response, connection = self.response, self.connection
            if response is not None and response.closed:
                return  # its answer was read whole: its connection may already serve another call
            # (an answer urllib3 reads whole itself, preload_content, which requests never asks for, hands its
            # connection back just before the call attaches it: a deadline passing in between shuts an idle one)
            self.expired = True
        try:
            if response is not None:
                response.shutdown()  # urllib3's own interruption of a read; refused once back in the pool
            elif connection is not None and isinstance(connection.sock, socket.socket):
                socket.socket.shutdown(connection.sock, socket.SHUT_RDWR)  # the plain socket's, also under TLS
        except (OSError, ValueError, RuntimeError):
            pass  # closed meanwhile: nothing is blocked on it


class _Watchdog:
    """The one thread that expires the calls whose deadline passed (a heap of deadlines; started with the first)."""

    lock = threading.Lock()  # a call's state, between its thread and the watchdog's
    wake = threading.Condition()
    heap: list[tuple[float, int, _Call]] = []
    order = itertools.count()  # ties of the heap: calls do not compare
    thread: threading.Thread | None = None

    @classmethod
    def watch(cls, call: _Call) -> None:
        with cls.wake:
            heapq.heappush(cls.heap, (call.deadline, next(cls.order), call))
            if cls.thread is None or not cls.thread.is_alive():
                cls.thread = threading.Thread(target=cls.run, name="http-deadlines", daemon=True)
                cls.thread.start()
            elif cls.heap[0][2] is call:  # the earliest now: the thread sleeps until a later one
                cls.wake.notify()

    @classmethod
    def run(cls) -> None:
        while True:
            with cls.wake:
                while not cls.heap or cls.heap[0][0] > time.monotonic():
                    cls.wake.wait(cls.heap[0][0] - time.monotonic() if cls.heap else None)
                call = heapq.heappop(cls.heap)[2]
            try:
                call.expire()
            except Exception:  # noqa: BLE001  the watchdog must outlive any one call
                log.debug("expiring an HTTP call failed", exc_info=True)

    @classmethod
    def forked(cls) -> None:
        """In a forked child: no watchdog thread runs there, and the parent's locks may be held."""
        cls.lock, cls.wake, cls.heap, cls.thread = threading.Lock(), threading.Condition(), [], None


def bound_http_calls() -> None:
    """From now on every HTTP call of this process through urllib3 (MLflow's REST calls and artifact uploads and
    downloads, through requests) is done within its deadline (deadline_s) or fails with DeadlineExceeded: a watchdog
    thread shuts its socket when the deadline passes. A call is urllib3's outermost urlopen, whose retries run
    inside it; the body requests reads after it returns stays within the same deadline. A TLS handshake keeps
    MLflow's per-read bound. Once or many times alike.

    Three public urllib3 methods are wrapped, because no setting of theirs bounds a whole call (urllib3's
    Timeout(total=) bounds each read by what connecting left, not the reads together): HTTPConnectionPool.urlopen
    (the call), HTTPConnection.request (the connection it goes out on), HTTPResponse.stream (the body requests
    reads)."""
    from urllib3.connection import HTTPConnection
    from urllib3.connectionpool import HTTPConnectionPool
    from urllib3.response import HTTPResponse

    if getattr(HTTPConnectionPool.urlopen, "bounded", False):
        return
    urlopen, request, stream = HTTPConnectionPool.urlopen, HTTPConnection.request, HTTPResponse.stream
    calls_of = weakref.WeakKeyDictionary()  # an answer whose body is still to be read -> its call

    def bounded_urlopen(pool, method, url, *args, **kwargs):
        if _CALLS.current is not None:  # a retry or redirect of the call in progress: within its deadline
            return urlopen(pool, method, url, *args, **kwargs)
        call = _Call(method, f"{pool.scheme}://{pool.host}:{pool.port}{url}", deadline_s())
        _CALLS.current = call
        _Watchdog.watch(call)
        try:
            response = urlopen(pool, method, url, *args, **kwargs)
        except DeadlineExceeded:
            raise
        except Exception as err:
            if call.past():  # the socket the watchdog shut: whatever urllib3 made of it, the deadline is why
                raise call.exceeded() from err
            raise
        finally:
            _CALLS.current = None
        call.answered(response)
        calls_of[response] = call
        return response

    def bounded_request(connection, *args, **kwargs):
        call = _CALLS.current
        if call is not None:
            call.use(connection)
        request(connection, *args, **kwargs)
        if call is not None and call.past():  # past while it connected, before there was a socket to shut
            raise call.exceeded()

    def bounded_stream(response, *args, **kwargs):
        call = calls_of.get(response)
        try:
            yield from stream(response, *args, **kwargs)
        except DeadlineExceeded:
            raise
        except Exception as err:
            if call is not None and call.past():
                raise call.exceeded() from err
            raise

    bounded_urlopen.bounded = True
    HTTPConnectionPool.urlopen, HTTPConnection.request, HTTPResponse.stream = (bounded_urlopen, bounded_request,
                                                                               bounded_stream)
    os.register_at_fork(after_in_child=_Watchdog.forked)
    logging.getLogger("urllib3.connectionpool").addFilter(_not_refused_retries)


def _not_refused_retries(record: logging.LogRecord) -> bool:
    """False for urllib3's "Retrying ..." of a call past its deadline: its retry is refused at once (the call fails
    with DeadlineExceeded), so the line would announce what does not happen. Logged in the call's own thread."""
    call = _CALLS.current
    return not (call is not None and call.past() and str(record.msg).startswith("Retrying"))
