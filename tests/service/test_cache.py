"""RetrievalCache against real Redis servers: keys, hits, misses, bypass, outage and recovery."""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
import pytest
import redis

from client.models import Action, CacheStatus
from service.cache import CacheConfig, RetrievalCache, decode_neighbours, encode_neighbours
from service.ports import Neighbour
from tests.service.conftest import RedisServer

NEIGHBOURS = [
    Neighbour(distance=0.125, maneuver=Action.LLC, future_dx_m=(30.1, 60.3, 90.2), future_dy_m=(-0.4, -1.9, -3.6),
              source="01/17/250", state={"vx_mps": 30.0, "front_gap_m": 41.5}),
    Neighbour(distance=1.0 / 3.0, maneuver=Action.LLC, future_dx_m=(29.0, 58.0, 87.5),
              future_dy_m=(-0.2, -1.1, -3.3), source="02/5/1000"),
]


class CountingSearch:
    def __init__(self, result: list[Neighbour]) -> None:
        self.result = result
        self.calls = 0

    def __call__(self) -> list[Neighbour]:
        self.calls += 1
        return self.result


def make_cache(url: str, prefix: str, **kw: Any) -> RetrievalCache:
    return RetrievalCache(CacheConfig(url=url, prefix=prefix, **kw))


def test_value_roundtrip_is_exact_and_compact() -> None:
    raw = encode_neighbours(NEIGHBOURS)
    assert b" " not in raw
    assert decode_neighbours(raw, 2, 3) == NEIGHBOURS
    with pytest.raises(ValueError, match="malformed"):
        decode_neighbours(b'[[1, "XX"]]', 2, 3)


def test_key_depends_on_cell_version_k_and_maneuver(closed_port_url: str) -> None:
    cache = make_cache(closed_port_url, "p", quantum=0.1)
    f = np.array([0.31, -1.24, 2.0], dtype=np.float32)
    key = cache.key(f, "kb1", 3, Action.LLC)
    assert key.startswith("p:ret:kb1:k3:LLC:q0.1:")
    # Same cell (every coordinate moves by less than the distance to its cell boundary) -> same key.
    assert cache.key(f + 0.01, "kb1", 3, Action.LLC) == key
    # A coordinate crossing a boundary (0.31 -> 0.36 crosses 0.35) -> another key.
    assert cache.key(f + np.array([0.05, 0, 0], dtype=np.float32), "kb1", 3, Action.LLC) != key
    assert cache.key(f, "kb2", 3, Action.LLC) != key
    assert cache.key(f, "kb1", 5, Action.LLC) != key
    assert cache.key(f, "kb1", 3, Action.RLC) != key
    assert cache.key(f, "kb1", 3, None).split(":")[4] == "any"
    with pytest.raises(ValueError, match="finite"):
        cache.key(np.array([np.nan, 0.0]), "kb1", 3, None)


def test_second_identical_lookup_hits(redis_6379: str, cache_prefix: str) -> None:
    cache = make_cache(redis_6379, cache_prefix, ttl_s=60)
    search = CountingSearch(NEIGHBOURS)
    f = np.array([0.5, 1.5, -0.25], dtype=np.float32)
    first, status1 = cache.lookup(f, "kbv", 2, Action.LLC, search)
    second, status2 = cache.lookup(f, "kbv", 2, Action.LLC, search)
    assert (status1, status2) == (CacheStatus.MISS, CacheStatus.HIT)
    assert search.calls == 1
    assert first == second == NEIGHBOURS
    # The entry is in Redis with the TTL asked for.
    client = redis.Redis.from_url(redis_6379)
    ttl = client.ttl(cache.key(f, "kbv", 2, Action.LLC))
    client.close()
    assert 0 < ttl <= 60
    # Another maneuver filter is another entry.
    _, status3 = cache.lookup(f, "kbv", 2, Action.RLC, search)
    assert status3 is CacheStatus.MISS and search.calls == 2


def test_malformed_entry_is_a_miss_and_is_replaced(redis_6379: str, cache_prefix: str) -> None:
    cache = make_cache(redis_6379, cache_prefix)
    f = np.zeros(4, dtype=np.float32)
    client = redis.Redis.from_url(redis_6379)
    client.set(cache.key(f, "kbv", 2, None), b"not json", ex=60)
    search = CountingSearch(NEIGHBOURS)
    assert cache.lookup(f, "kbv", 2, None, search)[1] is CacheStatus.MISS
    assert cache.lookup(f, "kbv", 2, None, search)[1] is CacheStatus.HIT
    client.close()


def _row(**change: Any) -> list[Any]:
    row = {"d": 0.1, "m": "LLC", "dx": [30.0, 60.0, 90.0], "dy": [-0.4, -1.9, -3.6], "src": "1/2/3",
           "state": {"vx_mps": 30.0}, **change}
    return [row["d"], row["m"], row["dx"], row["dy"], row["src"], row["state"]]


POISON: dict[str, bytes] = {
    # futures the planner cannot use (it made /plan answer 500 with an IndexError)
    "one future": json.dumps([_row(dx=[30.0], dy=[-0.4])]).encode(),
    "no future": json.dumps([_row(dx=[], dy=[])]).encode(),
    "two futures": json.dumps([_row(dx=[30.0, 60.0], dy=[-0.4, -1.9])]).encode(),
    # non-finite numbers (they made every waypoint null with validation passed)
    "NaN distance": json.dumps([_row(d=float("nan"))]).encode(),
    "infinite future": json.dumps([_row(dx=[30.0, float("inf"), 90.0])]).encode(),
    "infinite state": json.dumps([_row(state={"vx_mps": float("-inf")})]).encode(),
    "negative distance": json.dumps([_row(d=-1.0)]).encode(),
    "bool as a number": json.dumps([_row(dy=[True, -1.9, -3.6])]).encode(),
    # more than k (it was served whole), too large, too deep (RecursionError: a 500)
    "more than k": json.dumps([_row()] * 3).encode(),
    "20,000 neighbours": json.dumps([_row()] * 20_000).encode(),
    "100k-deep nesting": b"[" * 100_000 + b"]" * 100_000,
    "huge source": json.dumps([_row(src="x" * 10_000)]).encode(),
}


