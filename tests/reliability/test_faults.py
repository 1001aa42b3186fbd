"""Fault injection on a real stack: uvicorn in a subprocess, a Redis of our own, a fake LLM server.

* Redis stopped, restarted and frozen (SIGSTOP) while clients keep sending: every request
  still succeeds, the cache says ``bypass``, ``/readyz`` says degraded naming redis, and the
  cache hits again once Redis is back.
* The LLM server (backend ``openai``) slow past the deadline (alone and with 8 clients at
  once), answering garbage, the wrong schema, NaN waypoints or HTTP 500, gone mid-run (its
  port closed), and never there (a closed port from the start): ``/plan`` answers from the
  fallback planner within the deadline plus a margin and names the failed check;
  ``/safety-check`` keeps the lane and says why; ``/readyz`` names the llm when it is down.

The numbers of faults injected and requests sent are printed in the run's summary.
"""

from __future__ import annotations

import copy
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.conftest import REDIS_6379_URL, FakeLLMServer, RedisServer, ServiceProcess, free_port
from tests.reliability.counts import count

pytestmark = [pytest.mark.slow, pytest.mark.redis]

LLM_TIMEOUT_S = 1.0  # the service's LLM deadline in these tests [s]
#: Allowance over the deadline for the fallback, HTTP and a loaded 2-core machine [s].
MARGIN_S = 1.5
#: The service's own allowance over the LLM timeout before it answers anyway
#: (Settings.llm_deadline_margin_s, default) [s].
SERVICE_DEADLINE_MARGIN_S = 0.5
REDIS_RETRY_S = 0.3  # the service retries a failed Redis after this long [s]

Body = dict[str, Any]


def _obs(example_body: Body, vx_mps: float) -> Body:
    """The example observation at another speed (a different retrieval, hence cache key)."""
    b = copy.deepcopy(example_body)
    b["observation"]["ego"]["vx_mps"] = vx_mps
    return b


class Traffic:
    """A thread sending /decide and /plan (varied states) until stopped; records every failure."""

    def __init__(self, url: str, example_body: Body) -> None:
        self.url = url
        self.example_body = example_body
        self.sent = 0
        self.failures: list[str] = []
        self.cache_statuses: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="traffic", daemon=True)

    def _run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=5.0) as c:
            i = 0
            while not self._stop.is_set():
                i += 1
                path = "/plan" if i % 2 else "/decide"
                body = _obs(self.example_body, 20.0 + (i % 200) * 0.1)
                self.sent += 1
                try:
                    r = c.post(path, json=body)
                except httpx.HTTPError as exc:
                    self.failures.append(f"{path}: {type(exc).__name__}: {exc}")
                    continue
                if r.status_code != 200:
                    self.failures.append(f"{path}: HTTP {r.status_code}: {r.text[:200]}")
                elif path == "/plan":
                    self.cache_statuses.append(r.json()["cache"])
                time.sleep(0.01)

    def __enter__(self) -> Traffic:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        count("fault-injection requests sent", self.sent)


def _post(c: httpx.Client, path: str, body: Body) -> httpx.Response:
    count("fault-injection requests sent")
    return c.post(path, json=body)


def _readyz(c: httpx.Client) -> httpx.Response:
    count("fault-injection requests sent")
    return c.get("/readyz")


def _cache_of_repeated_plan(c: httpx.Client, body: Body) -> list[str]:
    """The cache status of the same /plan sent twice."""
    statuses = []
    for _ in range(2):
        r = _post(c, "/plan", body)
        assert r.status_code == 200, r.text
        statuses.append(r.json()["cache"])
    return statuses


def _wait_for(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} not within {timeout_s} s")
        time.sleep(0.05)


# --- Redis ---------------------------------------------------------------------------------------


