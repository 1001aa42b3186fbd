"""Prompt styles of the LLM layer: ``paper``, ``compact``, ``guided``, ``fast`` and the judges'
(``JUDGE_STYLES``): ``fast-judge``, ``fast-judge-pred``, ``fast-judge-rule`` and ``fast-judge-view``.

* ``paper``: ``service.llm.prompts``, the paper's wording (Fig. 2).
* ``compact``: the same information as short ``key value`` fields in a fixed order,
  about a third of the paper prompt's tokens (prompt evaluation dominates a 135M
  model's latency on CPU, and training cost grows with the tokens).  Two derived
  facts are stated outright because a 135M model cannot multiply reliably: the
  constant-velocity positions ``cv`` (vx * t_k) and the target lane's centre.
* ``guided``: compact fields for the command, the ego, its lane and the target lane,
  the retrieved neighbours' futures aligned to the ego (as the paper prompt writes
  them), and last the deterministic planner's proposal ``ref`` (retrieval blended
  with a minimum-jerk lane change, ``service.planner.fallback``) in the answer's own
  format.  The fine-tuned model learns to correct that proposal from the state (the
  lateral speed, the distance to the target lane) instead of producing positions
  from nothing; the previous adapter was trained on it.
* ``fast``: the guided prompt's content in the fewest tokens, for the fine-tuned model
  that serves by default (``service/llm/adapters``): positions (the neighbours'
  speed-aligned futures, ``ref``) as integer decimetres relative to the ego (a number
  is a token per digit: no decimal point, no ``.0``), the lateral distance to the goal
  lane's centre instead of two lane centres, gaps in whole metres.  Its answer is the
  ``positions_dm`` format of ``service.llm.schema`` with a short reason, decoded
  jump-forward by the local backend.  About 60 % of the guided prompt's tokens and 40 %
  of its answer's.
* ``fast-judge``: ``fast``'s plan prompt, and a safety *judge*: the prompt shows the
  proposed lane change with what deciding it needs (the ego's speed, its leader, the
  target lane's leader, a vehicle alongside and the follower: gap [m], speed relative to
  the ego [m/s], TTC [s] when closing in) and the answer is ``JUDGE``'s verdict
  ``{"v": 0-4}`` (safe, or the hazard), one generated token; ``judge_reason`` words it.  The judge was trained
  on counterfactual-rollout labels
  (``sim.labels``); unlike the paper's safety prompt it sees the proposal, because the
  question it answers is whether *this* lane change is safe.
* ``fast-judge-pred``: ``fast-judge`` plus what the gap rule's 5 s prediction
  (``service.prediction``, its default configuration, whatever the service's rule is set
  to: the prompt is a fixed definition the judge was trained on) finds for this lane change:
  the hardest braking it would impose on the new follower [m/s²] (``assumed`` when that
  follower is the phantom just out of view) and the lowest TTC [s] with whom.  For the same
  reason as ``cv`` above: a 135M model does not integrate IDM over 5 s from a gap and a
  speed difference, and the ``fast-judge`` judge keyed on whether a follower is present
  rather than on its numbers.  The judge learns when the prediction's verdict is wrong
  (the labels are the rollouts', not the rule's).
* ``fast-judge-rule``: ``fast-judge-pred`` plus the default gap rule's verdict on the proposal
  (``rule ok`` or ``rule veto`` and the check that fails, ``service.safety.GAP_CHECKS``; fixed as
  the prediction is).  The ``fast-judge-pred`` judge missed what the rule checks outside the
  prediction's braking (a car alongside, a short TTC to the new leader): the braking dominated
  what it learnt.  Shown the verdict, the judge can learn from the rollout labels where the rule
  is wrong; what it learnt is that a veto for a phantom follower alone usually is
  (``bench/safety.py`` scores it against the rule).
* ``fast-judge-view``: ``fast-judge-rule`` plus, when the sensors see less far back than the radar
  (``Observation.visible_behind_m``: the ego near a recorded section's start), how far back they see
  [m]: ``view N``.  The phantom follower's predicted braking saturates (it is assumed at the edge of
  the view, so close behind the ego that it must brake fully), so the ``fast-judge-rule`` prompt
  reads the same whether the view ends 3 m or 40 m back; on the rollout labels a phantom veto is
  right about twice as often in the first case as in the second.

Every plan builder has the signature ``(obs, action, neighbours, plan_step_s,
relative, reference=None)``; ``reference`` is the deterministic plan's three absolute
``(x, y)`` waypoints [m] (only ``guided`` uses it, and writes ``ref none`` without).
Positions are relative to the ego when ``relative`` is True (the local backend's
default), absolute otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from client.models import Action, Observation, Slot
from service.llm import prompts as paper
from service.llm.base import ChatMessage
from service.llm.config import PROMPT_STYLE_NAMES, PromptStyle
from service.llm.prompts import to_absolute
from service.llm.schema import (
    JUDGE,
    PLAN_DM,
    PLAN_POSITION_KEYS,
    PLAN_POSITIONS,
    SAFETY,
    AnswerFormat,
    Verdict,
    parse_dm_answer,
    parse_judge_answer,
    parse_plan_answer,
    parse_safety_answer,
    plan_dm_for,
    to_dm,
)
from service.ports import Neighbour
from service.prediction import PredictionConfig, predict_change
from service.scene import TARGET_LANE_SLOTS, bumper_gap_m, sight_distances, speed_aligned_dx_m, target_lane

#: Three absolute (x, y) waypoints [m] of the deterministic planner, at t_k = k * plan_step_s.
Reference = Sequence[tuple[float, float]]


class PlanMessages(Protocol):
    def __call__(self, obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                 relative: bool, reference: Reference | None = None) -> list[ChatMessage]: ...


class SafetyMessages(Protocol):
    """The safety prompt for ``proposed`` (LLC or RLC); the paper's styles do not show it to the LLM."""

    def __call__(self, obs: Observation, proposed: Action) -> list[ChatMessage]: ...


