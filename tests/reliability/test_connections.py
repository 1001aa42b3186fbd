"""Connection-level limits of ``highwayllm serve`` on a real stack (uvicorn subprocess, Redis on 6379).

* A request head over ``max_header_bytes`` (one 100 MB header) or with more than
  ``max_headers`` headers is refused with 431 ``{detail, code}`` at the limit, in well
  under a second, and other clients' latency does not move (before: the 100 MB header was
  read whole, ~14 s, and stalled other clients for seconds).
* A head that trickles in past ``header_timeout_s``, a body past ``body_timeout_s``: 408,
  connection closed; a connection with no request in progress (just opened, or kept
  alive after a response) is closed after ``idle_timeout_s`` (before: all held forever,
  except keep-alive after a response).
* Malformed HTTP gets a 400 in the ``{detail, code}`` shape, not uvicorn's text/plain.
"""

from __future__ import annotations

import json
import socket
import statistics
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess
from tests.reliability.counts import count, note

pytestmark = [pytest.mark.slow, pytest.mark.redis]

MAX_HEADER_BYTES = 16 * 1024  # the service's default [bytes]
MAX_HEADERS = 64  # the service's default
TIMEOUT_S = 1.0  # header, body and idle timeouts of the service under test [s]
#: How long the test waits for an answer the service should give at TIMEOUT_S [s].
PATIENCE_S = TIMEOUT_S + 4.0


@pytest.fixture(scope="module")
def service(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("connections"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"connections-{uuid.uuid4().hex[:8]}",
        "HIGHWAYLLM_HEADER_TIMEOUT_S": str(TIMEOUT_S), "HIGHWAYLLM_BODY_TIMEOUT_S": str(TIMEOUT_S),
        "HIGHWAYLLM_IDLE_TIMEOUT_S": str(TIMEOUT_S)}, access_log=False)
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


def _connect(service: ServiceProcess, timeout_s: float = PATIENCE_S) -> socket.socket:
    return socket.create_connection(("127.0.0.1", service.port), timeout=timeout_s)


def _read_all(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes (a reset after its answer counts as a close)."""
    chunks = []
    try:
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    except ConnectionResetError:
        pass
    return b"".join(chunks)


def _status_and_body(raw: bytes) -> tuple[int, dict[str, object]]:
    head, _, body = raw.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 "), raw[:200]
    headers = dict(line.split(b": ", 1) for line in head.split(b"\r\n")[1:])
    assert headers.get(b"content-type") == b"application/json", head
    return int(head.split()[1]), json.loads(body)


class Prober:
    """A thread that GETs /healthz over one keep-alive connection and records every latency [s]."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.latencies: list[float] = []
        self.failures: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=30.0) as c:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                try:
                    ok = c.get("/healthz").status_code == 200
                except httpx.HTTPError as exc:
                    ok, exc_text = False, repr(exc)
                else:
                    exc_text = "status"
                self.latencies.append(time.perf_counter() - t0)
                if not ok:
                    self.failures.append(exc_text)
                count("connection requests sent")
                time.sleep(0.005)

    def __enter__(self) -> Prober:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60)


def _send_huge_header(service: ServiceProcess, size: int) -> tuple[float, bytes, int]:
    """Send one header of ``size`` bytes (in 1 MiB writes) while reading the answer on the side.

    Returns the seconds until the server answered or closed, what it sent, and the bytes
    this client managed to write."""
    sock = _connect(service, timeout_s=60.0)
    answer: list[bytes] = []
    answered_at: list[float] = []

    def read() -> None:
        answer.append(_read_all(sock))
        answered_at.append(time.perf_counter())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    sent = 0
    t0 = time.perf_counter()
    try:
        sock.sendall(b"POST /decide HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Pad: ")
        block = b"a" * (1 << 20)
        while sent < size and reader.is_alive():
            sock.sendall(block[:size - sent])
            sent += min(len(block), size - sent)
        sock.sendall(b"\r\nContent-Length: 2\r\n\r\n{}")
    except OSError:  # refused mid-send: the point of the test
        pass
    reader.join(timeout=60)
    sock.close()
    assert answered_at, "the server neither answered nor closed within 60 s"
    return answered_at[0] - t0, answer[0], sent


