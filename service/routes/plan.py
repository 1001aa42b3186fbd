"""POST /plan: retrieval (Redis-cached FAISS search) + the LLM planner -> three waypoints."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

from fastapi import APIRouter, Body

from client.models import (
    Action,
    CacheStatus,
    Observation,
    PlanRequest,
    PlanResponse,
    PlanSource,
    RetrievedNeighbour,
    Timing,
)
from service.deps import Services, ServicesDep
from service.llm.base import LLMBackend
from service.planner import PlanOutcome
from service.ports import Neighbour
from service.routes.body import JSONRoute
from service.routes.common import ERROR_RESPONSES, check_feasible, elapsed_ms, openapi_examples
from service.routes.deadline import LLMBusy, with_llm_deadline

router = APIRouter(tags=["planning"], route_class=JSONRoute)


@dataclass(frozen=True)
class _PlanResult:
    """What retrieval found (the action planned for, its neighbours, the cache status) and its timings."""

    action: Action
    neighbours: list[Neighbour]
    cache: CacheStatus
    stages_ms: dict[str, float]


def _retrieve(services: Services, obs: Observation, action: Action | None) -> _PlanResult:
    """The policy (when no action is given), the features and the cached FAISS search."""
    stages: dict[str, float] = {}
    t = time.perf_counter()
    if action is None:
        action = services.policy.decide(obs).action
        stages["policy"] = elapsed_ms(t)
        t = time.perf_counter()
    retriever = services.retriever
    features = retriever.features(obs)
    stages["features"] = elapsed_ms(t)
    k = services.settings.retrieval_k
    search_ms = 0.0

    def search() -> list[Neighbour]:
        nonlocal search_ms
        t_search = time.perf_counter()
        # Only windows in which the driver did the commanded maneuver (the paper's retrieval).
        found = retriever.search(features, k=k, maneuver=action)
        search_ms = elapsed_ms(t_search)
        return found

    t = time.perf_counter()
    neighbours, status = services.cache.lookup(features, retriever.version, k, action, search,
                                               n_future=retriever.horizon_steps,
                                               on_invalid=services.metrics.cache_invalid.inc)
    stages["cache"] = elapsed_ms(t) - search_ms
    if status is not CacheStatus.HIT:
        stages["retrieval"] = search_ms
    return _PlanResult(action, neighbours, status, stages)


def _planner(services: Services, obs: Observation,
             result: _PlanResult) -> Callable[[LLMBackend | None], PlanOutcome]:
    def work(backend: LLMBackend | None) -> PlanOutcome:
        return services.plan(obs, result.action, result.neighbours, backend, services.planner_config)

    return work


def _retrieve_and_plan(services: Services, obs: Observation,
                       action: Action | None) -> tuple[_PlanResult, PlanOutcome]:
    """Without an LLM the whole pipeline is sub-millisecond: one worker-pool hop."""
    result = _retrieve(services, obs, action)
    t = time.perf_counter()
    outcome = _planner(services, obs, result)(services.backend)
    result.stages_ms["planner"] = elapsed_ms(t)
    return result, outcome


@router.post(
    "/plan", response_model=PlanResponse, responses=ERROR_RESPONSES,
    summary="Plan the next three waypoints for a meta-action",
    description="The ego state is vectorised and FAISS (L2) retrieves the k most similar windows of the knowledge "
                "base in which the driver did the same maneuver (results cached in Redis: `cache` says hit, miss "
                "or bypass). The LLM (function calling) returns three (x, y) waypoints, spaced by the plan step, "
                "and a reason; every answer is validated and replaced by the deterministic planner when invalid "
                "or late (`source` = fallback, `validation.failed_checks` says why; the service waits at most "
                "llm_timeout_s + llm_deadline_margin_s for the LLM). Without `action`, the DQN "
                "picks it. An explicit lane change into a lane that does not exist is a 422.")
async def plan(request: Annotated[PlanRequest, Body(openapi_examples=openapi_examples(PlanRequest))],
               services: ServicesDep) -> PlanResponse:
    t0 = time.perf_counter()
    obs = request.observation
    if request.action is not None:
        check_feasible(obs, request.action, "action")
    if services.backend is None:
        result, outcome = await services.pool.run(_retrieve_and_plan, services, obs, request.action)
    else:
        result = await services.pool.run(_retrieve, services, obs, request.action)
        t = time.perf_counter()
        # The LLM in its own pool, under a hard deadline (service.routes.deadline).
        outcome, _ = await with_llm_deadline(
            services.llm_pool, services.settings.llm_deadline_s, services.backend, _planner(services, obs, result))
        result.stages_ms["planner"] = elapsed_ms(t)
    for name, ms in outcome.timings_ms.items():
        result.stages_ms[f"planner.{name}"] = float(ms)
    m = services.metrics
    m.cache.labels(result.cache.value).inc()
    m.actions.labels("/plan", result.action.value).inc()
    m.plan_sources.labels("/plan", outcome.source.value).inc()
    if services.backend is not None and LLMBusy.check not in outcome.validation.failed_checks:
        m.observe_llm("/plan", services.backend.name, outcome.llm)
    if outcome.source is PlanSource.FALLBACK:
        m.fallbacks.labels("/plan").inc()
    for check in outcome.validation.failed_checks:
        m.validation_failures.labels(check).inc()
    m.observe_stages("/plan", result.stages_ms)
    return PlanResponse(
        action=result.action, waypoints=list(outcome.waypoints), reason=outcome.reason, source=outcome.source,
        neighbours=[RetrievedNeighbour(distance=n.distance, maneuver=n.maneuver, future_dx_m=list(n.future_dx_m),
                                       future_dy_m=list(n.future_dy_m), source=n.source)
                    for n in result.neighbours],
        cache=result.cache, validation=outcome.validation, llm=outcome.llm,
        timing=Timing(total_ms=elapsed_ms(t0), stages_ms=result.stages_ms))