def _chat(system: str, user: str) -> list[ChatMessage]:
    return [{"role": "system", "content": system}, {"role": "user", "content": user}]


def _f(v: float) -> str:
    return f"{v:.1f}"


def plan_system_message(plan_step_s: float, relative: bool) -> str:
    frame = "relative to the ego (ego at x 0, y 0)" if relative else "in absolute road coordinates"
    keys = ", ".join(f'"{k}"' for k in PLAN_POSITION_KEYS)
    return (f"Predict the ego vehicle's positions t1, t2, t3 = {plan_step_s:g}, {2 * plan_step_s:g}, "
            f"{3 * plan_step_s:g} s ahead, {frame}, metres; x forward, y right (left lane = lower y). "
            f'Answer JSON {{{keys}, "reason"}}.')


def _vehicle(obs: Observation, slot: Slot) -> str:
    v = obs.neighbour(slot)
    if v is None:
        return "none"
    if slot in (Slot.LEFT_ALONGSIDE, Slot.RIGHT_ALONGSIDE):
        return "yes"
    return f"{_f(max(0.0, bumper_gap_m(obs.ego, v)))} vx {_f(v.vx_mps)}"




def _side(obs: Observation, action: Action) -> str:
    if target_lane(obs, action) is None:
        return "no lane"
    lead, along, follow = TARGET_LANE_SLOTS[action]
    return f"ahead {_vehicle(obs, lead)}, alongside {_vehicle(obs, along)}, behind {_vehicle(obs, follow)}"


def _compact_plan_user(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                       relative: bool, plan_step_s: float = 1.0) -> str:
    ego, lanes = obs.ego, obs.lanes
    x0, y0 = (0.0, 0.0) if relative else (ego.x_m, ego.y_m)
    dy = -ego.y_m if relative else 0.0
    sight = sight_distances(obs)
    lane_t = target_lane(obs, action)
    target = "none" if lane_t is None else _f(lanes.centre_y_m(lane_t) + dy)
    cv = " ".join(_f(x0 + ego.vx_mps * k * plan_step_s) for k in range(1, 4))
    past = "; ".join(
        f"{nb.maneuver.value} " + " ".join(f"{_f(x0 + a)},{_f(y0 + b)}" for a, b in zip(nb.future_dx_m, nb.future_dy_m))
        for nb in neighbours) or "none"
    return (f"cmd {action.value}. x {_f(x0)} y {_f(y0)} vx {_f(ego.vx_mps)} vy {ego.vy_mps:.2f} "
            f"ax {_f(ego.ax_mps2)} ay {ego.ay_mps2:.2f}. cv {cv}. "
            f"lane {lanes.ego_lane + 1}/{lanes.n_lanes} centre y {_f(lanes.centre_y_m(lanes.ego_lane) + dy)}, "
            f"target centre y {target}, road y {_f(lanes.markings_y_m[0] + dy)} to {_f(lanes.markings_y_m[-1] + dy)}. "
            f"front {_f(sight.front_m)} vx {_f(sight.preceding_vx_mps)}, back {_f(sight.back_m)}. "
            f"past {past}.")