def test_redis_outage_mid_run(redis_server: RedisServer, kb_dir: Path, tmp_path: Path, example_body: Body) -> None:
    service = ServiceProcess(tmp_path, {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": redis_server.url,
        "HIGHWAYLLM_REDIS_RETRY_S": str(REDIS_RETRY_S), "HIGHWAYLLM_CACHE_PREFIX": "faults"}, access_log=False)
    service.start()
    probe = _obs(example_body, 31.7)
    try:
        with httpx.Client(base_url=service.url, timeout=5.0) as c, Traffic(service.url, example_body) as traffic:
            r = _readyz(c)
            assert r.status_code == 200 and r.json()["parts"]["redis"] == "ok", r.text
            assert _cache_of_repeated_plan(c, probe) == ["miss", "hit"]

            # Fault 1: Redis stopped. Requests keep succeeding, bypassing the cache.
            redis_server.stop()
            count("faults injected")
            _wait_for(lambda: _post(c, "/plan", probe).json()["cache"] == "bypass", 5.0, "bypass after the stop")
            for vx in (25.0, 26.0, 27.0):
                r = _post(c, "/plan", _obs(example_body, vx))
                assert r.status_code == 200 and r.json()["cache"] == "bypass", r.text
                assert len(r.json()["waypoints"]) == 3
            r = _post(c, "/decide", probe)
            assert r.status_code == 200, r.text
            r = _readyz(c)
            assert r.status_code == 503, r.text
            ready = r.json()
            assert ready["status"] == "degraded" and "redis" in ready["down"] and ready["parts"]["redis"] == "down"
            time.sleep(0.5)  # traffic keeps flowing through the outage

            # Redis back (empty: nothing persisted): the cache misses, then hits again.
            redis_server.start()
            _wait_for(lambda: _readyz(c).status_code == 200, 10.0, "ready again after the restart")
            _wait_for(lambda: _post(c, "/plan", probe).json()["cache"] == "hit", 10.0, "a cache hit after the restart")

            # Fault 2: Redis frozen (SIGSTOP): connections hang; each call is bounded by the Redis timeout.
            redis_server.pause()
            count("faults injected")
            try:
                t0 = time.perf_counter()
                statuses = [_post(c, "/plan", _obs(example_body, vx)) for vx in (21.0, 22.0, 23.0)]
                elapsed_s = time.perf_counter() - t0
                assert all(r.status_code == 200 for r in statuses), [r.text for r in statuses]
                assert "bypass" in [r.json()["cache"] for r in statuses]
                assert elapsed_s < 3.0, f"3 requests took {elapsed_s:.2f} s with Redis frozen"
                r = _readyz(c)
                assert r.status_code == 503 and "redis" in r.json()["down"], r.text
            finally:
                redis_server.resume()
            _wait_for(lambda: _post(c, "/plan", probe).json()["cache"] == "hit", 10.0, "a hit after the freeze")
            time.sleep(0.3)
        assert traffic.failures == [], traffic.failures[:5]
        assert traffic.sent > 20, traffic.sent
        seen = set(traffic.cache_statuses)  # the background traffic saw the outage and the cache working
        assert "bypass" in seen and seen & {"miss", "hit"}, seen
    finally:
        service.stop()
    log = service.log_text()
    assert "Traceback" not in log, log[-3000:]
    assert "unreachable" in log and "is back" in log  # the outage and the recovery are logged


