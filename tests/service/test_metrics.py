"""/metrics parses as Prometheus text and counts what happened, per app."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from client.models import Action, Observation
from service.app import create_app
from service.deps import Services, get_services
from service.llm.base import LLMTask, LLMTimeoutError
from tests.service.conftest import Body, MakeSettings


def samples(client: TestClient) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    out = {}
    for family in text_string_to_metric_families(r.text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def value(s: dict, name: str, **labels: str) -> float:
    return s.get((name, tuple(sorted(labels.items()))), 0.0)


def test_request_counts_and_latency_histograms_per_endpoint(make_settings: MakeSettings, example_body: Body) -> None:
    with TestClient(create_app(make_settings())) as c:
        for _ in range(3):
            c.post("/decide", json=example_body)
        c.post("/plan", json={**example_body, "action": "LK"})
        c.post("/plan", json={**example_body, "action": "LK"})
        c.post("/decide", json={"observation": 1})
        c.get("/no/such/path")
        s = samples(c)
    assert value(s, "highwayllm_http_requests_total", endpoint="/decide", method="POST", status="200") == 3
    assert value(s, "highwayllm_http_requests_total", endpoint="/decide", method="POST", status="422") == 1
    assert value(s, "highwayllm_http_requests_total", endpoint="unmatched", method="GET", status="404") == 1
    assert value(s, "highwayllm_http_request_duration_seconds_count", endpoint="/decide") == 4
    assert value(s, "highwayllm_http_request_duration_seconds_count", endpoint="/plan") == 2
    assert value(s, "highwayllm_http_request_duration_seconds_sum", endpoint="/plan") > 0
    assert value(s, "highwayllm_cache_lookups_total", result="miss") == 1
    assert value(s, "highwayllm_cache_lookups_total", result="hit") == 1
    assert value(s, "highwayllm_plan_sources_total", endpoint="/plan", source="retrieval") == 2
    assert value(s, "highwayllm_stage_duration_seconds_count", endpoint="/plan", stage="planner") == 2
    assert value(s, "highwayllm_actions_total", endpoint="/decide", action="LK") + \
        value(s, "highwayllm_actions_total", endpoint="/decide", action="LLC") + \
        value(s, "highwayllm_actions_total", endpoint="/decide", action="RLC") == 3
    assert value(s, "highwayllm_llm_calls_total", endpoint="/plan", backend="none") == 0


def test_each_app_has_its_own_registry(make_settings: MakeSettings, example_body: Body) -> None:
    with TestClient(create_app(make_settings())) as a, TestClient(create_app(make_settings())) as b:
        a.post("/decide", json=example_body)
        assert value(samples(a), "highwayllm_http_requests_total", endpoint="/decide", method="POST",
                     status="200") == 1
        assert value(samples(b), "highwayllm_http_requests_total", endpoint="/decide", method="POST",
                     status="200") == 0


class TimingOutBackend:
    """An LLM backend that is always late: the real planner and safety layer must fall back."""

    name = "local"
    model = "late-model"

    def generate(self, task: LLMTask, messages: Sequence[dict[str, str]], timeout_s: float | None = None,
                 answer: object = None) -> None:
        raise LLMTimeoutError("no answer within 2.5 s")

    def healthy(self) -> bool:
        return True

    def close(self) -> None:
        pass


def test_llm_calls_fallbacks_and_failed_checks_are_counted(make_settings: MakeSettings, example_body: Body) -> None:
    app = create_app(make_settings())
    with TestClient(app) as c:
        real: Services = app.state.services
        app.dependency_overrides[get_services] = lambda: dataclasses.replace(real, backend=TimingOutBackend())
        r = c.post("/plan", json={**example_body, "action": "LLC"})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["source"] == "fallback"
        assert body["validation"] == {"passed": False, "failed_checks": ["llm_timeout"]}
        obs = Observation.model_validate(example_body["observation"])
        assert obs.ego.x_m < body["waypoints"][0]["x_m"]  # still a usable plan
        r = c.post("/safety-check", json={**example_body, "proposed_action": Action.LLC.value})
        assert r.status_code == 200 and r.json()["source"] == "fallback" and r.json()["executed_action"] == "LK"
        s = samples(c)
    assert value(s, "highwayllm_llm_calls_total", endpoint="/plan", backend="local") == 1
    assert value(s, "highwayllm_llm_calls_total", endpoint="/safety-check", backend="local") == 1
    assert value(s, "highwayllm_fallbacks_total", endpoint="/plan") == 1
    assert value(s, "highwayllm_fallbacks_total", endpoint="/safety-check") == 1
    assert value(s, "highwayllm_validation_failures_total", check="llm_timeout") == 2  # plan + safety
