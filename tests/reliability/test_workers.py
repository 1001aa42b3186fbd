"""``highwayllm serve --workers 2``: two uvicorn workers on one port, /metrics summed over them,
a worker that dies replaced without a failed request."""

from __future__ import annotations

import os
import re
import signal
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.reliability.conftest import ServiceProcess

pytestmark = [pytest.mark.slow, pytest.mark.redis]


def _workers(supervisor: int) -> set[int]:
    """The supervisor's uvicorn workers (spawned children; spawn's resource tracker is not one)."""
    out = set()
    for pid in Path(f"/proc/{supervisor}/task/{supervisor}/children").read_text().split():
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        if "spawn_main" in cmd:
            out.add(int(pid))
    return out


def _wait_workers(supervisor: int, n: int, timeout_s: float = 120.0, url: str = "") -> set[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pids = _workers(supervisor)
        if len(pids) == n:
            return pids
        time.sleep(0.2)
    pytest.fail(f"{n} workers not up within {timeout_s:.0f} s: {_workers(supervisor)}")


def _decide_count(metrics: str) -> float:
    return sum(float(v) for v in re.findall(
        r'^highwayllm_http_requests_total\{endpoint="/decide",method="POST",status="200"\} (\S+)$', metrics, re.M))


@pytest.fixture(scope="module")
def two_workers(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    work = tmp_path_factory.mktemp("workers")
    metrics_dir = work / "metrics"
    metrics_dir.mkdir()
    svc = ServiceProcess(work, {"HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none",
                                "HIGHWAYLLM_REDIS_URL": "redis://127.0.0.1:6379/0",
                                "HIGHWAYLLM_CACHE_PREFIX": f"test-workers-{os.getpid()}",
                                "PROMETHEUS_MULTIPROC_DIR": str(metrics_dir)}, access_log=False)
    svc.args += ["--workers", "2"]
    svc.start(timeout_s=180.0)
    try:
        yield svc, metrics_dir
    finally:
        svc.stop()


def test_two_workers_answer_and_metrics_add_up(two_workers: Any, example_body: dict[str, Any]) -> None:
    svc, metrics_dir = two_workers
    assert svc.proc is not None
    pids = _wait_workers(svc.proc.pid, 2)
    before = _decide_count(httpx.get(f"{svc.url}/metrics", timeout=10).text)

    def one(_: int) -> int:  # a new connection each: the kernel hands it to either worker
        return httpx.post(f"{svc.url}/decide", json=example_body,
                          timeout=30).status_code

    with ThreadPoolExecutor(8) as pool:
        codes = list(pool.map(one, range(80)))
    assert codes == [200] * 80
    # Every worker's series lands in the folder; /metrics (from either worker) sums them.
    writers = {int(m.group(1)) for f in metrics_dir.glob("counter_*.db") if (m := re.match(r"counter_(\d+)", f.stem))}
    assert writers == pids, (writers, pids)
    after = _decide_count(httpx.get(f"{svc.url}/metrics", timeout=10).text)
    assert after - before == 80


def test_a_dead_worker_is_replaced_and_no_request_fails(two_workers: Any, example_body: dict[str, Any]) -> None:
    svc, _ = two_workers
    assert svc.proc is not None
    victim, *_ = sorted(_wait_workers(svc.proc.pid, 2))
    os.kill(victim, signal.SIGKILL)
    # The requests after the kill: the surviving worker answers while uvicorn starts a new one.
    with httpx.Client(base_url=svc.url, timeout=30) as c:
        for _ in range(20):
            assert c.post("/decide", json=example_body).status_code == 200
    pids = _wait_workers(svc.proc.pid, 2)
    assert victim not in pids
    assert svc.proc.poll() is None
