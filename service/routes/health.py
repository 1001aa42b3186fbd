"""GET /healthz (process alive), GET /readyz (ready / degraded, per part), GET /metrics (Prometheus)."""

from __future__ import annotations

import functools
from typing import Literal

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse, RedirectResponse
from pydantic import BaseModel, Field

from service.cache import RetrievalCache
from service.deps import MetricsDep, ServicesDep
from service.llm.base import LLMBackend

router = APIRouter(tags=["operations"])

PartState = Literal["ok", "down", "disabled"]


class HealthResponse(BaseModel):
    status: Literal["ok"] = "ok"


class ReadyResponse(BaseModel):
    status: Literal["ready", "degraded"] = Field(description="degraded when any enabled part is down.")
    parts: dict[str, PartState] = Field(description="State of redis, llm, kb and policy.")
    down: list[str] = Field(description="The parts that are down.")
    versions: dict[str, str] = Field(
        description="Policy and knowledge-base versions; LLM backend, model, adapter, weights and prompt style.")


@router.get("/", include_in_schema=False)
async def root() -> RedirectResponse:
    """People who open the bare address land on the interactive docs."""
    return RedirectResponse("/docs")


@router.get("/healthz", response_model=HealthResponse, summary="Liveness: the process answers",
            description="Always 200 while the process serves requests; needs no API key.")
async def healthz() -> HealthResponse:
    return HealthResponse()


def _probe(cache: RetrievalCache, backend: LLMBackend | None) -> tuple[PartState, PartState]:
    redis_state: PartState = "disabled" if not cache.enabled else ("ok" if cache.ready() else "down")
    if backend is None:  # backend none: no LLM to be down
        return redis_state, "disabled"
    try:
        llm_ok = bool(backend.healthy())
    except Exception:  # a health probe must answer, whatever the backend does
        llm_ok = False
    return redis_state, "ok" if llm_ok else "down"


@router.get("/readyz", response_model=ReadyResponse,
            responses={503: {"model": ReadyResponse, "description": "Degraded: `down` names the parts."}},
            summary="Readiness: every part is up",
            description="200 `ready` when Redis (if the cache is enabled), the LLM backend, the knowledge base and "
                        "the policy are all up, else 503 `degraded` with the parts that are down. The service still "
                        "answers while degraded (a Redis outage bypasses the cache). Redis is ok when a write and a "
                        "read work; after a failure it is down, untried, for HIGHWAYLLM_REDIS_RETRY_S.")
async def readyz(services: ServicesDep) -> JSONResponse:
    policy, retriever, backend = services.policy, services.retriever, services.backend
    # Blocking probes (a Redis write + read, an HTTP call of the openai backend) run on a thread of
    # their own, shared by concurrent calls: a flood of /readyz never takes a planning thread.
    redis_state, llm_state = await services.probe.run(functools.partial(_probe, services.cache, backend))
    services.metrics.redis_up.set(1 if redis_state == "ok" else 0)
    # The KB and the policy are loaded at start-up (a missing artefact stops the start), so loaded = ok.
    parts: dict[str, PartState] = {"redis": redis_state, "llm": llm_state,
                                   "kb": "ok" if retriever is not None else "down",
                                   "policy": "ok" if policy is not None else "down"}
    down = [name for name, state in parts.items() if state == "down"]
    body = ReadyResponse(status="degraded" if down else "ready", parts=parts, down=down,
                         versions={"policy": policy.version, "kb": retriever.version,
                                   "llm_backend": backend.name if backend else "none",
                                   "llm_model": backend.model if backend else "none",
                                   "llm_prompt_style": services.planner_config.prompt.style if backend else "none",
                                   "llm_adapter": getattr(backend, "adapter", None) or "none",
                                   "llm_weights": getattr(backend, "weights", None) or "n/a"})
    return JSONResponse(body.model_dump(), status_code=503 if down else 200)


@router.get("/metrics", summary="Prometheus metrics",
            description="Request counts and latency histograms per endpoint, pipeline stage times, cache "
                        "hits / misses / bypasses, LLM calls, fallbacks and failed validation checks, in the "
                        "Prometheus text format.",
            response_class=Response, responses={200: {"content": {"text/plain": {}}}})
async def metrics_text(metrics: MetricsDep) -> Response:
    content, content_type = metrics.render()
    return Response(content=content, media_type=content_type)


# HEAD wherever GET is (monitors and load balancers use it): the same status and headers, no body.
for _path, _endpoint in (("/healthz", healthz), ("/readyz", readyz), ("/metrics", metrics_text)):
    router.add_api_route(_path, _endpoint, methods=["HEAD"], include_in_schema=False)