@pytest.mark.parametrize("name", list(POISON))
def test_a_poisoned_entry_is_refused_as_a_miss_and_replaced(redis_6379: str, cache_prefix: str, name: str) -> None:
    cache = make_cache(redis_6379, cache_prefix)
    f = np.ones(4, dtype=np.float32)
    client = redis.Redis.from_url(redis_6379)
    try:
        client.set(cache.key(f, "kbv", 2, Action.LLC), POISON[name], ex=60)
        with pytest.raises(ValueError, match="malformed cache value"):
            decode_neighbours(POISON[name], 2, 3)
        search, invalid = CountingSearch(NEIGHBOURS), CountingSearch([])
        assert cache.lookup(f, "kbv", 2, Action.LLC, search, on_invalid=invalid) == (NEIGHBOURS, CacheStatus.MISS)
        assert cache.lookup(f, "kbv", 2, Action.LLC, search, on_invalid=invalid) == (NEIGHBOURS, CacheStatus.HIT)
        assert search.calls == 1 and invalid.calls == 1  # replaced, and counted once
    finally:
        client.close()


def test_a_poisoned_entry_is_deleted_even_when_the_search_fails(redis_6379: str, cache_prefix: str) -> None:
    cache = make_cache(redis_6379, cache_prefix)
    f = np.full(4, 2.0, dtype=np.float32)
    key = cache.key(f, "kbv", 2, None)
    client = redis.Redis.from_url(redis_6379)
    try:
        client.set(key, POISON["NaN distance"], ex=60)

        def failing() -> list[Neighbour]:
            raise RuntimeError("index gone")

        with pytest.raises(RuntimeError):
            cache.lookup(f, "kbv", 2, None, failing)
        assert client.get(key) is None  # not left for the next call
    finally:
        client.close()


def test_disabled_cache_bypasses_without_redis() -> None:
    cache = make_cache("redis://127.0.0.1:1/0", "p", enabled=False)
    search = CountingSearch(NEIGHBOURS)
    assert cache.lookup(np.zeros(3), "v", 3, None, search) == (NEIGHBOURS, CacheStatus.BYPASS)
    assert not cache.enabled and not cache.ping()


def test_unreachable_redis_bypasses_fast_and_waits_before_retrying(closed_port_url: str) -> None:
    now = [100.0]
    cache = RetrievalCache(CacheConfig(url=closed_port_url, prefix="p", retry_s=5.0), clock=lambda: now[0])
    search = CountingSearch(NEIGHBOURS)
    t0 = time.perf_counter()
    assert cache.lookup(np.zeros(3), "v", 3, None, search) == (NEIGHBOURS, CacheStatus.BYPASS)
    assert time.perf_counter() - t0 < 1.0
    assert not cache.up
    assert cache.lookup(np.zeros(3), "v", 3, None, search)[1] is CacheStatus.BYPASS
    assert search.calls == 2  # every answer is still computed


def test_outage_then_recovery(redis_server: RedisServer, cache_prefix: str) -> None:
    """Stop our own redis-server mid-test: bypass; restart it: the cache hits again after the retry window."""
    cache = make_cache(redis_server.url, cache_prefix, retry_s=0.2, timeout_s=0.05)
    search = CountingSearch(NEIGHBOURS)
    f = np.array([1.0, 2.0], dtype=np.float32)
    assert cache.lookup(f, "v", 2, None, search)[1] is CacheStatus.MISS
    assert cache.lookup(f, "v", 2, None, search)[1] is CacheStatus.HIT
    redis_server.stop()
    assert cache.lookup(f, "v", 2, None, search) == (NEIGHBOURS, CacheStatus.BYPASS)
    assert not cache.up and not cache.ping()
    redis_server.start()  # same port, empty (no persistence)
    time.sleep(0.25)  # past the retry window
    assert cache.lookup(f, "v", 2, None, search)[1] is CacheStatus.MISS
    assert cache.up
    assert cache.lookup(f, "v", 2, None, search)[1] is CacheStatus.HIT


def test_stalled_redis_times_out_into_bypass(redis_server: RedisServer, cache_prefix: str) -> None:
    """A Redis that stops answering costs one short timeout per retry window, not the stall."""
    cache = make_cache(redis_server.url, cache_prefix, timeout_s=0.05, retry_s=60.0)
    search = CountingSearch(NEIGHBOURS)
    f = np.array([3.0], dtype=np.float32)
    assert cache.ping()
    redis_server.pause()
    try:
        t0 = time.perf_counter()
        result, status = cache.lookup(f, "v", 2, None, search)
        first_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, status2 = cache.lookup(f, "v", 2, None, search)
        second_s = time.perf_counter() - t0
    finally:
        redis_server.resume()
    assert status is CacheStatus.BYPASS and result == NEIGHBOURS
    assert first_s < 0.5  # one 50 ms timeout plus scheduling slack on a shared machine
    assert status2 is CacheStatus.BYPASS and second_s < 0.04  # inside the retry window: Redis not touched
