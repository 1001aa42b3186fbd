"""``/readyz`` on a real stack (uvicorn subprocess, a redis-server of the test's own).

* A flood of anonymous ``/readyz`` while Redis is frozen (SIGSTOP) leaves ``/plan`` alone:
  the probe runs on a thread of its own, one at a time, and respects the cache's back-off
  (before: every probe took a planning thread for the whole Redis timeout, and /plan's p50
  went from milliseconds to over a second).
* Redis that answers but refuses writes (``maxmemory`` with ``noeviction``) is not "ok",
  and the log says so once instead of flipping "unreachable" / "is back" on every lookup.
"""

from __future__ import annotations

import asyncio
import copy
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from tests.reliability.conftest import RedisServer, ServiceProcess
from tests.reliability.counts import count, note

pytestmark = [pytest.mark.slow, pytest.mark.redis]

FLOOD_CLIENTS = 48  # concurrent /readyz clients
FREEZE_S = 3.0  # how long Redis is frozen [s]

Body = dict[str, Any]


def _service(tmp_path: Path, kb_dir: Path, redis_url: str, **env: str) -> ServiceProcess:
    return ServiceProcess(tmp_path, {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": redis_url,
        "HIGHWAYLLM_CACHE_PREFIX": "readiness", **env}, access_log=False).start()


class ReadyzFlood:
    """``FLOOD_CLIENTS`` asyncio clients GETting /readyz back to back, in one thread."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)

    async def _client(self, c: httpx.AsyncClient) -> None:
        while not self._stop.is_set():
            try:
                await c.get("/readyz")
            except httpx.HTTPError:
                pass
            self.sent += 1

    async def _run(self) -> None:
        limits = httpx.Limits(max_connections=FLOOD_CLIENTS)
        async with httpx.AsyncClient(base_url=self.url, timeout=30.0, limits=limits) as c:
            await asyncio.gather(*(self._client(c) for _ in range(FLOOD_CLIENTS)))

    def __enter__(self) -> ReadyzFlood:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60)
        count("readiness requests sent", self.sent)


def _plans_for(c: httpx.Client, example_body: Body, seconds: float) -> list[float]:
    """Send /plan (a new state each time) for ``seconds``; the latency of each [s]."""
    latencies = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        body = copy.deepcopy(example_body)
        body["observation"]["ego"]["vx_mps"] = 20.0 + len(latencies) % 100 * 0.1
        t0 = time.perf_counter()
        r = c.post("/plan", json=body)
        latencies.append(time.perf_counter() - t0)
        assert r.status_code == 200, r.text
    count("readiness requests sent", len(latencies))
    return latencies


def test_a_readyz_flood_during_a_redis_freeze_leaves_plan_alone(redis_server: RedisServer, kb_dir: Path,
                                                                tmp_path: Path, example_body: Body) -> None:
    service = _service(tmp_path, kb_dir, redis_server.url)
    try:
        with httpx.Client(base_url=service.url, timeout=30.0) as c:
            calm = _plans_for(c, example_body, FREEZE_S)
            redis_server.pause()
            try:
                with ReadyzFlood(service.url):
                    time.sleep(0.3)
                    stalled = _plans_for(c, example_body, FREEZE_S)
                    r = c.get("/readyz")
            finally:
                redis_server.resume()
    finally:
        service.stop()
    calm_p50, stalled_p50 = statistics.median(calm), statistics.median(stalled)
    note("/plan with a /readyz flood and Redis frozen",
         f"{len(stalled)} answers in {FREEZE_S:g} s, p50 {stalled_p50 * 1000:.0f} ms "
         f"(calm: {len(calm)} answers, p50 {calm_p50 * 1000:.0f} ms)")
    assert r.status_code == 503 and r.json()["parts"]["redis"] == "down", r.text
    assert stalled_p50 < max(0.25, 4 * calm_p50), f"/plan p50 {stalled_p50:.3f} s (calm {calm_p50:.3f} s)"
    # Starved, /plan got 1.4 % of its calm answers (44 of 3,088). The flood's own clients share the
    # 2 cores with the service, so a fair share is well below 100 %: 24-54 % measured; 10 % is the bound.
    assert len(stalled) >= len(calm) / 10, (len(stalled), len(calm))


def test_redis_that_refuses_writes_is_not_ready(redis_server: RedisServer, kb_dir: Path, tmp_path: Path,
                                                example_body: Body) -> None:
    service = _service(tmp_path, kb_dir, redis_server.url, HIGHWAYLLM_REDIS_RETRY_S="0.05")
    admin = redis.Redis(port=redis_server.port)
    try:
        with httpx.Client(base_url=service.url, timeout=10.0) as c:
            assert c.get("/readyz").json()["parts"]["redis"] == "ok"
            admin.config_set("maxmemory-policy", "noeviction")
            admin.config_set("maxmemory", 1)  # every write: OOM command not allowed
            _plans_for(c, example_body, 1.5)  # misses that cannot be stored
            r = c.get("/readyz")
            assert r.status_code == 503 and r.json()["parts"]["redis"] == "down", r.text
            admin.config_set("maxmemory", 0)
            deadline = time.monotonic() + 5.0
            while c.get("/readyz").status_code != 200:
                assert time.monotonic() < deadline, "not ready again once Redis takes writes"
                time.sleep(0.1)
    finally:
        admin.close()
        service.stop()
    log = service.log_text()
    flips = log.count("redis cache unreachable") + log.count("is back")
    assert flips <= 2, f"the log flipped {flips} times: {log[-1500:]}"
