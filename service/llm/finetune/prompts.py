"""A compact prompt variant for the fine-tuned small model.

Same information as the paper's prompt (``service.llm.prompts``), written as short
``key value`` fields in a fixed order: about a third of the paper prompt's tokens,
which matters on CPU both for training (cost grows with the tokens) and for serving
(prompt evaluation dominates a 135M model's latency).  Two derived facts are stated
outright because a 135M model cannot multiply reliably: the constant-velocity
positions ``cv`` (vx * t_k) and the lateral offset to the target lane's centre.

The signatures match ``service.llm.prompts.plan_messages`` / ``safety_messages`` so
a caller can switch styles with ``PROMPT_STYLES[style]``.  Positions are relative
to the ego when ``relative`` is True (the local backend's default), absolute otherwise.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from client.models import Action, Observation, Slot
from service.llm import prompts as paper
from service.llm.base import ChatMessage
from service.llm.scene import bumper_gap_m, sight_distances, target_lane
from service.llm.schema import PLAN_POSITION_KEYS
from service.ports import Neighbour

PROMPT_STYLE_NAMES: tuple[str, ...] = ("paper", "compact")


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


def _side(obs: Observation, action: Action, lead: Slot, along: Slot, follow: Slot) -> str:
    if target_lane(obs, action) is None:
        return "no lane"
    return f"ahead {_vehicle(obs, lead)}, alongside {_vehicle(obs, along)}, behind {_vehicle(obs, follow)}"


def plan_user_message(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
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


def plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                  plan_step_s: float, relative: bool) -> list[ChatMessage]:
    return [{"role": "system", "content": plan_system_message(plan_step_s, relative)},
            {"role": "user", "content": plan_user_message(obs, action, neighbours, relative, plan_step_s)}]


SAFETY_SYSTEM = ('Choose the ego vehicle\'s safe action: LLC (left lane change), RLC (right lane change) '
                 'or LK (keep lane). Gaps in metres, speeds in m/s. Answer JSON {"action", "reason"}.')


def safety_user_message(obs: Observation) -> str:
    ego = obs.ego
    sight = sight_distances(obs)
    left = _side(obs, Action.LLC, Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING)
    right = _side(obs, Action.RLC, Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE, Slot.RIGHT_FOLLOWING)
    return (f"vx {_f(ego.vx_mps)} vy {ego.vy_mps:.2f} ax {_f(ego.ax_mps2)}. "
            f"lane {obs.lanes.ego_lane + 1}/{obs.lanes.n_lanes}. "
            f"front {_f(sight.front_m)} vx {_f(sight.preceding_vx_mps)}, back {_f(sight.back_m)}. "
            f"left: {left}. right: {right}.")


def safety_messages(obs: Observation) -> list[ChatMessage]:
    return [{"role": "system", "content": SAFETY_SYSTEM}, {"role": "user", "content": safety_user_message(obs)}]


PlanMessages = Callable[[Observation, Action, Sequence[Neighbour], float, bool], list[ChatMessage]]
SafetyMessages = Callable[[Observation], list[ChatMessage]]

#: Prompt builders by style: (plan_messages, safety_messages).
PROMPT_STYLES: dict[str, tuple[PlanMessages, SafetyMessages]] = {
    "paper": (paper.plan_messages, paper.safety_messages),
    "compact": (plan_messages, safety_messages),
}


def prompt_style(name: str) -> tuple[PlanMessages, SafetyMessages]:
    """(plan_messages, safety_messages) of a style; ValueError naming the valid ones."""
    try:
        return PROMPT_STYLES[name]
    except KeyError:
        raise ValueError(f"prompt style {name!r}: choose one of {', '.join(PROMPT_STYLE_NAMES)}") from None