# --- the LLM server -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def llm_service(llm_server: FakeLLMServer, kb_dir: Path,
                tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    service = ServiceProcess(tmp_path_factory.mktemp("llm-faults"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "openai",
        "HIGHWAYLLM_OPENAI_BASE_URL": llm_server.base_url, "HIGHWAYLLM_OPENAI_MODEL": "fake-llm",
        "HIGHWAYLLM_LLM_TIMEOUT_S": str(LLM_TIMEOUT_S), "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"llm-faults-{uuid.uuid4().hex[:8]}"}, access_log=False)
    service.start()
    try:
        yield service
    finally:
        service.stop()


@pytest.fixture
def http(llm_service: ServiceProcess) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=llm_service.url, timeout=10.0) as client:
        yield client


def _timed(c: httpx.Client, path: str, body: Body) -> tuple[Body, float]:
    t0 = time.perf_counter()
    r = _post(c, path, body)
    elapsed_s = time.perf_counter() - t0
    assert r.status_code == 200, (path, r.status_code, r.text)
    return r.json(), elapsed_s


def _assert_plan_falls_back(c: httpx.Client, example_body: Body, check: str) -> None:
    plan, elapsed_s = _timed(c, "/plan", {**example_body, "action": "LLC"})
    assert elapsed_s < LLM_TIMEOUT_S + MARGIN_S, f"/plan took {elapsed_s:.2f} s"
    assert plan["source"] == "fallback", plan
    assert plan["validation"] == {"passed": False, "failed_checks": [check]}, plan["validation"]
    assert check in plan["reason"] and len(plan["waypoints"]) == 3
    assert plan["action"] == "LLC"


def _assert_safety_keeps_the_lane(c: httpx.Client, example_body: Body, check: str) -> None:
    safe, elapsed_s = _timed(c, "/safety-check", {**example_body, "proposed_action": "LLC"})
    assert elapsed_s < LLM_TIMEOUT_S + MARGIN_S, f"/safety-check took {elapsed_s:.2f} s"
    assert safe["source"] == "fallback" and safe["executed_action"] == "LK", safe
    assert safe["agreed"] is False and safe["llm_action"] is None and not safe["fast_path"]
    assert check in safe["reason"] and "Gap acceptance" in safe["reason"], safe["reason"]


def test_llm_healthy_answers_are_used(llm_server: FakeLLMServer, http: httpx.Client, example_body: Body) -> None:
    """The baseline: with the fake server answering well, /safety-check uses the LLM's answer."""
    llm_server.mode = "ok"
    safe, _ = _timed(http, "/safety-check", {**example_body, "proposed_action": "LLC"})
    assert safe["source"] == "llm" and safe["llm_action"] == "LK" and safe["executed_action"] == "LK", safe
    assert _readyz(http).json()["parts"]["llm"] == "ok"


def test_llm_slower_than_the_deadline(llm_server: FakeLLMServer, http: httpx.Client, example_body: Body) -> None:
    llm_server.mode, llm_server.delay_s = "slow", 4 * LLM_TIMEOUT_S
    count("faults injected")
    _assert_plan_falls_back(http, example_body, "llm_timeout")
    _assert_safety_keeps_the_lane(http, example_body, "llm_timeout")
    # Proposing LK never waits for the LLM.
    safe, elapsed_s = _timed(http, "/safety-check", {**example_body, "proposed_action": "LK"})
    assert safe["fast_path"] and safe["executed_action"] == "LK" and elapsed_s < 0.5


def test_llm_slow_under_concurrent_clients(llm_server: FakeLLMServer, llm_service: ServiceProcess,
                                          example_body: Body) -> None:
    """8 clients at once with the LLM hanging: none waits in a queue past the deadline.

    Each answer is the fallback (``llm_timeout``, the service's hard ``llm_deadline``, or
    ``llm_busy`` when the LLM pool is full) or a clean 503 ``overloaded`` with
    ``Retry-After``, all within the deadline plus the service's margin plus ours.
    """
    llm_server.mode, llm_server.delay_s = "slow", 4 * LLM_TIMEOUT_S
    count("faults injected")
    clients = 8

    def one(i: int) -> tuple[httpx.Response, float]:
        body = {**_obs(example_body, 24.0 + i), "action": "LLC"}
        with httpx.Client(base_url=llm_service.url, timeout=30.0) as c:
            t0 = time.perf_counter()
            r = _post(c, "/plan", body)
            return r, time.perf_counter() - t0

    with ThreadPoolExecutor(max_workers=clients) as pool:
        results = list(pool.map(one, range(clients)))
    limit_s = LLM_TIMEOUT_S + SERVICE_DEADLINE_MARGIN_S + MARGIN_S
    fallbacks = 0
    for r, elapsed_s in results:
        assert elapsed_s < limit_s, f"a /plan took {elapsed_s:.2f} s (limit {limit_s:.1f} s): queued past the deadline"
        if r.status_code == 503:
            assert r.json()["code"] == "overloaded" and "retry-after" in r.headers, r.text
            continue
        assert r.status_code == 200, r.text
        plan = r.json()
        assert plan["source"] == "fallback" and plan["validation"]["failed_checks"] in (
            ["llm_timeout"], ["llm_deadline"], ["llm_busy"]), plan["validation"]
        fallbacks += 1
    assert fallbacks >= 1, [r.status_code for r, _ in results]


@pytest.mark.parametrize(("mode", "plan_check", "safety_check"), [
    ("garbage", "schema", "schema"),  # a 200 whose body is cut JSON
    ("wrong_schema", "schema", "schema"),  # fields of the wrong names and types
    ("nan", "finite", "schema"),  # NaN / inf waypoints; the safety answer has no action at all
    ("http_500", "llm_unavailable", "llm_unavailable"),
])
def test_malformed_llm_output(llm_server: FakeLLMServer, http: httpx.Client, example_body: Body, mode: str,
                              plan_check: str, safety_check: str) -> None:
    llm_server.mode = mode
    count("faults injected")
    _assert_plan_falls_back(http, example_body, plan_check)
    _assert_safety_keeps_the_lane(http, example_body, safety_check)


def test_llm_server_gone(llm_server: FakeLLMServer, http: httpx.Client, example_body: Body,
                         llm_service: ServiceProcess) -> None:
    """Last of the module: the fake server shuts down and its port is closed (connection refused)."""
    llm_server.mode = "ok"
    llm_server.stop()
    count("faults injected")
    for _ in range(2):  # the first call may meet a stale pooled connection, the second a refused connect
        _assert_plan_falls_back(http, example_body, "llm_unavailable")
        _assert_safety_keeps_the_lane(http, example_body, "llm_unavailable")
    r = _readyz(http)
    assert r.status_code == 503 and r.json()["status"] == "degraded" and "llm" in r.json()["down"], r.text
    # /decide needs no LLM: unaffected.
    assert _post(http, "/decide", example_body).status_code == 200
    assert "Traceback" not in llm_service.log_text(), llm_service.log_text()[-3000:]


def test_llm_at_a_closed_port_from_the_start(kb_dir: Path, tmp_path: Path, example_body: Body) -> None:
    """Nothing ever listened at the LLM's URL: the service starts, says degraded (llm), and falls back."""
    service = ServiceProcess(tmp_path, {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "openai",
        "HIGHWAYLLM_OPENAI_BASE_URL": f"http://127.0.0.1:{free_port()}/v1", "HIGHWAYLLM_OPENAI_MODEL": "nowhere",
        "HIGHWAYLLM_LLM_TIMEOUT_S": str(LLM_TIMEOUT_S), "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": f"llm-closed-{uuid.uuid4().hex[:8]}"}, access_log=False)
    service.start()
    count("faults injected")
    try:
        with httpx.Client(base_url=service.url, timeout=10.0) as c:
            r = _readyz(c)
            assert r.status_code == 503 and r.json()["down"] == ["llm"], r.text
            _assert_plan_falls_back(c, example_body, "llm_unavailable")
            _assert_safety_keeps_the_lane(c, example_body, "llm_unavailable")
    finally:
        service.stop()
