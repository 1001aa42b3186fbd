"""Prometheus metrics of one app, in the app's own ``CollectorRegistry``.

Two apps in one process (tests) never share counters. ``/metrics`` renders
:meth:`Metrics.render` in the Prometheus text format. Request counts and latencies
are recorded by :class:`MetricsMiddleware` (pure ASGI, so it costs microseconds) and
labelled with the route template (``/plan``), never the raw path, so that unknown
paths cannot blow up label cardinality.

Under ``highwayllm serve --workers N`` (``PROMETHEUS_MULTIPROC_DIR`` set) every worker
writes its series to that folder and ``/metrics`` renders the sum over the workers
(in-flight requests of live workers summed; ``redis_up`` the most recent write).
"""

from __future__ import annotations

import os
import time
from typing import Any

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from client.models import CacheStatus, LLMUsage, PlanSource

# Request latency buckets [s]: the targets are a few ms, the LLM path a few s.
_LATENCY_BUCKETS_S = (0.0005, 0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.025, 0.05, 0.1, 0.25,
                      0.5, 1.0, 2.5, 5.0, 10.0)

UNMATCHED = "unmatched"  # endpoint label of requests that matched no route


class Metrics:
    """All metrics of one app."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter("highwayllm_http_requests", "HTTP requests by endpoint, method and status.",
                                ["endpoint", "method", "status"], registry=r)
        self.latency = Histogram("highwayllm_http_request_duration_seconds",
                                 "Wall-clock time inside the service per request [s].",
                                 ["endpoint"], buckets=_LATENCY_BUCKETS_S, registry=r)
        self.in_flight = Gauge("highwayllm_http_requests_in_flight", "Requests being served.", registry=r,
                               multiprocess_mode="livesum")
        self.stage = Histogram("highwayllm_stage_duration_seconds",
                               "Time of each pipeline stage (features, cache, retrieval, plan, llm...) [s].",
                               ["endpoint", "stage"], buckets=_LATENCY_BUCKETS_S, registry=r)
        self.cache = Counter("highwayllm_cache_lookups", "Retrieval-cache lookups by result (hit, miss, bypass).",
                             ["result"], registry=r)
        self.cache_invalid = Counter("highwayllm_cache_invalid_entries",
                                     "Cache entries read from Redis that failed validation (wrong lengths, "
                                     "non-finite numbers, too many or too deep): each was a miss and was deleted.",
                                     registry=r)
        self.redis_up = Gauge("highwayllm_redis_up", "1 when the last Redis call succeeded, else 0.", registry=r,
                              multiprocess_mode="mostrecent")
        self.actions = Counter("highwayllm_actions", "Actions returned, by endpoint.", ["endpoint", "action"],
                               registry=r)
        self.plan_sources = Counter("highwayllm_plan_sources", "Who produced each answer (llm, fallback, retrieval).",
                                    ["endpoint", "source"], registry=r)
        self.llm_calls = Counter("highwayllm_llm_calls", "Requests that consulted the LLM backend.",
                                 ["endpoint", "backend"], registry=r)
        self.llm_tokens = Counter("highwayllm_llm_tokens", "Tokens of LLM calls, by endpoint and kind (prompt, "
                                  "completion).", ["endpoint", "kind"], registry=r)
        self.fallbacks = Counter("highwayllm_fallbacks",
                                 "Answers replaced by the deterministic planner because the LLM failed or was late.",
                                 ["endpoint"], registry=r)
        self.validation_failures = Counter("highwayllm_validation_failures",
                                           "Failed validation checks of LLM answers, by check.", ["check"],
                                           registry=r)
        for status in CacheStatus:  # so that hit/miss/bypass exist (at 0) before any traffic
            self.cache.labels(status.value)
        for endpoint in ("/plan", "/safety-check"):
            self.fallbacks.labels(endpoint)
            for source in PlanSource:
                self.plan_sources.labels(endpoint, source.value)

    def observe_llm(self, endpoint: str, backend: str, usage: LLMUsage | None) -> None:
        """One call of the LLM backend and its tokens (``usage`` None: no answer arrived)."""
        self.llm_calls.labels(endpoint, backend).inc()
        if usage is not None:
            self.llm_tokens.labels(endpoint, "prompt").inc(usage.prompt_tokens)
            self.llm_tokens.labels(endpoint, "completion").inc(usage.completion_tokens)

    def observe_stages(self, endpoint: str, stages_ms: dict[str, float]) -> None:
        for stage, ms in stages_ms.items():
            self.stage.labels(endpoint, stage).observe(ms / 1000.0)

    def render(self) -> tuple[bytes, str]:
        """The text exposition and its content type (of every worker under ``serve --workers``)."""
        if os.environ.get("PROMETHEUS_MULTIPROC_DIR"):
            from prometheus_client import multiprocess

            registry = CollectorRegistry()
            multiprocess.MultiProcessCollector(registry)  # type: ignore[no-untyped-call]  # untyped upstream
            return generate_latest(registry), CONTENT_TYPE_LATEST
        return generate_latest(self.registry), CONTENT_TYPE_LATEST


class MetricsMiddleware:
    """Counts and times every HTTP request (pure ASGI: no per-request task or body copy)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500  # if the app dies before starting a response
        start = time.perf_counter()

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        m = self.metrics
        m.in_flight.inc()
        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            m.in_flight.dec()
            endpoint = _endpoint(scope)
            m.latency.labels(endpoint).observe(time.perf_counter() - start)
            m.requests.labels(endpoint, scope["method"], str(status)).inc()


def _endpoint(scope: Scope) -> str:
    """The route template the router matched (it stores the route in the scope)."""
    route: Any = scope.get("route")
    path = getattr(route, "path", None)
    return path if isinstance(path, str) else UNMATCHED
