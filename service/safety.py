"""The LLM safety layer (the paper's RL + IDM + LLM_safety) with deterministic gap acceptance.

The LLM answers for the RL's proposed lane change, in the way its prompt style says
(``PlannerConfig.prompt``, ``service.llm.prompt_styles``): the shipped judge (``fast-judge-rule``) sees the
proposal, with what the gap rule's prediction finds for it and the rule's own verdict, and answers
safe or the hazard that makes it unsafe; the paper's style has the LLM
choose an action from the state alone, without seeing the proposal.  The proposal runs only
when the LLM agrees, otherwise the ego keeps its lane (a judge's "safe" counts only when that verdict's
probability reaches its operating point, ``PlannerConfig.judge_min_p_safe``: 0.58 by default, 0 = greedy).
On top, a deterministic
gap-acceptance check of the target lane can only make the decision more conservative
(its veto is a setting, ``PlannerConfig.safety_gap_rule``):

* the target lane must exist, nobody may drive alongside in it, and the bumper gaps to the new
  leader and follower must be >= ``min_gap_m``; before a change starts, the ego lane's own leader
  or follower counts as alongside when its box reaches ``STRADDLE_M`` or more across the marking
  into the target lane within ``min_gap_m`` of the ego's along x (a truck astride the marking: its
  centre puts it in the ego's lane slots, its box is in the lane the change heads to);
* by default (``PlannerConfig.safety_prediction``) the next 5 s, predicted (``service.prediction``):
  the others at their measured acceleration, the new follower must not have to brake harder than
  b_safe (4 m/s²) behind the ego, and no TTC with the new leader or follower may fall below 1.5 s;
* without the prediction, instantaneous thresholds stand in for it: time headway gap / v_ego >=
  ``min_lead_headway_s`` to the new leader and gap / v_follower >= ``min_follow_headway_s`` of the
  new follower, and, when closing in, TTC >= ``min_ttc_s`` to either.  With the prediction they
  only vetoed safe lane changes: on the held-out rollout labels they add 0.02 unsafe recall for
  0.10 less safe agreement (``bench/safety.py``), so the prediction replaces them.

A lane change under way whose centre has not crossed into its target lane yet
(``lane_change_under_way``: the client says so in ``LaneGeometry.changing_to``) is checked again at
every decision with the same gap rule, without the LLM: when its target lane has become unsafe (a
car alongside, a closing follower) the answer is the opposite action, which aborts the change (back
to the lane it started from, ``sim.lane_change``), else the change goes on. A decision-time check
alone misses the hazards that appear during the 4-5 s of a change; a setting
(``PlannerConfig.safety_abort``) turns it off, another (``safety_abort_way_back``) lets the abort
run only when the way back passes the rule too (``return_acceptance``), else the change goes on. An
abort's return (``LaneGeometry.returning``) is such a change too; whether the layer aborts it again
(back into the lane it has just called off) is a setting of its own (``safety_abort_return``:
always, only when that lane passes the rule now, never). The opposite proposal (the RL aborting the
change itself) heads back into the ego's own lane, which may have filled in behind it meanwhile: it
runs when the way back passes the same rule (``return_acceptance``: the gaps to the ego's own leader
and follower and their prediction, ``service.prediction.predict_return``) or the target lane fails
it too, else the change goes on (``PlannerConfig.safety_check_return``).

Fast path: when the RL proposes LK (and no change under way is aborted) the answer is LK
whatever the LLM would say, so the LLM is not asked (``fast_path=True``, ``llm_action=None``).

Without a backend (``none``) there is no LLM: gap acceptance alone decides
(``source=retrieval``).  When the LLM fails (timeout, malformed answer, server gone)
the answer is LK (fail closed, ``source=fallback``) and the reason names the failure.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import NotRequired, TypedDict, Unpack

from client.models import Action, LLMUsage, Observation, PlanSource, Slot, SurroundingVehicle
from service.llm.base import LLMBackend, LLMError, LLMTask
from service.llm.schema import Verdict
from service.planner import usage_of
from service.planner.config import PlannerConfig
from service.prediction import predict_change, predict_return
from service.scene import TARGET_LANE_SLOTS, bumper_gap_m, target_lane

log = logging.getLogger(__name__)



#: The checks of the gap rule, by the name ``GapAcceptance.check`` gives the one that failed.
GAP_CHECKS = ("no lane", "alongside", "gap", "brake", "ttc", "headway")

#: How far [m] a box of the ego's lane must reach across the marking into the target lane to
#: count there (a car centred in a 3.75 m lane keeps 0.9 m from it, a 2.5 m truck 0.6 m).
STRADDLE_M = 0.3


@dataclass(frozen=True)
class GapAcceptance:
    ok: bool
    reason: str
    check: str = ""  # the failed check (one of GAP_CHECKS); "" when it passes


@dataclass(frozen=True)
class SafetyOutcome:
    """The executed action, who decided it and what it cost."""

    llm_action: Action | None  # the LLM's own choice; None when it was not asked or failed
    executed_action: Action
    agreed: bool  # LLM and RL chose the same action (True when the LLM was not consulted)
    gap_acceptance_ok: bool
    fast_path: bool  # LK proposed: the LLM was not consulted
    reason: str
    source: PlanSource
    llm: LLMUsage | None
    timings_ms: dict[str, float] = field(default_factory=dict)  # gap, prompt, llm, total
    failed_checks: tuple[str, ...] = ()  # why the LLM's answer was unusable (llm_timeout, schema, ...)


class _OutcomeFields(TypedDict):
    """The fields of a :class:`SafetyOutcome` but its timings (``safety_check``'s ``done`` adds them)."""

    llm_action: Action | None
    executed_action: Action
    agreed: bool
    gap_acceptance_ok: bool
    fast_path: bool
    reason: str
    source: PlanSource
    llm: LLMUsage | None
    failed_checks: NotRequired[tuple[str, ...]]


def gap_acceptance(obs: Observation, action: Action, cfg: PlannerConfig, under_way: bool = False) -> GapAcceptance:
    """Deterministic check of the target lane: its gaps and their prediction, or the instantaneous
    thresholds (module docstring); LK always passes.  ``under_way``: the change has started (the
    prediction has the ego in the target lane now)."""
    if action is Action.LK:
        return GapAcceptance(True, "lane keeping needs no gap")
    if target_lane(obs, action) is None:
        return GapAcceptance(False, f"there is no lane for {action.value}", "no lane")
    ego = obs.ego
    lead_slot, along_slot, follow_slot = TARGET_LANE_SLOTS[action]
    if obs.neighbour(along_slot) is not None:
        return GapAcceptance(False, "a vehicle is alongside in the target lane", "alongside")
    if not under_way and (straddler := _straddler(obs, action, cfg)) is not None:
        return GapAcceptance(False, straddler, "alongside")
    lead, follow = obs.neighbour(lead_slot), obs.neighbour(follow_slot)
    for who, other in (("to the new leader", lead), ("to the new follower", follow)):
        if other is not None and (gap := bumper_gap_m(ego, other)) < cfg.min_gap_m:
            return GapAcceptance(False, f"gap {who} {gap:.1f} m < {cfg.min_gap_m:g} m", "gap")
    if cfg.safety_prediction:
        p = predict_change(obs, action, cfg.prediction, under_way)
        failure = p.failure(cfg.prediction)
        if failure is not None:
            return GapAcceptance(False, failure, p.failed_check(cfg.prediction) or "")
        return GapAcceptance(True, "the gaps to the new leader and follower are acceptable and stay so "
                                   f"for {cfg.prediction.horizon_s:g} s")
    return _instant_thresholds(obs, lead, follow, cfg)


def _straddler(obs: Observation, action: Action, cfg: PlannerConfig) -> str | None:
    """Why the ego lane's leader or follower counts as alongside in the target lane, or None
    (module docstring: its box reaches ``STRADDLE_M`` into it within ``min_gap_m`` along x)."""
    lane = target_lane(obs, action)
    assert lane is not None  # the caller checked that the lane exists
    lo, hi = obs.lanes.markings_y_m[lane], obs.lanes.markings_y_m[lane + 1]
    for name, slot in (("leader", Slot.PRECEDING), ("follower", Slot.FOLLOWING)):
        other = obs.neighbour(slot)
        if other is None or (gap := bumper_gap_m(obs.ego, other)) >= cfg.min_gap_m:
            continue
        reach = min(other.y_m + other.width_m / 2.0, hi) - max(other.y_m - other.width_m / 2.0, lo)
        if reach >= STRADDLE_M:
            return (f"a vehicle is alongside in the target lane: the {name} straddles the marking "
                    f"({reach:.1f} m into the lane, bumper gap {gap:.1f} m)")
    return None


def _instant_thresholds(obs: Observation, lead: SurroundingVehicle | None, follow: SurroundingVehicle | None,
                        cfg: PlannerConfig) -> GapAcceptance:
    """The headway / TTC thresholds of the rule without its prediction (module docstring)."""
    ego = obs.ego
    if lead is not None:
        gap = bumper_gap_m(ego, lead)
        if ego.vx_mps > 0 and gap / ego.vx_mps < cfg.min_lead_headway_s:
            return GapAcceptance(False, f"headway to the new leader {gap / ego.vx_mps:.2f} s "
                                        f"< {cfg.min_lead_headway_s:g} s", "headway")
        closing = ego.vx_mps - lead.vx_mps
        if closing > 0 and gap / closing < cfg.min_ttc_s:
            return GapAcceptance(False, f"TTC to the new leader {gap / closing:.1f} s < {cfg.min_ttc_s:g} s", "ttc")
    if follow is not None:
        gap = bumper_gap_m(ego, follow)
        if follow.vx_mps > 0 and gap / follow.vx_mps < cfg.min_follow_headway_s:
            return GapAcceptance(False, f"headway of the new follower {gap / follow.vx_mps:.2f} s "
                                        f"< {cfg.min_follow_headway_s:g} s", "headway")
        closing = follow.vx_mps - ego.vx_mps
        if closing > 0 and gap / closing < cfg.min_ttc_s:
            return GapAcceptance(False, f"TTC of the new follower {gap / closing:.1f} s < {cfg.min_ttc_s:g} s",
                                 "ttc")
    return GapAcceptance(True, "the gaps to the new leader and follower are acceptable")


def return_acceptance(obs: Observation, cfg: PlannerConfig) -> GapAcceptance:
    """Deterministic check of the way back of a change under way (not across the marking yet): the
    bumper gaps to the ego's own leader and follower and, with the prediction, the next 5 s."""
    ego = obs.ego
    for who, slot in (("to the leader", Slot.PRECEDING), ("to the follower", Slot.FOLLOWING)):
        other = obs.neighbour(slot)
        if other is not None and (gap := bumper_gap_m(ego, other)) < cfg.min_gap_m:
            return GapAcceptance(False, f"gap {who} {gap:.1f} m < {cfg.min_gap_m:g} m", "gap")
    if cfg.safety_prediction:
        p = predict_return(obs, cfg.prediction)
        failure = p.failure(cfg.prediction)
        if failure is not None:
            return GapAcceptance(False, failure, p.failed_check(cfg.prediction) or "")
    return GapAcceptance(True, "the gaps to the leader and follower in the ego's lane are acceptable")


def lane_change_under_way(obs: Observation) -> Action | None:
    """The lane change the ego is making and has not crossed into yet (LLC / RLC), else None
    (none under way, already across the marking, or the client does not say)."""
    lanes = obs.lanes
    if lanes.changing_to is None or lanes.changing_to == lanes.ego_lane:
        return None
    return Action.LLC if lanes.changing_to < lanes.ego_lane else Action.RLC  # lane 0 = leftmost


def _way_back(back: GapAcceptance | None) -> str:
    return "" if back is None else f" (the way back is: {back.reason})"


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def safety_check(obs: Observation, proposed: Action, backend: LLMBackend | None,
                 cfg: PlannerConfig) -> SafetyOutcome:
    """Decide whether ``proposed`` may run (module docstring); never raises on LLM failure."""
    t_total = time.perf_counter()
    timings: dict[str, float] = {}

    def done(**kw: Unpack[_OutcomeFields]) -> SafetyOutcome:
        timings["total"] = _ms(t_total)
        return SafetyOutcome(timings_ms=timings, **kw)

    changing = lane_change_under_way(obs) if cfg.safety_abort else None
    if changing is not None and proposed is changing.opposite:
        t0 = time.perf_counter()
        executed, back_ok, why = _rl_abort(obs, changing, cfg)
        timings["gap"] = _ms(t0)
        return done(llm_action=None, executed_action=executed, agreed=True, gap_acceptance_ok=back_ok,
                    fast_path=False, source=PlanSource.RETRIEVAL, llm=None, reason=f"{why}; LLM not consulted.")
    if changing is not None:
        t0 = time.perf_counter()
        gap = gap_acceptance(obs, changing, cfg, under_way=True)
        back = return_acceptance(obs, cfg) if not gap.ok and _abort_needs_way_back(obs, cfg) else None
        timings["gap"] = _ms(t0)
        if not gap.ok and obs.lanes.returning and cfg.safety_abort_return == "never":
            return done(llm_action=None, executed_action=proposed, agreed=True, gap_acceptance_ok=False,
                        fast_path=False, source=PlanSource.RETRIEVAL, llm=None,
                        reason=f"the return of an aborted change ({changing.value}) is under way and its lane is "
                               f"not safe ({gap.reason}), but a return is not aborted: it goes on; "
                               "LLM not consulted.")
        if not gap.ok and (back is None or back.ok):
            return done(llm_action=None, executed_action=changing.opposite, agreed=True, gap_acceptance_ok=False,
                        fast_path=False, source=PlanSource.RETRIEVAL, llm=None,
                        reason=f"{changing.value} under way and its target lane is no longer safe ({gap.reason}): "
                               f"aborting with {changing.opposite.value}{_way_back(back)}; LLM not consulted.")
        if back is not None:  # neither way is safe: the change under way goes on (LK or itself continues it)
            return done(llm_action=None, executed_action=proposed, agreed=True, gap_acceptance_ok=False,
                        fast_path=False, source=PlanSource.RETRIEVAL, llm=None,
                        reason=f"{changing.value} under way: its target lane is no longer safe ({gap.reason}) "
                               f"but the way back is not either ({back.reason}): the {changing.value} goes on; "
                               "LLM not consulted.")
        if proposed is Action.LK or proposed is changing:  # nothing new to decide: the change goes on
            return done(llm_action=None, executed_action=proposed, agreed=True, gap_acceptance_ok=True,
                        fast_path=False, source=PlanSource.RETRIEVAL, llm=None,
                        reason=f"{changing.value} under way and its target lane is still safe ({gap.reason}); "
                               "LLM not consulted.")
    if proposed is Action.LK:
        return done(llm_action=None, executed_action=Action.LK, agreed=True, gap_acceptance_ok=True,
                    fast_path=True, reason="LK proposed: keeping the lane is always allowed; LLM not consulted.",
                    source=PlanSource.RETRIEVAL, llm=None)

    t0 = time.perf_counter()
    gap = gap_acceptance(obs, proposed, cfg)
    timings["gap"] = _ms(t0)

    if backend is None:
        executed = proposed if gap.ok else Action.LK
        return done(llm_action=None, executed_action=executed, agreed=True, gap_acceptance_ok=gap.ok,
                    fast_path=False, source=PlanSource.RETRIEVAL, llm=None,
                    reason=f"No LLM (backend none): gap acceptance {'passed' if gap.ok else 'failed'}: "
                           f"{gap.reason}; executing {executed.value}.")

    t0 = time.perf_counter()
    spec = cfg.prompt.safety
    messages = spec.messages(obs, proposed)
    timings["prompt"] = _ms(t0)
    t0 = time.perf_counter()
    try:
        reply = backend.generate(LLMTask.SAFETY, messages, answer=spec.answer_format)
        llm_action, llm_reason = spec.action(reply.text, obs, proposed)
    except Exception as exc:  # any LLM failure fails closed: keep the lane
        timings["llm"] = _ms(t0)
        check = exc.check if isinstance(exc, LLMError) else "llm_error"
        if not isinstance(exc, LLMError):
            log.exception("safety: LLM backend %s raised", backend.name)
        usage = usage_of(backend, exc.reply if isinstance(exc, LLMError) else None, spec.style)
        return done(llm_action=None, executed_action=Action.LK, agreed=False, gap_acceptance_ok=gap.ok,
                    fast_path=False, source=PlanSource.FALLBACK, llm=usage, failed_checks=(check,),
                    reason=f"LLM safety layer failed ({check}); keeping the lane. Gap acceptance: {gap.reason}.")
    timings["llm"] = _ms(t0)
    operating = ""
    if spec.judge and cfg.judge_min_p_safe > 0 and llm_action is proposed:
        p_safe = dict(reply.first_choice).get(str(int(Verdict.SAFE)))
        if p_safe is None:
            operating = (f" (the backend reports no verdict probabilities: the greedy verdict stands, not the "
                         f"operating point P(safe) >= {cfg.judge_min_p_safe:g})")
        elif p_safe < cfg.judge_min_p_safe:
            llm_action = Action.LK
            llm_reason = f"P(safe) {p_safe:.3f} < {cfg.judge_min_p_safe:g}, though the likeliest verdict: {llm_reason}"
    agreed = llm_action is proposed
    executed = proposed if agreed and (gap.ok or not cfg.safety_gap_rule) else Action.LK
    if not agreed:
        verdict = (f"The judge finds {proposed.value} unsafe: keeping the lane." if spec.judge else
                   f"LLM chose {llm_action.value}, RL proposed {proposed.value}: no agreement, keeping the lane.")
    elif not gap.ok and cfg.safety_gap_rule:
        verdict = f"LLM and RL agree on {proposed.value}, but gap acceptance failed ({gap.reason}): keeping the lane."
    elif not gap.ok:
        verdict = f"LLM and RL agree on {proposed.value}; gap acceptance failed ({gap.reason}) but has no veto."
    else:
        verdict = f"LLM and RL agree on {proposed.value} and the gaps are acceptable."
    return done(llm_action=llm_action, executed_action=executed, agreed=agreed, gap_acceptance_ok=gap.ok,
                fast_path=False, source=PlanSource.LLM, llm=usage_of(backend, reply, spec.style),
                reason=f"{verdict} LLM reason: {llm_reason or '(none given)'}{operating}")


def _abort_needs_way_back(obs: Observation, cfg: PlannerConfig) -> bool:
    """Whether the layer's abort of the change under way needs the way back to pass the rule: a
    return's way back is the lane it called off (``safety_abort_return``), a change's the lane it
    started from (``safety_abort_way_back``)."""
    return cfg.safety_abort_return == "way-back" if obs.lanes.returning else cfg.safety_abort_way_back


def _rl_abort(obs: Observation, changing: Action, cfg: PlannerConfig) -> tuple[Action, bool, str]:
    """What runs when the RL proposes the opposite of the change under way (module docstring): the
    abort, unless the way back fails the gap rule while the target lane still passes it; with
    whether the way back passed and the reason."""
    abort = changing.opposite
    if not cfg.safety_check_return:
        return abort, True, f"the RL aborts the {changing.value} under way (back into the ego's lane)"
    back = return_acceptance(obs, cfg)
    if back.ok:
        return abort, True, f"the RL aborts the {changing.value} under way, back into the ego's lane ({back.reason})"
    ahead = gap_acceptance(obs, changing, cfg, under_way=True)
    if not ahead.ok:
        return abort, False, (f"the RL aborts the {changing.value} under way: the way back is not safe ({back.reason}) "
                              f"but its target lane is not either ({ahead.reason}), so back into the ego's lane")
    return changing, False, (f"the RL aborts the {changing.value} under way, but the way back is not safe "
                             f"({back.reason}) and its target lane is ({ahead.reason}): the {changing.value} goes on")
