"""Prompts after the paper's Fig. 2 (role text and prompt wording).

Every prompt is two chat messages.  The system message is the constant part (the
role, the function and its schema, the frame conventions); it depends only on the
configuration, never on the request, so llama.cpp reuses its evaluated tokens from
one call to the next (prefix caching).  The user message is the paper's prompt,
filled with the request.

With ``relative=True`` all positions are given relative to the ego's current
position (the ego is at x = 0, y = 0); ``to_absolute`` converts an answer back.
"""

from __future__ import annotations

from collections.abc import Sequence

from client.models import Action, Observation, Slot
from service.llm.base import ChatMessage
from service.llm.schema import PLAN_POSITION_KEYS
from service.ports import Neighbour
from service.scene import bumper_gap_m, sight_distances, speed_aligned_dx_m, target_lane

#: The paper's "LLM role" (Fig. 2), verbatim.
PLAN_ROLE = (
    "You are an AI assistant capable of predicting a vehicle's next position on a highway. "
    "You will be provided with commands to change to the left lane, right lane, or keep in the same lane. "
    "You are given information about the current velocity, acceleration, and position of the ego-vehicle. "
    "Additionally, you are provided with information about the front and back sight distance with other "
    "vehicles, including the preceding vehicle's x velocity. "
    "You are also given past similar trajectories for the given state information."
)

SAFETY_ROLE = (
    "You are an AI assistant acting as the safety layer of a vehicle on a highway. "
    "You are given information about the current velocity, acceleration, and position of the ego-vehicle, "
    "the front and back sight distance with other vehicles, including the preceding vehicle's x velocity, "
    "and the vehicles ahead and behind in the lanes to the left and right. "
    "Choose the safest high-level action: LLC (change to the left lane), RLC (change to the right lane) "
    "or LK (keep in the same lane). Change lanes only when the target lane exists and the gaps to the "
    "vehicles ahead and behind in it are large; otherwise keep the lane."
)

SAFETY_INSTRUCTIONS = ("Considering the state information, choose the safe action for the ego-vehicle and "
                       "briefly explain your reason.")

_FRAME = ("Units: metres, seconds, m/s, m/s^2. x grows in the driving direction; y grows to the right, "
          "so a change to the left lane decreases y and a change to the right lane increases y.")

COMMANDS: dict[Action, str] = {
    Action.LLC: "change to the left lane",
    Action.RLC: "change to the right lane",
    Action.LK: "keep in the same lane",
}


def _f(v: float) -> str:
    return f"{v:.1f}"


#: The constant sentences of the paper's prompt; they go to the system message (the cached prefix).
PLAN_INSTRUCTIONS = (
    "Considering the state information and command, predict the next x and y position for the ego-vehicle "
    "for the next three states. You should make logical predictions to avoid collision with other vehicles, "
    "ensure safe travel, and smooth speed transitions. You should briefly explain your reason for the "
    "predictions made."
)


def plan_system_message(plan_step_s: float, relative: bool) -> str:
    """The constant prefix of every planning prompt (role, function, instructions, frame)."""
    origin = ("All positions are relative to the ego-vehicle's current position, which is x 0, y 0."
              if relative else "All positions are absolute road coordinates.")
    keys = ", ".join(f'"{k}": {k[-1]}' for k in PLAN_POSITION_KEYS)
    return (
        f"{PLAN_ROLE}\n\n"
        "LLM Prediction Functions: Predict the next x,y coordinate of the ego-vehicle with respect to given "
        "Position Parameters (x, y, velocity, acceleration).\n"
        f"{PLAN_INSTRUCTIONS}\n"
        f"States t1, t2, t3 are {plan_step_s:g} s, {2 * plan_step_s:g} s and {3 * plan_step_s:g} s ahead. "
        f"{_FRAME} {origin}\n"
        f'Call predict_next_states: answer with its JSON arguments only: {{{keys}, "reason": "..."}}'
    )


def _neighbours_text(obs: Observation, neighbours: Sequence[Neighbour], relative: bool,
                     plan_step_s: float) -> str:
    """Each neighbour's future, aligned to the ego (position and speed), written like the answer.

    Small models copy what they see; writing the past trajectories in the answer's own
    format, already aligned to the ego's position and speed, makes the nearest
    neighbour the easiest thing to copy and a sensible one.
    """
    if not neighbours:
        return "none"
    x0, y0 = (0.0, 0.0) if relative else (obs.ego.x_m, obs.ego.y_m)
    items = []
    for i, nb in enumerate(neighbours, start=1):
        dxs = speed_aligned_dx_m(obs.ego, nb, plan_step_s)
        pts = ", ".join(f'"t{k}_x": {_f(x0 + dx)}, "t{k}_y": {_f(y0 + dy)}'
                        for k, (dx, dy) in enumerate(zip(dxs, nb.future_dy_m), start=1))
        items.append(f"[{i}] {nb.maneuver.value} {{{pts}}}")
    return "; ".join(items)


