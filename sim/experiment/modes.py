"""Driving modes of the closed-loop experiment (the paper's Table I, plus baselines).

A *driver* turns one observation into what the episode executes for one decision
period: a meta-action and, in the LLM-trajectory mode, the waypoints to track.
Service-backed drivers call the planning service through ``client.http``; the
baselines run in-process.  Every service call is logged as a ``CallRecord`` with the
latency the client saw (lockstep: simulated time waits for the answer).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import TypeVar

from client.http import HighwayClient
from client.models import Action, Observation, PlanSource, Waypoint

log = logging.getLogger(__name__)
T = TypeVar("T")


class Mode(str, Enum):
    """Experiment modes; the first three are the paper's."""

    RL_IDM = "rl-idm"  # DQN action, PID lateral to the lane centre, IDM longitudinal
    RL_LLM_TRAJECTORY = "rl-llm-trajectory"  # DQN action; on lane changes the LLM's waypoints
    RL_IDM_LLM_SAFETY = "rl-idm-llm-safety"  # DQN action through /safety-check, IDM longitudinal
    IDM = "idm"  # in-process IDM keep-lane baseline
    MOBIL = "mobil"  # in-process IDM + MOBIL baseline

    @property
    def uses_service(self) -> bool:
        return self in (Mode.RL_IDM, Mode.RL_LLM_TRAJECTORY, Mode.RL_IDM_LLM_SAFETY)

    @property
    def paper_label(self) -> str:
        return {Mode.RL_IDM: "RL+IDM", Mode.RL_LLM_TRAJECTORY: "RL+LLM_trajectory",
                Mode.RL_IDM_LLM_SAFETY: "RL+IDM+LLM_safety", Mode.IDM: "IDM (keep lane)",
                Mode.MOBIL: "IDM+MOBIL"}[self]


#: The paper's Table I (collisions, velocity [km/h], inference time [s]).
PAPER_TABLE_I: dict[Mode, dict[str, float]] = {
    Mode.RL_IDM: {"collisions": 3.84, "velocity_kmh": 100.8, "inference_s": 0.002},
    Mode.RL_LLM_TRAJECTORY: {"collisions": 2.0, "velocity_kmh": 121.28, "inference_s": 6.79},
    Mode.RL_IDM_LLM_SAFETY: {"collisions": 0.28, "velocity_kmh": 111.34, "inference_s": 2.89},
}


@dataclass
class CallRecord:
    """One service call at one decision tick."""

    endpoint: str  # "decide" | "plan" | "safety-check"
    time_s: float  # simulation time of the decision [s]
    latency_ms: float  # wall-clock latency the client saw [ms]
    action: Action  # action requested / returned
    source: PlanSource | None = None
    valid: bool | None = None  # LLM answer passed validation (plan) / LLM consulted and answered
    failed_checks: tuple[str, ...] = ()
    reason: str = ""
    waypoints: tuple[Waypoint, ...] = ()
    ego_xy_m: tuple[float, float] = (0.0, 0.0)
    llm_action: Action | None = None
    executed: Action | None = None
    fast_path: bool | None = None
    changing: Action | None = None  # safety-check: the lane change under way when it was asked

    @property
    def verdict(self) -> str:
        """What a safety check did with the proposal: "fast path", "agree" (it ran), "veto" (LK ran),
        "abort refused" (the RL's abort of the change under way did not run: the change went on) or
        "abort" (the opposite action ran: a lane change under way aborted); "" for other calls."""
        if self.endpoint != "safety-check":
            return ""
        if self.fast_path:
            return "fast path"
        if self.executed is self.action:
            return "agree"
        if self.executed is Action.LK:
            return "veto"
        return "abort refused" if self.changing is not None and self.executed is self.changing else "abort"


@dataclass
class Decision:
    """What a driver decided for one period, and the calls it took."""

    action: Action
    waypoints: Sequence[Waypoint] | None = None
    calls: list[CallRecord] = field(default_factory=list)

    @property
    def latency_ms(self) -> float:
        """Total service latency of this decision [ms] (0 for in-process baselines)."""
        return sum(c.latency_ms for c in self.calls)

    @property
    def proposed(self) -> Action:
        """What the policy proposed: the DQN's /decide answer, else (a baseline) the action itself."""
        return next((c.action for c in self.calls if c.endpoint == "decide"), self.action)


#: (observation, direction of the lane change in progress or None) -> decision
Driver = Callable[[Observation, Action | None], Decision]


def _timed(fn: Callable[[], T]) -> tuple[T, float]:
    """``fn()`` and its wall-clock duration [ms]."""
    t0 = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t0) * 1e3


def service_driver(mode: Mode, client: HighwayClient) -> Driver:
    """A driver that asks the service, as ``mode`` prescribes."""

    def drive(obs: Observation, changing: Action | None) -> Decision:
        decided, ms = _timed(lambda: client.decide(obs))
        d = Decision(action=decided.action)
        d.calls.append(CallRecord("decide", obs.time_s, ms, d.action,
                                  ego_xy_m=(obs.ego.x_m, obs.ego.y_m)))
        # The paper plans explicitly only for lane changes (LK keeps IDM + PID); while a
        # change is under way and the DQN says LK, the LLM keeps planning that change.
        plan_action = d.action if d.action is not Action.LK else changing
        if plan_action is not None and obs.lanes.target_lane(plan_action) is None:
            # The ego's centre has already crossed into the outermost lane (or the policy
            # asked for a lane that does not exist): nothing to plan, IDM + PID keep the lane.
            log.debug("t=%.1f s: no plan for %s from lane %d of %d", obs.time_s, plan_action.value,
                      obs.lanes.ego_lane, obs.lanes.n_lanes)
            plan_action = None
        if mode is Mode.RL_LLM_TRAJECTORY and plan_action is not None:
            plan, ms = _timed(lambda: client.plan(obs, plan_action))
            d.waypoints = plan.waypoints
            d.calls.append(CallRecord(
                "plan", obs.time_s, ms, plan_action, source=plan.source,
                valid=plan.validation.passed and plan.source is PlanSource.LLM,
                failed_checks=tuple(plan.validation.failed_checks),
                reason=plan.reason, waypoints=tuple(plan.waypoints),
                ego_xy_m=(obs.ego.x_m, obs.ego.y_m)))
        elif mode is Mode.RL_IDM_LLM_SAFETY:
            proposed = d.action
            safe, ms = _timed(lambda: client.safety_check(obs, proposed))
            d.action = safe.executed_action
            d.calls.append(CallRecord(
                "safety-check", obs.time_s, ms, proposed, source=safe.source,
                valid=None if safe.fast_path else safe.llm_action is not None,
                reason=safe.reason, llm_action=safe.llm_action,
                executed=safe.executed_action, fast_path=safe.fast_path, changing=changing,
                ego_xy_m=(obs.ego.x_m, obs.ego.y_m)))
        return d

    return drive


def baseline_driver(mode: Mode) -> Driver:
    """An in-process baseline driver (no service)."""
    from sim.policies import IDMKeepLane, MobilPolicy

    policy = IDMKeepLane() if mode is Mode.IDM else MobilPolicy()

    def drive(obs: Observation, changing: Action | None) -> Decision:
        return Decision(action=policy(obs))

    return drive
