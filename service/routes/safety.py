"""POST /safety-check: the LLM chooses on its own; the RL's action runs only when both agree."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Body

from client.models import Action, PlanSource, SafetyCheckRequest, SafetyCheckResponse, Timing
from service.deps import ServicesDep
from service.llm.base import LLMBackend
from service.routes.body import JSONRoute
from service.routes.common import ERROR_RESPONSES, elapsed_ms, openapi_examples, timed
from service.routes.deadline import LLMBusy, with_llm_deadline
from service.safety import SafetyOutcome

router = APIRouter(tags=["planning"], route_class=JSONRoute)


@router.post(
    "/safety-check", response_model=SafetyCheckResponse, responses=ERROR_RESPONSES,
    summary="Check the RL's proposed action with the LLM safety layer",
    description="The paper's RL+IDM+LLM_safety mode. The LLM answers for the proposal: the shipped judge "
                "(prompt style fast-judge-rule) sees it, with the gap rule's 5 s prediction of it and the rule's "
                "verdict, and answers safe or "
                "the hazard that makes it unsafe; with the "
                "paper's prompt the LLM picks an action without seeing it. The proposed action is executed only "
                "when the LLM agrees and, unless HIGHWAYLLM_SAFETY_GAP_RULE=false, the deterministic "
                "gap-acceptance check of the target lane passes, otherwise the vehicle keeps its lane (LK). "
                "Proposing LK takes the fast path (the LLM is not consulted). When the LLM fails or is late (the "
                "service waits at most llm_timeout_s + llm_deadline_margin_s) the ego keeps its lane (fail "
                "closed) and `source` says fallback. With backend none, gap acceptance alone decides. A lane "
                "change under way (the observation's `lanes.changing_to`, not yet across the marking) is "
                "checked again without the LLM: when its target lane fails gap acceptance the answer is the "
                "opposite action, which aborts it (unless HIGHWAYLLM_SAFETY_ABORT=false; with "
                "HIGHWAYLLM_SAFETY_ABORT_WAY_BACK=true only when the way back passes it too; an abort's return, "
                "`lanes.returning`, by HIGHWAYLLM_SAFETY_ABORT_RETURN); the RL's own abort (it "
                "proposes the opposite action) runs unless the way back into the ego's lane fails gap acceptance "
                "while the target lane passes it, and then the change goes on (unless "
                "HIGHWAYLLM_SAFETY_CHECK_RETURN=false). An observation whose "
                "`visible_behind_m` is shorter than the radar's range makes gap acceptance assume a new follower "
                "just out of view when none is in sight (unless HIGHWAYLLM_SAFETY_PHANTOM=false).")
async def safety_check(
        request: Annotated[SafetyCheckRequest, Body(openapi_examples=openapi_examples(SafetyCheckRequest))],
        services: ServicesDep) -> SafetyCheckResponse:
    t0 = time.perf_counter()
    obs, proposed = request.observation, request.proposed_action

    def work(backend: LLMBackend | None) -> SafetyOutcome:
        return services.safety(obs, proposed, backend, services.planner_config)

    if proposed is Action.LK or services.backend is None:
        # No LLM call: the fast path or gap acceptance alone, tens of microseconds of Python,
        # cheaper than the hop to a worker thread.
        outcome, safety_ms = timed(work, services.backend)
    else:
        t = time.perf_counter()
        # The LLM in its own pool, under a hard deadline (service.routes.deadline).
        outcome, _ = await with_llm_deadline(
            services.llm_pool, services.settings.llm_deadline_s, services.backend, work)
        safety_ms = elapsed_ms(t)
    m = services.metrics
    m.actions.labels("/safety-check", outcome.executed_action.value).inc()
    m.plan_sources.labels("/safety-check", outcome.source.value).inc()
    if not outcome.fast_path and services.backend is not None and LLMBusy.check not in outcome.failed_checks:
        m.observe_llm("/safety-check", services.backend.name, outcome.llm)
    if outcome.source is PlanSource.FALLBACK:
        m.fallbacks.labels("/safety-check").inc()
    for check in outcome.failed_checks:
        m.validation_failures.labels(check).inc()
    stages = {"safety": safety_ms, **{f"safety.{k}": float(v) for k, v in outcome.timings_ms.items()}}
    m.observe_stages("/safety-check", stages)
    return SafetyCheckResponse(
        proposed_action=request.proposed_action, llm_action=outcome.llm_action,
        executed_action=outcome.executed_action, agreed=outcome.agreed, gap_acceptance_ok=outcome.gap_acceptance_ok,
        fast_path=outcome.fast_path, reason=outcome.reason, source=outcome.source, llm=outcome.llm,
        timing=Timing(total_ms=elapsed_ms(t0), stages_ms=stages))