def compact_plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                          relative: bool, reference: Reference | None = None) -> list[ChatMessage]:
    """The compact plan prompt (``reference`` is not used)."""
    return _chat(plan_system_message(plan_step_s, relative),
                 _compact_plan_user(obs, action, neighbours, relative, plan_step_s))


def _points(pts: Sequence[tuple[float, float]]) -> str:
    return " ".join(f"{_f(x)},{_f(y)}" for x, y in pts)


def _guided_plan_user(obs: Observation, action: Action, neighbours: Sequence[Neighbour], relative: bool,
                      plan_step_s: float, reference: Reference | None) -> str:
    ego, lanes = obs.ego, obs.lanes
    x0, y0 = (0.0, 0.0) if relative else (ego.x_m, ego.y_m)
    ox, oy = (ego.x_m, ego.y_m) if relative else (0.0, 0.0)  # subtracted from absolute positions
    sight = sight_distances(obs)
    lane_t = target_lane(obs, action)
    target = "none" if lane_t is None else _f(lanes.centre_y_m(lane_t) - oy)
    side = f" {'left' if action is Action.LLC else 'right'} lane: {_side(obs, action)}." \
        if action is not Action.LK else ""
    past = "; ".join(
        f"{nb.maneuver.value} " + _points([(x0 + dx, y0 + dy) for dx, dy in
                                           zip(speed_aligned_dx_m(ego, nb, plan_step_s), nb.future_dy_m)])
        for nb in neighbours) or "none"
    ref = "none" if reference is None else _points([(x - ox, y - oy) for x, y in reference])
    return (f"cmd {action.value}. vx {_f(ego.vx_mps)} vy {ego.vy_mps:.2f} ax {_f(ego.ax_mps2)} "
            f"ay {ego.ay_mps2:.2f}. lane {lanes.ego_lane + 1}/{lanes.n_lanes} centre y "
            f"{_f(lanes.centre_y_m(lanes.ego_lane) - oy)}, target centre y {target}. "
            f"front {_f(sight.front_m)} vx {_f(sight.preceding_vx_mps)}, back {_f(sight.back_m)}.{side} "
            f"past {past}. ref {ref}.")


def guided_plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                         relative: bool, reference: Reference | None = None) -> list[ChatMessage]:
    """The guided plan prompt: compact state, aligned neighbours, the deterministic plan last."""
    return _chat(plan_system_message(plan_step_s, relative),
                 _guided_plan_user(obs, action, neighbours, relative, plan_step_s, reference))


def paper_plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                        relative: bool, reference: Reference | None = None) -> list[ChatMessage]:
    """The paper's prompt (``service.llm.prompts``; it has no reference plan)."""
    return paper.plan_messages(obs, action, neighbours, plan_step_s, relative)


SAFETY_SYSTEM = ('Choose the ego vehicle\'s safe action: LLC (left lane change), RLC (right lane change) '
                 'or LK (keep lane). Gaps in metres, speeds in m/s. Answer JSON {"action", "reason"}.')


def safety_user_message(obs: Observation) -> str:
    ego = obs.ego
    sight = sight_distances(obs)
    return (f"vx {_f(ego.vx_mps)} vy {ego.vy_mps:.2f} ax {_f(ego.ax_mps2)}. "
            f"lane {obs.lanes.ego_lane + 1}/{obs.lanes.n_lanes}. "
            f"front {_f(sight.front_m)} vx {_f(sight.preceding_vx_mps)}, back {_f(sight.back_m)}. "
            f"left: {_side(obs, Action.LLC)}. right: {_side(obs, Action.RLC)}.")


