"""Poisoned cache entries against a real service (uvicorn subprocess) and the real Redis on 6379.

Anyone who can write to the cache's Redis (it is unauthenticated by default), or another
version of the service, may leave a value the planner cannot use. Each value below replaces
the entry a ``/plan`` has just stored; the next ``/plan`` of the same state must answer 200
with finite waypoints and at most ``retrieval_k`` neighbours (a miss), delete the bad value
(the entry then holds a fresh search), and count it in ``/metrics``
(``highwayllm_cache_invalid_entries_total``).
"""

from __future__ import annotations

import json
import math
import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis

from tests.reliability.conftest import REDIS_6379_URL, ServiceProcess
from tests.reliability.counts import count

pytestmark = [pytest.mark.slow, pytest.mark.redis]

K = 3  # the service's retrieval_k here (its default)
PREFIX = f"cache-entries-{uuid.uuid4().hex[:8]}"


def _row(**change: Any) -> list[Any]:
    """One cached neighbour as the service writes it, with ``change`` applied."""
    row = {"d": 0.1, "m": "LLC", "dx": [30.0, 60.0, 90.0], "dy": [-0.4, -1.9, -3.6], "src": "1/2/3",
           "state": {"vx_mps": 30.0}, **change}
    return [row["d"], row["m"], row["dx"], row["dy"], row["src"], row["state"]]


#: Values the issue names (issue 19 item 2): before, each was a 500, null waypoints or served whole.
POISON: dict[str, bytes] = {
    "futures of length 1": json.dumps([_row(dx=[30.0], dy=[-0.4])]).encode(),
    "NaN distance": json.dumps([_row(d=float("nan"))]).encode(),
    "Infinity in a future": json.dumps([_row(dx=[30.0, float("inf"), 90.0])]).encode(),
    "100k-deep JSON": b"[" * 100_000 + b"]" * 100_000,
    "20,000 neighbours more than retrieval_k": json.dumps([_row()] * (K + 20_000)).encode(),
}


@pytest.fixture(scope="module")
def service(kb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    proc = ServiceProcess(tmp_path_factory.mktemp("cache-entries"), {
        "HIGHWAYLLM_KB_DIR": str(kb_dir), "HIGHWAYLLM_LLM_BACKEND": "none", "HIGHWAYLLM_REDIS_URL": REDIS_6379_URL,
        "HIGHWAYLLM_CACHE_PREFIX": PREFIX, "HIGHWAYLLM_RETRIEVAL_K": str(K)}, access_log=False)
    proc.start()
    try:
        yield proc
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def store() -> Iterator[redis.Redis]:
    client = redis.Redis.from_url(REDIS_6379_URL)
    try:
        yield client
    finally:
        for key in client.scan_iter(f"{PREFIX}:*"):
            client.delete(key)
        client.close()


def _invalid_count(c: httpx.Client) -> float:
    m = re.search(r"^highwayllm_cache_invalid_entries_total (\S+)$", c.get("/metrics").text, re.M)
    assert m, "/metrics has no highwayllm_cache_invalid_entries_total"
    return float(m.group(1))


@pytest.mark.parametrize("name", list(POISON))
def test_a_poisoned_entry_is_a_counted_deleted_miss(service: ServiceProcess, store: redis.Redis,
                                                    example_body: dict[str, Any], name: str) -> None:
    body = {**example_body, "action": "LLC"}
    with httpx.Client(base_url=service.url, timeout=10.0) as c:
        assert c.post("/plan", json=body).status_code == 200  # the entry of this state exists now
        (key,) = store.keys(f"{PREFIX}:ret:*")
        store.set(key, POISON[name], ex=60)
        before = _invalid_count(c)
        r = c.post("/plan", json=body)
        count("cache poisonings")
        assert r.status_code == 200, r.text[:500]
        plan = r.json()
        assert plan["cache"] == "miss" and len(plan["neighbours"]) <= K
        assert all(isinstance(w[a], float) and math.isfinite(w[a]) for w in plan["waypoints"] for a in ("x_m", "y_m"))
        assert _invalid_count(c) == before + 1
        stored = store.get(key)  # the bad value is gone: the entry holds the fresh search
        assert stored is not None and stored != POISON[name] and len(json.loads(stored)) <= K
        assert c.post("/plan", json=body).json()["cache"] == "hit"
