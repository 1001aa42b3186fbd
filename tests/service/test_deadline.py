"""The service-level LLM deadline: a backend that overruns its own timeout cannot hold a request."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence

from fastapi.testclient import TestClient

from service.app import create_app
from service.deps import WorkerPool, get_services
from service.llm.base import LLMReply, LLMTask
from tests.service.conftest import Body, MakeSettings


class StuckBackend:
    """Like llama.cpp reading a long prompt on a loaded machine: ignores its timeout."""

    name = "local"
    model = "stuck-model"

    def __init__(self, stuck_s: float) -> None:
        self.stuck_s = stuck_s
        self.calls = 0
        self.release = threading.Event()

    def generate(self, task: LLMTask, messages: Sequence[dict[str, str]],
                 timeout_s: float | None = None, answer: object = None) -> LLMReply:
        self.calls += 1
        self.release.wait(self.stuck_s)
        raise RuntimeError("never reached in time")

    def healthy(self) -> bool:
        return True

    def close(self) -> None:
        self.release.set()


def test_plan_and_safety_answer_at_the_deadline_with_the_fallback(make_settings: MakeSettings,
                                                                 example_body: Body) -> None:
    app = create_app(make_settings(llm_timeout_s=0.2, llm_deadline_margin_s=0.1))
    backend = StuckBackend(stuck_s=5.0)
    with TestClient(app) as c:
        real = app.state.services
        services = dataclasses.replace(real, backend=backend, llm_pool=WorkerPool(1, max_queued=0, name="t-llm"))
        app.dependency_overrides[get_services] = lambda: services
        try:
            t0 = time.perf_counter()
            r = c.post("/plan", json={**example_body, "action": "LLC"})
            plan_s = time.perf_counter() - t0
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["source"] == "fallback"
            assert body["validation"] == {"passed": False, "failed_checks": ["llm_deadline"]}
            assert len(body["waypoints"]) == 3 and "llm_deadline" in body["reason"]
            assert plan_s < 2.0  # the deadline is 0.3 s; the stuck call would take 5 s
            # The stuck call still holds the only LLM thread: the next one is not even queued.
            r = c.post("/safety-check", json={**example_body, "proposed_action": "LLC"})
            assert r.status_code == 200
            safety = r.json()
            assert safety["source"] == "fallback" and safety["executed_action"] == "LK"
            assert "llm_busy" in safety["reason"]
            assert backend.calls == 1
            metrics = c.get("/metrics").text
            assert 'highwayllm_validation_failures_total{check="llm_deadline"} 1.0' in metrics
            assert 'highwayllm_validation_failures_total{check="llm_busy"} 1.0' in metrics
            assert 'highwayllm_fallbacks_total{endpoint="/plan"} 1.0' in metrics
            # The late call was an LLM call; the busy one never reached the LLM.
            assert 'highwayllm_llm_calls_total{backend="local",endpoint="/plan"} 1.0' in metrics
            assert 'highwayllm_llm_calls_total{backend="local",endpoint="/safety-check"}' not in metrics
        finally:
            backend.release.set()
            services.llm_pool.close()
    # Retrieval never waited for the LLM: it has its own pool.
    assert real.pool.pending == 0