def compact_safety_messages(obs: Observation, proposed: Action = Action.LK) -> list[ChatMessage]:
    """The compact safety prompt (also the guided and fast styles'); the proposal is not shown."""
    return _chat(SAFETY_SYSTEM, safety_user_message(obs))


def paper_safety_messages(obs: Observation, proposed: Action = Action.LK) -> list[ChatMessage]:
    """The paper's safety prompt (``service.llm.prompts``); the proposal is not shown."""
    return paper.safety_messages(obs)


JUDGE_SYSTEM = ("Is the ego vehicle's proposed lane change safe to start now? Gaps in m; speeds of the others "
                "relative to the ego in m/s (+ = faster); ttc in s. Answer JSON {\"v\": 0 safe; unsafe: 1 a car "
                "alongside, 2 the rear car, 3 the car ahead, 4 other}.")


def _judge_vehicle(obs: Observation, slot: Slot, behind: bool) -> str:
    """``gap dv`` [m, m/s, whole numbers: a digit is a token] of the vehicle in ``slot`` and, when
    it closes in, ``ttc`` [s]; ``none`` when the slot is empty."""
    v = obs.neighbour(slot)
    if v is None:
        return "none"
    gap = max(0.0, bumper_gap_m(obs.ego, v))
    dv = v.vx_mps - obs.ego.vx_mps
    closing = dv if behind else -dv  # > 0: the gap shrinks
    ttc = f" ttc {min(gap / closing, 99.0):.0f}" if closing > 0.05 else ""
    dv_text = f"{dv:+.0f}"
    return f"{gap:.0f} {'0' if dv_text in ('+0', '-0') else dv_text}{ttc}"


def judge_user_message(obs: Observation, proposed: Action) -> str:
    """What the decision needs: the ego's speed, its leader, and the target lane's vehicles."""
    lead, along, follow = TARGET_LANE_SLOTS[proposed]
    side = "left" if proposed is Action.LLC else "right"
    target = "no lane" if target_lane(obs, proposed) is None else (
        f"ahead {_judge_vehicle(obs, lead, False)}, "
        f"{'alongside, ' if obs.neighbour(along) is not None else ''}behind {_judge_vehicle(obs, follow, True)}")
    front = _judge_vehicle(obs, Slot.PRECEDING, False)
    return f"{proposed.value}. vx {obs.ego.vx_mps:.0f}. front {front}. {side} {target}."


def judge_reason(obs: Observation, proposed: Action, verdict: Verdict) -> str:
    """The reason of a verdict in words, with the observation's numbers (the judge answers a code)."""
    lead, along, follow = TARGET_LANE_SLOTS[proposed]
    side = "left" if proposed is Action.LLC else "right"

    def facts(slot: Slot, what: str) -> str:
        v = obs.neighbour(slot)
        if v is None:
            return f"no {what}"
        return f"{what} gap {max(0.0, bumper_gap_m(obs.ego, v)):.0f} m, {v.vx_mps - obs.ego.vx_mps:+.1f} m/s"

    if verdict is Verdict.SAFE:
        return f"{proposed.value} safe: {side} lane {facts(lead, 'car ahead')}, {facts(follow, 'rear car')}"
    hazard = {Verdict.ALONGSIDE: f"a vehicle alongside in the {side} lane",
              Verdict.REAR: f"{side} lane {facts(follow, 'rear car')}",
              Verdict.AHEAD: f"{side} lane {facts(lead, 'car ahead')}",
              Verdict.OTHER: f"the {side} lane will not stay clear"}[verdict]
    return f"{proposed.value} unsafe: {hazard}"


def _judged(proposed: Action) -> Action:
    if proposed is Action.LK:
        raise ValueError("the judge judges lane changes; LK needs no judgement (the fast path)")
    return proposed


def judge_safety_messages(obs: Observation, proposed: Action) -> list[ChatMessage]:
    """The judge's prompt: the proposed lane change and the target lane (``fast-judge`` style)."""
    return _chat(JUDGE_SYSTEM, judge_user_message(obs, _judged(proposed)))