def test_a_100_mb_header_is_refused_at_the_limit_and_others_are_unaffected(service: ServiceProcess) -> None:
    with Prober(service.url) as calm:
        time.sleep(1.0)
    with Prober(service.url) as busy:
        time.sleep(0.2)  # probing before, during and after the attack
        elapsed, raw, sent = _send_huge_header(service, 100 * 1024 * 1024)
        time.sleep(0.2)
    count("connection requests sent")
    calm_p50, busy_max = statistics.median(calm.latencies), max(busy.latencies)
    note("100 MB header", f"answered in {elapsed * 1000:.0f} ms after {sent / 1e6:.1f} MB written; /healthz "
                          f"p50 {calm_p50 * 1000:.1f} ms calm, max {busy_max * 1000:.1f} ms during")
    assert not busy.failures, busy.failures[:3]
    status, body = _status_and_body(raw)
    assert status == 431 and body["code"] == "request_header_fields_too_large", (status, body)
    assert str(MAX_HEADER_BYTES) in str(body["detail"]), body
    assert elapsed < 1.0, f"refused after {elapsed:.2f} s"
    assert busy_max < 0.5, f"/healthz took up to {busy_max:.2f} s during the attack"


def test_a_head_just_over_the_limit_is_refused_and_one_at_it_is_served(service: ServiceProcess) -> None:
    def head(pad: int) -> bytes:
        return f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nX-Pad: {'a' * pad}\r\n\r\n".encode()

    pad = MAX_HEADER_BYTES - len(head(0))
    assert len(head(pad)) == MAX_HEADER_BYTES
    for size, status in ((pad, 200), (pad + 1, 431)):
        with _connect(service) as sock:
            sock.sendall(head(size))
            raw = _read_all(sock)
        count("connection requests sent")
        assert int(raw.split()[1]) == status, raw[:300]


def test_too_many_headers_are_refused(service: ServiceProcess) -> None:
    lines = "".join(f"X-H{i}: {i}\r\n" for i in range(MAX_HEADERS))  # + Host = one too many
    with _connect(service) as sock:
        sock.sendall(f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n{lines}\r\n".encode())
        raw = _read_all(sock)
    count("connection requests sent")
    status, body = _status_and_body(raw)
    assert status == 431 and str(MAX_HEADERS) in str(body["detail"]), (status, body)


def _timed_answer(sock: socket.socket) -> tuple[float, bytes]:
    t0 = time.perf_counter()
    try:
        raw = _read_all(sock)
    except TimeoutError:
        pytest.fail(f"the connection was still open after {PATIENCE_S:.0f} s")
    return time.perf_counter() - t0, raw


def test_a_slow_head_times_out(service: ServiceProcess) -> None:
    with _connect(service) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
        stop = threading.Event()

        def trickle() -> None:  # one byte every 0.2 s: never idle, never done
            while not stop.wait(0.2):
                try:
                    sock.sendall(b"a")
                except OSError:
                    return

        threading.Thread(target=trickle, daemon=True).start()
        try:
            elapsed, raw = _timed_answer(sock)
        finally:
            stop.set()
    count("connection requests sent")
    status, body = _status_and_body(raw)
    assert status == 408 and body["code"] == "request_timeout", (status, body)
    assert TIMEOUT_S * 0.8 < elapsed < TIMEOUT_S + 1.5, elapsed


def test_a_slow_body_times_out(service: ServiceProcess, example_body: dict[str, object]) -> None:
    data = json.dumps(example_body).encode()
    with _connect(service) as sock:
        sock.sendall(b"POST /decide HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                     b"Content-Length: %d\r\n\r\n" % len(data) + data[:10])
        elapsed, raw = _timed_answer(sock)
    count("connection requests sent")
    status, body = _status_and_body(raw)
    assert status == 408 and body["code"] == "request_timeout", (status, body)
    assert TIMEOUT_S * 0.8 < elapsed < TIMEOUT_S + 1.5, elapsed


@pytest.mark.parametrize("after_a_response", [False, True], ids=["never-sent", "kept-alive"])
def test_an_idle_connection_is_closed(service: ServiceProcess, after_a_response: bool) -> None:
    with _connect(service) as sock:
        if after_a_response:
            sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            answer = b""
            while not answer.endswith(b'{"status":"ok"}'):
                answer += sock.recv(65536)
            assert answer.startswith(b"HTTP/1.1 200"), answer
        elapsed, raw = _timed_answer(sock)
    count("connection requests sent")
    assert raw == b"", raw[:200]  # a plain close: nothing was asked
    assert elapsed < TIMEOUT_S + 1.5, elapsed


def test_malformed_http_gets_a_json_400(service: ServiceProcess) -> None:
    with _connect(service) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost 127.0.0.1\r\n\r\n")  # no colon
        raw = _read_all(sock)
    count("connection requests sent")
    status, body = _status_and_body(raw)
    assert status == 400 and body["code"] == "bad_request", (status, body)


def test_normal_requests_still_work(service: ServiceProcess, example_body: dict[str, object]) -> None:
    with httpx.Client(base_url=service.url, timeout=10.0) as c:
        for _ in range(3):  # kept alive between them
            r = c.post("/decide", json=example_body)
            assert r.status_code == 200, r.text
    assert "Traceback" not in service.log_text(), service.log_text()[-3000:]
