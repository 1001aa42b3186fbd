"""POST /decide: the DQN's meta-action for an observation."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, Body

from client.models import DecideRequest, DecideResponse, Timing
from service.deps import ServicesDep
from service.routes.body import JSONRoute
from service.routes.common import ERROR_RESPONSES, elapsed_ms, openapi_examples, timed

router = APIRouter(tags=["planning"], route_class=JSONRoute)


@router.post(
    "/decide", response_model=DecideResponse, responses=ERROR_RESPONSES,
    summary="Pick a meta-action (LLC / RLC / LK) with the DQN",
    description="The paper's high-level RL planner: the DQN scores the three meta-actions for the observed "
                "state; lane changes into a lane that does not exist are masked out. Returns the greedy action, "
                "every Q-value, the checkpoint's version and the time spent [ms].")
async def decide(request: Annotated[DecideRequest, Body(openapi_examples=openapi_examples(DecideRequest))],
                 services: ServicesDep) -> DecideResponse:
    t0 = time.perf_counter()
    policy = services.policy
    if services.settings.policy_inline:  # microseconds of numpy: cheaper than a thread hop (settings.policy_inline)
        decision, policy_ms = timed(policy.decide, request.observation)
    else:
        decision, policy_ms = await services.pool.run(timed, policy.decide, request.observation)
    services.metrics.actions.labels("/decide", decision.action.value).inc()
    return DecideResponse(
        action=decision.action, q_values=decision.q_values, masked=list(decision.masked),
        model_version=policy.version, timing=Timing(total_ms=elapsed_ms(t0), stages_ms={"policy": policy_ms}))