PREDICTED_JUDGE_SYSTEM = (JUDGE_SYSTEM + " pred = a 5 s prediction of the change: brake = the rear car's "
                          "hardest braking in m/s2 (assumed = a rear car assumed just out of view), ttc = the "
                          "lowest ttc and with whom.")
#: The prediction the ``fast-judge-pred`` prompt states: the default one (the module docstring says why).
JUDGE_PREDICTION = PredictionConfig()


def prediction_text(obs: Observation, proposed: Action) -> str:
    """``pred brake B[ assumed] ttc T ahead|rear``: the prediction's facts (``brake none``: no rear car,
    ``ttc none``: no one closes in); B [m/s2] with one decimal (b_safe is 4), T [s] one decimal under 10."""
    p = predict_change(obs, proposed, JUDGE_PREDICTION)
    brake = "none" if not math.isfinite(p.follower_accel_mps2) else (
        f"{max(0.0, -p.follower_accel_mps2):.1f}{' assumed' if p.phantom else ''}")
    ttc = "none" if not math.isfinite(p.min_ttc_s) else (
        f"{p.min_ttc_s:.1f}" if p.min_ttc_s < 10 else f"{min(p.min_ttc_s, 99.0):.0f}")
    with_ = "" if p.ttc_with is None else (" rear" if p.ttc_with == p.follower else " ahead")
    return f"pred brake {brake} ttc {ttc}{with_}."


def predicted_judge_safety_messages(obs: Observation, proposed: Action) -> list[ChatMessage]:
    """The ``fast-judge-pred`` judge's prompt: ``fast-judge``'s and the prediction's facts."""
    proposed = _judged(proposed)
    return _chat(PREDICTED_JUDGE_SYSTEM, f"{judge_user_message(obs, proposed)} {prediction_text(obs, proposed)}")


RULED_JUDGE_SYSTEM = (PREDICTED_JUDGE_SYSTEM + " rule = the gap rule's verdict: ok, or veto and the check that "
                      "fails (alongside, gap, brake, ttc, no lane).")


def rule_text(obs: Observation, proposed: Action) -> str:
    """``rule ok`` or ``rule veto CHECK``: the default gap rule's verdict on the proposal
    (``service.safety.gap_acceptance`` with ``PlannerConfig()``, whatever the service's rule is set to:
    a fixed definition, as ``prediction_text``'s)."""
    # Imported here: service.safety and service.planner import this module (PlannerConfig holds a PromptSpec).
    from service.planner.config import PlannerConfig
    from service.safety import gap_acceptance

    gap = gap_acceptance(obs, proposed, PlannerConfig())
    return "rule ok." if gap.ok else f"rule veto {gap.check}."


def ruled_judge_safety_messages(obs: Observation, proposed: Action) -> list[ChatMessage]:
    """The ``fast-judge-rule`` judge's prompt: ``fast-judge-pred``'s and the gap rule's verdict."""
    proposed = _judged(proposed)
    return _chat(RULED_JUDGE_SYSTEM, f"{judge_user_message(obs, proposed)} {prediction_text(obs, proposed)} "
                                     f"{rule_text(obs, proposed)}")


VIEW_JUDGE_SYSTEM = (RULED_JUDGE_SYSTEM + " view = how far back the sensors see, when less than the radar "
                     "(vehicles beyond it are unseen).")


def view_text(obs: Observation) -> str:
    """`` view N``: how far back [m, whole] the sensors see when less than the radar's range; empty with
    the whole range (``Observation.visible_behind_m`` None)."""
    return "" if obs.visible_behind_m is None else f" view {obs.visible_behind_m:.0f}."


def viewed_judge_safety_messages(obs: Observation, proposed: Action) -> list[ChatMessage]:
    """The ``fast-judge-view`` judge's prompt: ``fast-judge-rule``'s and how far back the view reaches."""
    proposed = _judged(proposed)
    return _chat(VIEW_JUDGE_SYSTEM, f"{judge_user_message(obs, proposed)} {prediction_text(obs, proposed)} "
                                    f"{rule_text(obs, proposed)}{view_text(obs)}")


