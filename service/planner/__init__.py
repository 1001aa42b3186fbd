"""Trajectory planning: the LLM's three waypoints, validated, or the deterministic fallback.

``plan_trajectory`` never raises on an LLM failure (timeout, malformed answer,
server gone): it answers with the fallback planner and names the failed checks.
It is synchronous and CPU-bound; the app runs it in a worker pool.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from client.models import Action, LLMUsage, Observation, PlanSource, Validation, Waypoint
from service.llm.base import LLMBackend, LLMError, LLMReply, LLMTask
from service.planner.config import PlannerConfig
from service.planner.fallback import FallbackPlan, fallback_plan
from service.planner.validation import CHECKS, validate_waypoints
from service.ports import Neighbour

__all__ = ["CHECKS", "PlanOutcome", "PlannerConfig", "plan_trajectory", "fallback_plan", "validate_waypoints"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlanOutcome:
    """A plan, who made it and what it cost."""

    waypoints: tuple[Waypoint, ...]  # 3, absolute road frame, t_s = k * plan_step_s
    reason: str
    source: PlanSource
    validation: Validation  # failed check names when the LLM answer was rejected
    llm: LLMUsage | None
    timings_ms: dict[str, float] = field(default_factory=dict)  # prompt, llm, validate, fallback, total


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _waypoints(xs: Sequence[float], ys: Sequence[float], dt: float) -> tuple[Waypoint, ...]:
    return tuple(Waypoint(t_s=k * dt, x_m=float(x), y_m=float(y)) for k, (x, y) in enumerate(zip(xs, ys), 1))


def usage_of(backend: LLMBackend, reply: LLMReply | None, prompt_style: str) -> LLMUsage:
    """Model, adapter, prompt style and token counts of a reply (zero tokens when none arrived).

    ``adapter`` is an optional backend attribute (the fine-tuned local backend has one).
    """
    adapter: str | None = getattr(backend, "adapter", None)
    if reply is None:
        return LLMUsage(model=backend.model, adapter=adapter, prompt_style=prompt_style)
    return LLMUsage(model=reply.model or backend.model, prompt_tokens=reply.prompt_tokens,
                    completion_tokens=reply.completion_tokens, adapter=adapter, prompt_style=prompt_style)


def plan_trajectory(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                    backend: LLMBackend | None, cfg: PlannerConfig) -> PlanOutcome:
    """Plan the next three waypoints for ``action`` (see the module docstring)."""
    t_total = time.perf_counter()
    timings: dict[str, float] = {}
    dt = cfg.plan_step_s

    # The deterministic plan first: a guided prompt carries it, and it answers whenever the LLM fails.
    t0 = time.perf_counter()
    plan: FallbackPlan = fallback_plan(obs, action, neighbours, cfg)
    timings["fallback"] = _ms(t0)

    def fallback(source: PlanSource, failed: list[str], usage: LLMUsage | None) -> PlanOutcome:
        reason = plan.reason
        if failed:
            reason = f"LLM answer rejected ({', '.join(failed)}); fallback planner used. {reason}"
        timings["total"] = _ms(t_total)
        return PlanOutcome(waypoints=_waypoints(plan.xs_m, plan.ys_m, dt), reason=reason, source=source,
                           validation=Validation(passed=not failed, failed_checks=failed), llm=usage,
                           timings_ms=timings)

    if backend is None:  # no LLM: the deterministic plan is the answer
        return fallback(PlanSource.RETRIEVAL, [], None)

    relative, style = cfg.prompt.relative_positions, cfg.prompt.style
    t0 = time.perf_counter()
    spec = cfg.prompt.plan
    reference = list(zip(plan.xs_m, plan.ys_m))
    messages = spec.messages(obs, action, neighbours, dt, relative, reference=reference)
    timings["prompt"] = _ms(t0)

    t0 = time.perf_counter()
    try:
        reply = backend.generate(LLMTask.PLAN, messages, answer=spec.answer_for(action, cfg.min_lane_change_dy_m))
        xs, ys, reason = spec.waypoints(reply.text, obs, reference, relative)
    except LLMError as exc:
        timings["llm"] = _ms(t0)
        log.info("plan: LLM failed (%s): %s", exc.check, exc)
        return fallback(PlanSource.FALLBACK, [exc.check], usage_of(backend, exc.reply, style))
    except Exception:  # a backend bug must not take the endpoint down: fall back and say so
        timings["llm"] = _ms(t0)
        log.exception("plan: LLM backend %s raised", backend.name)
        return fallback(PlanSource.FALLBACK, ["llm_error"], usage_of(backend, None, style))
    timings["llm"] = _ms(t0)
    usage = usage_of(backend, reply, style)

    t0 = time.perf_counter()
    failed = validate_waypoints(obs, action, xs, ys, cfg)
    timings["validate"] = _ms(t0)
    if failed:
        log.info("plan: LLM answer failed %s", failed)
        return fallback(PlanSource.FALLBACK, failed, usage)
    timings["total"] = _ms(t_total)
    return PlanOutcome(waypoints=_waypoints(xs, ys, dt), reason=reason or "(no reason given)",
                       source=PlanSource.LLM, validation=Validation(passed=True), llm=usage,
                       timings_ms=timings)
