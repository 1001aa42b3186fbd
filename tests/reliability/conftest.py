"""Fixtures of the reliability tests: a real service process, a fake LLM server, counts.

* :class:`ServiceProcess`: ``highwayllm serve`` (uvicorn, one worker) in a subprocess on
  a free loopback port, configured through ``HIGHWAYLLM_*`` variables, its log in a file.
* :class:`FakeLLMServer`: a tiny OpenAI-compatible HTTP server in a thread whose
  behaviour a test switches (``mode``): slow, garbage JSON, wrong schema, NaN waypoints.
* ``RedisServer``, ``free_port`` and the session knowledge base come from
  ``tests/service/conftest.py`` (imported, not copied).

Counts (cases generated, requests sent, faults injected) go to ``tests.reliability.counts``
and are printed by ``pytest_terminal_summary`` after every run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.counts import COUNTS, FIGURES, ORDER
from tests.service.conftest import (  # noqa: F401 - fixtures re-exported for this folder
    REDIS_6379_URL,
    RedisServer,
    example_body,
    free_port,
    kb_dir,
    kb_recording,
    redis_server,
)

ROOT = Path(__file__).resolve().parents[2]

#: Strings that must never appear in an error body (tracebacks, internal paths).
LEAK_MARKERS: tuple[str, ...] = ("Traceback", "/work/", "site-packages", 'File "', "/usr/lib/python",
                                 ".py\", line", "pydantic_core", "starlette.", "fastapi.")


def assert_no_leak(text: str) -> None:
    """Fail when ``text`` carries a traceback or an internal path."""
    for marker in LEAK_MARKERS:
        assert marker not in text, f"error body leaks {marker!r}: {text[:400]}"


# --- the real service in a subprocess ------------------------------------------------------


class ServiceProcess:
    """``python -m highwayllm.cli serve`` on a free port (one uvicorn worker unless
    ``HIGHWAYLLM_TEST_SERVE_WORKERS`` says more), log in ``workdir``."""

    def __init__(self, workdir: Path, env: dict[str, str], *, access_log: bool = True,
                 log_level: str = "info") -> None:
        self.port = free_port()
        self.workdir = workdir
        self.log_path = workdir / f"service-{self.port}.log"
        self.env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT), **env}
        self.args = [sys.executable, "-m", "highwayllm.cli", "serve", "--port", str(self.port),
                     "--log-level", log_level]
        if not access_log:
            self.args.append("--no-access-log")
        # HIGHWAYLLM_TEST_SERVE_WORKERS=2 runs this suite against `serve --workers 2`.
        workers = os.environ.get("HIGHWAYLLM_TEST_SERVE_WORKERS")
        if workers:
            self.args += ["--workers", workers]
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout_s: float = 120.0) -> ServiceProcess:
        """Start it and wait for ``/healthz`` (fails the test with the log tail if it exits)."""
        with self.log_path.open("wb") as out:
            self.proc = subprocess.Popen(self.args, cwd=ROOT, env=self.env, stdout=out, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while True:
            if self.proc.poll() is not None:
                pytest.fail(f"service exited with {self.proc.returncode}: {self.log_text()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                self.stop()
                pytest.fail(f"service not up within {timeout_s:.0f} s: {self.log_text()[-3000:]}")
            time.sleep(0.2)

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self.proc = None


class PasswordRedis(RedisServer):
    """A redis-server of our own that needs a password (``requirepass``)."""

    def __init__(self, workdir: Path, password: str) -> None:
        super().__init__(workdir, password=password)


# --- a fake OpenAI-compatible LLM server -------------------------------------------------------

FAKE_MODES: tuple[str, ...] = ("ok", "slow", "garbage", "wrong_schema", "nan", "http_500")


def _chat_payload(arguments: str, function_name: str) -> dict[str, Any]:
    return {"id": "fake", "object": "chat.completion", "model": "fake-llm",
            "choices": [{"index": 0, "finish_reason": "tool_calls", "message": {
                "role": "assistant", "content": None,
                "tool_calls": [{"id": "call_0", "type": "function",
                                "function": {"name": function_name, "arguments": arguments}}]}}],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15}}


def _requested_function(body: dict[str, Any]) -> str:
    """The function the service forces (tools mode) or names (response_format modes)."""
    if body.get("tools"):
        return str(body["tools"][0]["function"]["name"])
    fmt = body.get("response_format") or {}
    return str((fmt.get("json_schema") or {}).get("name", "predict_next_states"))


class FakeLLMServer:
    """OpenAI-compatible ``/v1/chat/completions`` + ``/v1/models`` whose answers a test picks.

    Modes: ``ok`` (a well-formed safety answer ``LK``; a plan of a plausible shape),
    ``slow`` (sleeps ``delay_s`` first), ``garbage`` (a 200 whose body is not JSON),
    ``wrong_schema`` (a tool call with fields of the wrong names and types), ``nan``
    (waypoints ``NaN``, as Python's json writes them), ``http_500``.
    """

    def __init__(self) -> None:
        self.mode = "ok"
        self.delay_s = 5.0
        self.chat_requests = 0
        self.bodies: list[dict[str, Any]] = []
        self.auth_headers: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args: Any) -> None:  # keep the test output clean
                pass

            def _send(self, status: int, body: bytes, content_type: str = "application/json") -> None:
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:  # noqa: N802 - http.server's naming
                if self.path.rstrip("/").endswith("/models"):
                    self._send(200, json.dumps({"object": "list", "data": [{"id": "fake-llm"}]}).encode())
                else:
                    self._send(404, b'{"error": "not found"}')

            def do_POST(self) -> None:  # noqa: N802
                raw = self.rfile.read(int(self.headers.get("Content-Length") or 0))
                if server._stop.is_set():  # stopped: kept-alive connections die too, as with a crash
                    self.close_connection = True
                    return
                body = json.loads(raw or b"{}")
                with server._lock:
                    server.chat_requests += 1
                    server.bodies.append(body)
                    server.auth_headers.append(self.headers.get("Authorization", ""))
                    mode, delay = server.mode, server.delay_s
                if mode == "slow":
                    server._stop.wait(delay)  # past the service's deadline (returns early on shutdown)
                self._send(*server.answer(mode, _requested_function(body)))

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        # A client that gave up (deadline) leaves a broken pipe behind: not an error here.
        self._httpd.handle_error = lambda request, client_address: None  # type: ignore[method-assign]
        self.port = int(self._httpd.server_address[1])
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="fake-llm", daemon=True)
        self._thread.start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}/v1"

    @staticmethod
    def answer(mode: str, function_name: str) -> tuple[int, bytes]:
        if mode == "garbage":
            return 200, b'{"choices": [{"message": {"tool_calls": [{"function": {"argum'  # cut JSON
        if mode == "http_500":
            return 500, b'{"error": "model crashed"}'
        if mode == "wrong_schema":
            args = json.dumps({"waypoints": "left, then straight", "t1_x": "far", "action": "JUMP"})
        elif mode == "nan":
            args = json.dumps({"t1_x": float("nan"), "t1_y": float("nan"), "t2_x": float("inf"),
                               "t2_y": 0.0, "t3_x": float("-inf"), "t3_y": float("nan"), "reason": "nan"})
        elif function_name == "choose_action":
            args = json.dumps({"action": "LK", "reason": "fake server keeps the lane"})
        else:
            args = json.dumps({"t1_x": 1.0, "t1_y": 0.0, "t2_x": 2.0, "t2_y": 0.0, "t3_x": 3.0, "t3_y": 0.0,
                               "reason": "fake plan"})
        return 200, json.dumps(_chat_payload(args, function_name)).encode()

    def stop(self) -> None:
        """Shut the server down and close its socket: the port then refuses connections."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=10)


@pytest.fixture(scope="module")
def llm_server() -> Iterator[FakeLLMServer]:
    """A fake LLM server shared by a module's tests (and the service process they start)."""
    server = FakeLLMServer()
    try:
        yield server
    finally:
        server.stop()


# --- the counts, printed at the end of every run ------------------------------------------------


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    if not COUNTS and not FIGURES:
        return
    terminalreporter.section("reliability counts")
    keys = [k for k in ORDER if k in COUNTS] + sorted(k for k in COUNTS if k not in ORDER)
    for key in keys:
        terminalreporter.write_line(f"{key}: {COUNTS[key]}")
    for key, text in FIGURES.items():
        terminalreporter.write_line(f"{key}: {text}")
