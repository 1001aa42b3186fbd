"""The clients over real loopback sockets: refused connections, a silent server, keep-alive."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import httpx
import pytest

from client.http import AsyncHighwayClient, ConnectionFailed, HighwayClient, RequestTimeout, RetryPolicy
from client.models import Observation


def _free_port() -> int:
    """A loopback port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def silent_server() -> Iterator[str]:
    """A TCP server that accepts connections and never answers."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        srv.settimeout(0.05)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
                held.append(conn)
            except OSError:
                continue

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.getsockname()[1]}"
    stop.set()
    t.join(timeout=2)
    for c in held:
        c.close()
    srv.close()


@pytest.fixture
def counting_server(decide_body: dict[str, Any]) -> Iterator[tuple[str, set[int]]]:
    """An HTTP/1.1 server answering /decide; yields its URL and the client ports it saw."""
    ports: set[int] = set()
    payload = json.dumps(decide_body).encode()

    class Handler(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"  # keep-alive

        def do_POST(self) -> None:  # noqa: N802 - http.server's naming
            self.rfile.read(int(self.headers["Content-Length"]))
            ports.add(self.client_address[1])
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)

        def log_message(self, *args: Any) -> None:  # keep test output quiet
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{server.server_address[1]}", ports
    server.shutdown()
    server.server_close()
    t.join(timeout=2)


def test_refused_connection_is_retried_then_raised(observation: Observation) -> None:
    slept: list[float] = []
    retry = RetryPolicy(max_retries=2, backoff_base_s=0.01, jitter=0.0)
    with HighwayClient(f"http://127.0.0.1:{_free_port()}", retry=retry, sleep=slept.append) as client:
        with pytest.raises(ConnectionFailed) as err:
            client.decide(observation)
    assert err.value.attempts == 3 and slept == pytest.approx([0.01, 0.02])
    assert isinstance(err.value.__cause__, httpx.ConnectError)


def test_backoff_really_waits(observation: Observation) -> None:
    retry = RetryPolicy(max_retries=2, backoff_base_s=0.1, jitter=0.0)  # waits 0.1 + 0.2 s
    t0 = time.perf_counter()
    with HighwayClient(f"http://127.0.0.1:{_free_port()}", retry=retry) as client:
        with pytest.raises(ConnectionFailed):
            client.decide(observation)
    assert time.perf_counter() - t0 >= 0.3


def test_a_silent_server_gives_request_timeout_without_retry(silent_server: str,
                                                             observation: Observation) -> None:
    timeout = httpx.Timeout(connect=1.0, read=0.2, write=1.0, pool=1.0)
    slept: list[float] = []
    t0 = time.perf_counter()
    with HighwayClient(silent_server, timeout=timeout, sleep=slept.append) as client:
        with pytest.raises(RequestTimeout) as err:
            client.plan(observation)
    elapsed_s = time.perf_counter() - t0
    assert isinstance(err.value.__cause__, httpx.ReadTimeout)
    assert slept == [] and 0.15 < elapsed_s < 2.0


async def test_async_silent_server_gives_request_timeout(silent_server: str, observation: Observation) -> None:
    async with AsyncHighwayClient(silent_server, timeout=0.2) as client:
        with pytest.raises(RequestTimeout):
            await client.decide(observation)


def test_connections_are_kept_alive(counting_server: tuple[str, set[int]], observation: Observation) -> None:
    url, ports = counting_server
    with HighwayClient(url) as client:
        for _ in range(5):
            client.decide(observation)
    assert len(ports) == 1  # five requests, one TCP connection


async def test_async_connections_are_kept_alive(counting_server: tuple[str, set[int]],
                                                observation: Observation) -> None:
    url, ports = counting_server
    async with AsyncHighwayClient(url) as client:
        for _ in range(5):
            await client.decide(observation)
    assert len(ports) == 1
