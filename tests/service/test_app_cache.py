"""/plan with the real Redis cache: hits, misses, bypass, outage and recovery with readiness."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from service.app import create_app
from tests.service.conftest import Body, MakeSettings, RedisServer


def cache_counts(client: TestClient) -> dict[str, float]:
    for family in text_string_to_metric_families(client.get("/metrics").text):
        if family.name == "highwayllm_cache_lookups":
            return {s.labels["result"]: s.value for s in family.samples if s.name.endswith("_total")}
    raise AssertionError("no highwayllm_cache_lookups metric")


def plan(client: TestClient, body: dict[str, Any], action: str = "LLC") -> dict[str, Any]:
    r = client.post("/plan", json={**body, "action": action})
    assert r.status_code == 200, r.text
    return r.json()


def strip_timing(body: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in body.items() if k not in ("timing", "cache")}


def test_second_identical_request_hits(make_settings: MakeSettings, example_body: Body, redis_6379: str) -> None:
    with TestClient(create_app(make_settings(redis_url=redis_6379))) as c:
        assert cache_counts(c) == {"hit": 0.0, "miss": 0.0, "bypass": 0.0}
        first, second = plan(c, example_body), plan(c, example_body)
        assert (first["cache"], second["cache"]) == ("miss", "hit")
        assert strip_timing(first) == strip_timing(second)  # same neighbours, same plan
        assert "retrieval" in first["timing"]["stages_ms"] and "retrieval" not in second["timing"]["stages_ms"]
        # Another maneuver filter is another key: a miss.
        assert plan(c, example_body, "RLC")["cache"] == "miss"
        assert cache_counts(c) == {"hit": 1.0, "miss": 2.0, "bypass": 0.0}


def test_a_translated_state_is_the_same_retrieval(make_settings: MakeSettings, example_body: Body) -> None:
    """Absolute x is not a feature: the whole scene 380 m further on has the same key, so it hits."""
    import copy

    with TestClient(create_app(make_settings())) as c:
        assert plan(c, example_body)["cache"] == "miss"
        moved = copy.deepcopy(example_body)
        for vehicle in [moved["observation"]["ego"], *moved["observation"]["surrounding"]]:
            vehicle["x_m"] += 380.0
        answer = plan(c, moved)
        assert answer["cache"] == "hit"
        assert answer["waypoints"][0]["x_m"] > 380.0 + example_body["observation"]["ego"]["x_m"]


def test_disabled_cache_bypasses_and_readiness_says_disabled(make_settings: MakeSettings, example_body: Body) -> None:
    with TestClient(create_app(make_settings(cache_enabled=False))) as c:
        assert plan(c, example_body)["cache"] == plan(c, example_body)["cache"] == "bypass"
        r = c.get("/readyz")
        assert r.status_code == 200 and r.json()["parts"]["redis"] == "disabled"


def test_redis_down_at_start_answers_correctly_and_is_degraded(make_settings: MakeSettings, example_body: Body,
                                                               closed_port_url: str) -> None:
    with TestClient(create_app(make_settings())) as good:
        reference = plan(good, example_body)
    with TestClient(create_app(make_settings(redis_url=closed_port_url))) as c:
        t0 = time.perf_counter()
        answer = plan(c, example_body)
        assert time.perf_counter() - t0 < 2.0
        assert answer["cache"] == "bypass"
        assert strip_timing(answer) == strip_timing(reference)
        r = c.get("/readyz")
        assert r.status_code == 503
        assert r.json()["status"] == "degraded" and r.json()["down"] == ["redis"]
        assert cache_counts(c)["bypass"] == 1.0


def test_outage_mid_run_then_ready_again(make_settings: MakeSettings, example_body: Body,
                                         redis_server: RedisServer) -> None:
    """Our own redis-server is killed mid-test and restarted: degraded, then ready, then hits again."""
    settings = make_settings(redis_url=redis_server.url, redis_retry_s=0.2)
    with TestClient(create_app(settings)) as c:
        assert plan(c, example_body)["cache"] == "miss"
        assert plan(c, example_body)["cache"] == "hit"
        assert c.get("/readyz").status_code == 200
        redis_server.stop()
        down = plan(c, example_body)
        assert down["cache"] == "bypass" and len(down["neighbours"]) == 3
        r = c.get("/readyz")
        assert r.status_code == 503 and r.json()["down"] == ["redis"]
        assert plan(c, example_body)["cache"] == "bypass"  # within the retry window: not even tried
        redis_server.start()  # same port, empty
        deadline = time.monotonic() + 5.0  # the probe waits out the retry window, then reconnects
        while (r := c.get("/readyz")).status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert r.status_code == 200 and r.json()["status"] == "ready"
        assert plan(c, example_body)["cache"] == "miss"
        assert plan(c, example_body)["cache"] == "hit"
        metrics = c.get("/metrics").text
        assert "highwayllm_redis_up 1.0" in metrics


def test_start_up_log_hides_the_redis_password(make_settings: MakeSettings, closed_port_url: str,
                                               caplog: pytest.LogCaptureFixture) -> None:
    from service.app import build_services
    from service.metrics import Metrics

    url = closed_port_url.replace("redis://", "redis://:hunter2-pw@")
    with caplog.at_level("INFO"):
        services = build_services(make_settings(redis_url=url), Metrics())
        services.close()
    assert "redis cache at" in caplog.text and ":***@" in caplog.text
    assert "hunter2-pw" not in caplog.text