FAST_SYSTEM = ("Predict the ego vehicle's positions at t = 1, 2, 3 s in dm relative to the ego, x forward, "
               "y right (left lane = lower y). nb = similar past trajectories aligned to the ego, ref = a "
               'reference plan. Answer JSON {"p": [x1, y1, x2, y2, x3, y3], "r": reason}.')


def _g(v: float, decimals: int = 1) -> str:
    """A number with ``decimals`` decimals, never ``-0.0`` (a sign that carries no information costs a token)."""
    text = f"{v:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def _fast_side(obs: Observation, action: Action) -> str:
    if target_lane(obs, action) is None:
        return "no lane"

    def one(slot: Slot) -> str:
        v = obs.neighbour(slot)
        return "none" if v is None else f"{max(0.0, bumper_gap_m(obs.ego, v)):.0f} {_g(v.vx_mps)}"

    lead, along, follow = TARGET_LANE_SLOTS[action]
    return f"ahead {one(lead)}, {'alongside, ' if obs.neighbour(along) is not None else ''}behind {one(follow)}"


def _dm_points(pts: Sequence[tuple[float, float]]) -> str:
    return " ".join(f"{to_dm(x)} {to_dm(y)}" for x, y in pts)


def _fast_plan_user(obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                    reference: Reference) -> str:
    ego, lanes = obs.ego, obs.lanes
    sight = sight_distances(obs)
    goal = target_lane(obs, action)
    goal = lanes.ego_lane if goal is None else goal
    side = f" {'left' if action is Action.LLC else 'right'} {_fast_side(obs, action)}." \
        if action is not Action.LK else ""
    nbs = "; ".join(_dm_points(list(zip(speed_aligned_dx_m(ego, nb, plan_step_s), nb.future_dy_m)))
                    for nb in neighbours) or "none"
    ref = _dm_points([(x - ego.x_m, y - ego.y_m) for x, y in reference])
    return (f"{action.value}. vx {_g(ego.vx_mps)} vy {_g(ego.vy_mps, 2)} ax {_g(ego.ax_mps2)} "
            f"ay {_g(ego.ay_mps2, 2)}. lane dy {to_dm(lanes.centre_y_m(goal) - ego.y_m)}. front {sight.front_m:.0f} "
            f"{_g(sight.preceding_vx_mps)}, back {sight.back_m:.0f}.{side} nb {nbs}. ref {ref}.")


def fast_plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour], plan_step_s: float,
                       relative: bool, reference: Reference | None = None) -> list[ChatMessage]:
    """The fast plan prompt (module docstring); positions are always ego-relative (``relative`` is implied).

    ValueError without ``reference``: the fine-tuned model corrects it.
    """
    if reference is None or len(reference) != 3:
        raise ValueError("the fast prompt needs the deterministic plan's three waypoints (reference)")
    return _chat(FAST_SYSTEM, _fast_plan_user(obs, action, neighbours, plan_step_s, reference))


@dataclass(frozen=True)
class PlanSpec:
    """What a prompt style asks for and how its answer becomes waypoints."""

    style: str
    messages: PlanMessages
    answer_format: AnswerFormat

    def answer_for(self, action: Action, min_lane_change_dy_m: float) -> AnswerFormat:
        """The answer format to ask for ``action``: for ``positions_dm``, a lane change's last
        lateral position bounded to the validation's minimum motion (+1 dm for rounding)."""
        if self.answer_format.name != PLAN_DM.name:
            return self.answer_format
        return plan_dm_for(action, math.ceil(min_lane_change_dy_m * 10.0) + 1)

    def waypoints(self, text: str, obs: Observation, reference: Reference, relative: bool
                  ) -> tuple[tuple[float, ...], tuple[float, ...], str]:
        """(xs, ys) absolute [m] and the reason of an answer; ``LLMMalformedError`` when it does not parse."""
        if self.answer_format.name == PLAN_DM.name:
            a, relative = parse_dm_answer(text), True  # decimetres, always relative to the ego
        else:
            a = parse_plan_answer(text)
        xs, ys = to_absolute(obs, a.xs_m, a.ys_m, relative)
        return xs, ys, a.reason