def plan_user_message(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                      relative: bool, plan_step_s: float = 1.0) -> str:
    """The paper's prompt, filled with the state, surroundings, neighbours, command and road."""
    ego, lanes = obs.ego, obs.lanes
    x0, y0 = (ego.x_m, ego.y_m) if not relative else (0.0, 0.0)
    dy = 0.0 if not relative else -ego.y_m
    sight = sight_distances(obs)
    marks = ", ".join(_f(m + dy) for m in lanes.markings_y_m)
    lane_t = target_lane(obs, action)
    target = ("the target lane does not exist" if lane_t is None
              else f"target lane centre y {_f(lanes.centre_y_m(lane_t) + dy)}")
    return (
        f"You are given the current state with x position {_f(x0)}, y position {_f(y0)}, "
        f"x velocity {_f(ego.vx_mps)}, y velocity {ego.vy_mps:.2f}, acceleration in x {_f(ego.ax_mps2)}, "
        f"acceleration in y {ego.ay_mps2:.2f}, front sight distance {_f(sight.front_m)}, "
        f"back sight distance {_f(sight.back_m)}, and preceding vehicle's x velocity "
        f"{_f(sight.preceding_vx_mps)}, along with similar past trajectories: "
        f"{_neighbours_text(obs, neighbours, relative, plan_step_s)}. "
        f"You are also given a command to {COMMANDS[action]}. "
        f"Highway boundaries for the y-position: {_f(lanes.markings_y_m[0] + dy)} and "
        f"{_f(lanes.markings_y_m[-1] + dy)}; lane markings at y {marks}; {target}."
    )


def plan_messages(obs: Observation, action: Action, neighbours: Sequence[Neighbour],
                  plan_step_s: float, relative: bool) -> list[ChatMessage]:
    return [{"role": "system", "content": plan_system_message(plan_step_s, relative)},
            {"role": "user", "content": plan_user_message(obs, action, neighbours, relative, plan_step_s)}]


def safety_system_message() -> str:
    """The constant prefix of every safety prompt."""
    return (f"{SAFETY_ROLE}\n{SAFETY_INSTRUCTIONS}\n{_FRAME}\n"
            'Answer with JSON only: {"action": "LLC" or "RLC" or "LK", "reason": "..."}')


def _lane_text(obs: Observation, side: str, lead: Slot, along: Slot, follow: Slot, lane: int | None) -> str:
    if lane is None:
        return f"There is no lane to the {side}."
    parts = []
    for slot, where in ((lead, "ahead"), (along, "alongside"), (follow, "behind")):
        v = obs.neighbour(slot)
        if v is None:
            parts.append(f"no vehicle {where}")
        elif slot is along:
            parts.append("a vehicle alongside")
        else:
            parts.append(f"a vehicle {where} at gap {_f(max(0.0, bumper_gap_m(obs.ego, v)))} "
                         f"with x velocity {_f(v.vx_mps)}")
    return f"In the lane to the {side}: " + ", ".join(parts) + "."


def safety_user_message(obs: Observation) -> str:
    """The state alone (no RL action): ego state, own-lane gaps, the neighbouring lanes."""
    ego = obs.ego
    sight = sight_distances(obs)
    left = _lane_text(obs, "left", Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING,
                      target_lane(obs, Action.LLC))
    right = _lane_text(obs, "right", Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE, Slot.RIGHT_FOLLOWING,
                       target_lane(obs, Action.RLC))
    return (
        f"You are given the current state with x velocity {_f(ego.vx_mps)}, y velocity {ego.vy_mps:.2f}, "
        f"acceleration in x {_f(ego.ax_mps2)}, acceleration in y {ego.ay_mps2:.2f}, "
        f"lane {obs.lanes.ego_lane + 1} of {obs.lanes.n_lanes} counted from the left, "
        f"front sight distance {_f(sight.front_m)}, back sight distance {_f(sight.back_m)}, and preceding "
        f"vehicle's x velocity {_f(sight.preceding_vx_mps)}. {left} {right}"
    )


def safety_messages(obs: Observation) -> list[ChatMessage]:
    return [{"role": "system", "content": safety_system_message()},
            {"role": "user", "content": safety_user_message(obs)}]


def to_absolute(obs: Observation, xs_m: Sequence[float], ys_m: Sequence[float],
                relative: bool) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Positions of an answer in the absolute road frame [m]."""
    if not relative:
        return tuple(xs_m), tuple(ys_m)
    return (tuple(obs.ego.x_m + x for x in xs_m), tuple(obs.ego.y_m + y for y in ys_m))