@dataclass(frozen=True)
class SafetySpec:
    """What a style's safety layer asks and how its answer becomes the LLM's action.

    ``judge``: the LLM sees the proposed lane change and answers safe / unsafe (``JUDGE``);
    otherwise it picks an action on its own, as in the paper (``SAFETY``).
    """

    style: str
    messages: SafetyMessages
    answer_format: AnswerFormat

    @property
    def judge(self) -> bool:
        return self.answer_format.name == JUDGE.name

    def action(self, text: str, obs: Observation, proposed: Action) -> tuple[Action, str]:
        """(the LLM's action, its reason): a judge's "safe" is the proposal, "unsafe" is LK (its
        reason is written from the verdict, ``judge_reason``).  ``LLMMalformedError`` when the
        answer does not parse."""
        if self.judge:
            verdict = parse_judge_answer(text)
            return (proposed if verdict is Verdict.SAFE else Action.LK), judge_reason(obs, proposed, verdict)
        answer = parse_safety_answer(text)
        return answer.action, answer.reason


#: Prompt builders by style: (plan_messages, safety_messages).  The ``JUDGE_STYLES`` plan like ``fast``
#: and judge the proposal (``SafetySpec.judge``).
PROMPT_STYLES: dict[str, tuple[PlanMessages, SafetyMessages]] = {
    "paper": (paper_plan_messages, paper_safety_messages),
    "compact": (compact_plan_messages, compact_safety_messages),
    "guided": (guided_plan_messages, compact_safety_messages),
    "fast": (fast_plan_messages, compact_safety_messages),
    "fast-judge": (fast_plan_messages, judge_safety_messages),
    "fast-judge-pred": (fast_plan_messages, predicted_judge_safety_messages),
    "fast-judge-rule": (fast_plan_messages, ruled_judge_safety_messages),
    "fast-judge-view": (fast_plan_messages, viewed_judge_safety_messages),
}
JUDGE_STYLES = ("fast-judge", "fast-judge-pred", "fast-judge-rule", "fast-judge-view")
_PLAN_FORMATS: dict[str, AnswerFormat] = {"fast": PLAN_DM} | {name: PLAN_DM for name in JUDGE_STYLES}
_SAFETY_FORMATS: dict[str, AnswerFormat] = {name: JUDGE for name in JUDGE_STYLES}


def safety_spec(name: str) -> SafetySpec:
    """The safety side of a style; ValueError naming the valid styles."""
    _, safety_messages = prompt_style(name)
    return SafetySpec(style=name, messages=safety_messages, answer_format=_SAFETY_FORMATS.get(name, SAFETY))


def plan_spec(name: str) -> PlanSpec:
    """The plan side of a style (prompt, answer format, decoding); ValueError naming the valid styles."""
    plan_messages, _ = prompt_style(name)
    return PlanSpec(style=name, messages=plan_messages, answer_format=_PLAN_FORMATS.get(name, PLAN_POSITIONS))


@dataclass(frozen=True)
class PromptSpec:
    """The prompts the planner and the safety check send: a style and a position frame.

    Owned by them (``PlannerConfig.prompt``), not by a backend: a backend only carries
    messages and an answer format.  The service resolves it once at start-up
    (``service.llm.resolve_prompt``: the configuration, else the adapter card).
    """

    style: PromptStyle = "paper"
    #: Positions in prompts and answers relative to the ego (x0, y0) = (0, 0); the ``fast`` styles'
    #: decimetre format is relative whatever this says.
    relative_positions: bool = True

    def __post_init__(self) -> None:
        prompt_style(self.style)  # ValueError naming the valid styles
        if not isinstance(self.relative_positions, bool):
            raise ValueError(f"PromptSpec.relative_positions must be a bool, got {self.relative_positions!r}")

    @property
    def plan(self) -> PlanSpec:
        return plan_spec(self.style)

    @property
    def safety(self) -> SafetySpec:
        return safety_spec(self.style)


def prompt_style(name: str) -> tuple[PlanMessages, SafetyMessages]:
    """(plan_messages, safety_messages) of a style; ValueError naming the valid ones."""
    try:
        return PROMPT_STYLES[name]
    except KeyError:
        raise ValueError(f"prompt style {name!r}: choose one of {', '.join(PROMPT_STYLE_NAMES)}") from None
