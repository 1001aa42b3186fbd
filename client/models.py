"""The public wire contract of the HighwayLLM planning service (pydantic v2).

Everything a simulator sends or receives is defined here; the service and the
simulator both import these models; of the project, this module imports only the road
model (``client.road``).

Frame and units (docs/architecture.md): SI units; the road frame has x along the driving
direction and y lateral, downwards as in highD, positions at the box centre; lanes
are numbered from 0 at the median (the leftmost lane), so a left lane change
*decreases* y.

Models are strict: unknown fields are rejected, a bool is not a number, NaN and
infinities are rejected, and physical ranges are checked.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic.config import JsonDict
from pydantic_core import InitErrorDetails, PydanticCustomError

from client.road import Road, lane_after

# A finite float that refuses bools and numeric strings.
Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
# A number of an answer: finite, because JSON has no NaN or infinity and pydantic writes them as null.
Finite = Annotated[float, Field(allow_inf_nan=False)]

#: Range of the simulated radar [m]: a slot with no vehicle within it is empty.
RADAR_RANGE_M = 200.0
#: Largest |y| of a lane marking [m]: markings at 1e16 m are no road.
MAX_MARKING_ABS_M = 1e4
#: How far the ego's centre may lie outside the markings of its ``ego_lane`` [m]: the lane is
#: the one of the centre (as the simulator reports it, also mid lane change), up to rounding.
EGO_LANE_TOLERANCE_M = 0.5
#: How far a surrounding vehicle's centre may lie outside the lane its slot names [m]: the slot
#: comes from the lane of the vehicle's centre (:class:`Slot`), so only rounding, or a lane read
#: off a recorded frame while the position is interpolated towards the next, puts it outside.
SLOT_LANE_TOLERANCE_M = 0.5
#: How far a surrounding vehicle may lie on the wrong side of its slot's longitudinal boundary
#: [m] (:class:`Slot`): positions rounded to decimetres, or box lengths estimated by a sensor,
#: put a vehicle near a boundary on either side of it; half a metre is a tenth of a car.
SLOT_X_TOLERANCE_M = 0.5

# A lane marking's lateral position [m]: finite and within MAX_MARKING_ABS_M.
Marking = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-MAX_MARKING_ABS_M, le=MAX_MARKING_ABS_M)]


class Action(str, Enum):
    """The DQN's meta-actions (the paper's A = {LLC, RLC, LK})."""

    LLC = "LLC"  # left lane change (towards the median, y decreases)
    RLC = "RLC"  # right lane change (y increases)
    LK = "LK"  # lane keeping

    @property
    def opposite(self) -> Action:
        """LLC <-> RLC (during a lane change, the action that aborts it); LK stays LK."""
        return {Action.LLC: Action.RLC, Action.RLC: Action.LLC}.get(self, self)


ACTION_ORDER: tuple[Action, ...] = (Action.LLC, Action.RLC, Action.LK)
"""Index order of actions in Q-value vectors."""


class Slot(str, Enum):
    """Where a surrounding vehicle is, relative to the ego (as highD's neighbour ids).

    With ``dx`` the vehicle's centre x minus the ego's and ``half`` the sum of the two
    half lengths (:meth:`Observation._slots_coherent` checks it, with the tolerances
    :data:`SLOT_LANE_TOLERANCE_M` and :data:`SLOT_X_TOLERANCE_M`):

    * ``preceding`` / ``following``: centre in the ego lane, ``dx >= 0`` / ``dx < 0``;
    * ``left_*`` / ``right_*``: centre in the lane left (``ego_lane - 1``, smaller y) /
      right of the ego lane; ``alongside`` when the boxes overlap along x
      (``|dx| < half``), else ``preceding`` (``dx >= half``) or ``following``
      (``dx <= -half``).

    A box overlapping the ego's is not refused: the simulator goes on after a collision
    (``--continue-after-collision``) and reports the vehicles the ego overlaps, by up to a
    whole car width.
    """

    PRECEDING = "preceding"
    FOLLOWING = "following"
    LEFT_PRECEDING = "left_preceding"
    LEFT_ALONGSIDE = "left_alongside"
    LEFT_FOLLOWING = "left_following"
    RIGHT_PRECEDING = "right_preceding"
    RIGHT_ALONGSIDE = "right_alongside"
    RIGHT_FOLLOWING = "right_following"


class _Strict(BaseModel):
    # Field-level strictness (Num) rather than model-level: enums must still accept
    # their string values when FastAPI validates a parsed JSON body in Python mode.
    model_config = ConfigDict(extra="forbid", frozen=True)


class EgoState(_Strict):
    """The ego vehicle's state S_t in the road frame."""

    x_m: Num = Field(ge=-1e5, le=1e5, description="Longitudinal position of the box centre [m].")
    y_m: Num = Field(ge=-1e3, le=1e3, description="Lateral position of the box centre [m], downwards.")
    vx_mps: Num = Field(ge=0.0, le=80.0, description="Longitudinal velocity [m/s] (forward is positive).")
    vy_mps: Num = Field(ge=-10.0, le=10.0, description="Lateral velocity [m/s] (positive is to the right).")
    ax_mps2: Num = Field(ge=-15.0, le=15.0, description="Longitudinal acceleration [m/s²].")
    ay_mps2: Num = Field(ge=-15.0, le=15.0, description="Lateral acceleration [m/s²].")
    length_m: Num = Field(default=4.5, gt=0.5, le=30.0, description="Box length along x [m].")
    width_m: Num = Field(default=1.9, gt=0.5, le=4.0, description="Box width along y [m].")


class SurroundingVehicle(_Strict):
    """One vehicle the radar sees, in one of the eight neighbour slots."""

    slot: Slot = Field(description="Which neighbour slot the vehicle occupies.")
    x_m: Num = Field(ge=-1e5, le=1e5, description="Longitudinal position of its box centre [m].")
    y_m: Num = Field(ge=-1e3, le=1e3, description="Lateral position of its box centre [m].")
    vx_mps: Num = Field(ge=0.0, le=80.0, description="Longitudinal velocity [m/s].")
    vy_mps: Num = Field(default=0.0, ge=-10.0, le=10.0, description="Lateral velocity [m/s].")
    ax_mps2: Num | None = Field(
        default=None, ge=-15.0, le=15.0,
        description="Longitudinal acceleration [m/s²]; null when not measured (the safety layer's prediction "
                    "then holds the vehicle's speed constant).")
    length_m: Num = Field(default=4.5, gt=0.5, le=30.0, description="Box length [m].")
    width_m: Num = Field(default=1.9, gt=0.5, le=4.0, description="Box width [m].")


class LaneGeometry(_Strict):
    """The carriageway the ego drives on: the wire form of :class:`client.road.Road` and the ego's lane."""

    markings_y_m: list[Marking] = Field(
        min_length=2, max_length=9,
        description="Lateral positions of the lane markings [m], ascending; lane i lies between "
                    "markings i and i+1, lane 0 next to the median.")
    ego_lane: int = Field(ge=0, le=7, strict=True, description="Index of the ego's lane (0 = leftmost).")
    changing_to: int | None = Field(
        default=None, ge=0, le=7, strict=True,
        description="The lane a lane change under way is heading to (the ego's own lane once its centre has "
                    "crossed, the lane it started from after an abort), as the client's lane-change state "
                    "machine knows it; null when none is under way or the client does not say. /safety-check "
                    "checks the gaps of such a change again at every decision and aborts it when they fail.")
    returning: bool = Field(
        default=False, strict=True,
        description="Whether the change under way is an abort's return to the lane it started from (then "
                    "changing_to is that lane); false when it is not or the client does not say. "
                    "/safety-check treats a return whose lane fails gap acceptance by its setting "
                    "HIGHWAYLLM_SAFETY_ABORT_RETURN (an abort of the abort turns the ego back into the lane "
                    "it just called off).")

    @model_validator(mode="after")
    def _check(self) -> LaneGeometry:
        m = self.markings_y_m
        if any(b - a < 2.0 or b - a > 6.0 for a, b in zip(m, m[1:])):
            raise ValueError("markings_y_m must ascend with lane widths between 2 and 6 m")
        if self.ego_lane >= len(m) - 1:
            raise ValueError(f"ego_lane {self.ego_lane} does not exist: markings bound {len(m) - 1} lanes")
        # Not necessarily next to ego_lane: a change started while the ego is still returning
        # from an aborted one heads two lanes away.
        if self.changing_to is not None and self.changing_to >= len(m) - 1:
            raise ValueError(f"changing_to {self.changing_to} does not exist: markings bound {len(m) - 1} lanes")
        if self.returning and self.changing_to is None:
            raise ValueError("returning needs changing_to: the lane the return heads back to")
        return self

    @classmethod
    def of(cls, road: Road, ego_lane: int, changing_to: int | None = None, returning: bool = False) -> LaneGeometry:
        """The wire form of ``road`` with the ego in ``ego_lane`` (and changing to ``changing_to``,
        on an abort's return when ``returning``)."""
        return cls(markings_y_m=list(road.markings_y_m), ego_lane=ego_lane, changing_to=changing_to,
                   returning=returning)

    @property
    def road(self) -> Road:
        """The road model of these markings (validated above, so it always builds)."""
        return Road(tuple(self.markings_y_m))

    @property
    def n_lanes(self) -> int:
        return len(self.markings_y_m) - 1

    def centre_y_m(self, lane: int) -> float:
        """Lateral position of a lane's centre line [m]."""
        return (self.markings_y_m[lane] + self.markings_y_m[lane + 1]) / 2.0

    def target_lane(self, action: Action) -> int | None:
        """Index of the lane ``action`` leads to from the ego lane, or None when it does not exist
        (the target-lane rule, :func:`client.road.lane_after`)."""
        return lane_after(self.ego_lane, self.n_lanes, action)


class Observation(_Strict):
    """What the ego's sensors report at one decision tick."""

    ego: EgoState
    surrounding: list[SurroundingVehicle] = Field(
        default_factory=list, max_length=8,
        description="Vehicles within the radar range, at most one per slot.")
    lanes: LaneGeometry
    time_s: Num = Field(default=0.0, ge=0.0, le=1e6, description="Simulation time [s] (informative).")
    visible_behind_m: Num | None = Field(
        default=None, ge=0.0, le=1e5,
        description="How far behind the ego's centre its sensors see [m]; null: the whole radar range. A "
                    "simulator replaying a recorded section sends the distance to the section's start (vehicles "
                    "behind it are not in the recording yet); the safety layer then assumes a vehicle may be "
                    "just out of view in the target lane, and /decide's DQN reads an adjacent lane's empty "
                    "rear slot as such a vehicle.")

    @model_validator(mode="after")
    def _unique_slots(self) -> Observation:
        slots = [v.slot for v in self.surrounding]
        if len(set(slots)) != len(slots):
            raise ValueError("surrounding: each slot may hold at most one vehicle")
        return self

    @model_validator(mode="after")
    def _ego_in_its_lane(self) -> Observation:
        m, lane, y = self.lanes.markings_y_m, self.lanes.ego_lane, self.ego.y_m
        # Off the road the lane is the nearest one (the simulator goes on after an off-road
        # collision), so the outer side of an outer lane is open.
        lo = -math.inf if lane == 0 else m[lane] - EGO_LANE_TOLERANCE_M
        hi = math.inf if lane == len(m) - 2 else m[lane + 1] + EGO_LANE_TOLERANCE_M
        if not lo <= y <= hi:
            raise ValueError(f"ego.y_m {y:g} m lies outside lane {lane} ({m[lane]:g} to {m[lane + 1]:g} m, "
                             f"+/- {EGO_LANE_TOLERANCE_M:g} m): lanes.ego_lane must be the lane of the ego's centre")
        return self

    @model_validator(mode="after")
    def _slots_coherent(self) -> Observation:
        errors = [InitErrorDetails(type=PydanticCustomError("slot_incoherent", "{reason}", {"reason": reason}),
                                   loc=("surrounding", i, name), input=getattr(v, name))
                  for i, v in enumerate(self.surrounding)
                  for name, reason in _slot_violations(v, self.ego, self.lanes)]
        if errors:  # a ValidationError keeps the location: the 422 names observation.surrounding.<i>.<field>
            raise ValidationError.from_exception_data("Observation", errors)
        return self

    def neighbour(self, slot: Slot) -> SurroundingVehicle | None:
        """The vehicle in ``slot``, or None."""
        for v in self.surrounding:
            if v.slot is slot:
                return v
        return None


_CLEAR_AHEAD = "clear ahead of the ego's box (dx >= {half:g} m, the half lengths)"
_BESIDE = "beside the ego's box (|dx| < {half:g} m, the half lengths)"
_CLEAR_BEHIND = "clear behind the ego's box (dx <= -{half:g} m, the half lengths)"
#: Per slot (see :class:`Slot`): its lane relative to the ego lane, its rule along x, and the
#: range of ``dx`` the rule allows, in units of the two vehicles' half lengths.
_SLOT_RULES: dict[Slot, tuple[int, str, float, float]] = {
    Slot.PRECEDING: (0, "ahead of the ego's centre (dx >= 0 m)", 0.0, math.inf),
    Slot.FOLLOWING: (0, "behind the ego's centre (dx < 0 m)", -math.inf, 0.0),
    Slot.LEFT_PRECEDING: (-1, _CLEAR_AHEAD, 1.0, math.inf),
    Slot.LEFT_ALONGSIDE: (-1, _BESIDE, -1.0, 1.0),
    Slot.LEFT_FOLLOWING: (-1, _CLEAR_BEHIND, -math.inf, -1.0),
    Slot.RIGHT_PRECEDING: (1, _CLEAR_AHEAD, 1.0, math.inf),
    Slot.RIGHT_ALONGSIDE: (1, _BESIDE, -1.0, 1.0),
    Slot.RIGHT_FOLLOWING: (1, _CLEAR_BEHIND, -math.inf, -1.0),
}


def _slot_violations(v: SurroundingVehicle, ego: EgoState, lanes: LaneGeometry) -> list[tuple[str, str]]:
    """(field, reason) of each rule of :class:`Slot` that ``v`` breaks."""
    out = []
    offset, rule, lo, hi = _SLOT_RULES[v.slot]
    lane, m = lanes.ego_lane + offset, lanes.markings_y_m
    if not 0 <= lane < len(m) - 1:
        side = "left" if offset < 0 else "right"
        out.append(("slot", f"a {v.slot.value} vehicle must be in the lane to the {side} of ego_lane "
                            f"{lanes.ego_lane}, and lane {lanes.ego_lane} is the {side}most lane"))
    elif not m[lane] - SLOT_LANE_TOLERANCE_M <= v.y_m <= m[lane + 1] + SLOT_LANE_TOLERANCE_M:
        out.append(("y_m", f"a {v.slot.value} vehicle's centre must lie in lane {lane} ({m[lane]:g} to "
                           f"{m[lane + 1]:g} m, +/- {SLOT_LANE_TOLERANCE_M:g} m), not at y_m {v.y_m:g} m"))
    dx, half = v.x_m - ego.x_m, (v.length_m + ego.length_m) / 2.0
    if not lo * half - SLOT_X_TOLERANCE_M <= dx <= hi * half + SLOT_X_TOLERANCE_M:
        out.append(("x_m", f"a {v.slot.value} vehicle's centre must be {rule.format(half=half)}, "
                           f"+/- {SLOT_X_TOLERANCE_M:g} m; it is at dx {dx:g} m"))
    return out


_EXAMPLE_OBSERVATION: JsonDict = {
    "ego": {"x_m": 120.0, "y_m": 25.0, "vx_mps": 30.0, "vy_mps": 0.0, "ax_mps2": 0.0,
            "ay_mps2": 0.0, "length_m": 4.6, "width_m": 1.9},
    "surrounding": [
        {"slot": "preceding", "x_m": 160.0, "y_m": 25.1, "vx_mps": 24.0, "length_m": 12.0, "width_m": 2.5},
        {"slot": "left_following", "x_m": 70.0, "y_m": 21.2, "vx_mps": 33.0},
    ],
    "lanes": {"markings_y_m": [19.2, 23.2, 27.0, 30.9], "ego_lane": 1},
    "time_s": 12.0,
}


class DecideRequest(_Strict):
    """Ask the DQN for a meta-action."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"observation": _EXAMPLE_OBSERVATION}]})
    observation: Observation


class Timing(_Strict):
    """Per-stage wall-clock timings [ms] measured inside the service."""

    total_ms: Finite
    stages_ms: dict[str, Finite] = Field(default_factory=dict)


class DecideResponse(_Strict):
    action: Action = Field(description="The greedy meta-action.")
    q_values: dict[Action, Finite] = Field(description="Q-value of every action.")
    masked: list[Action] = Field(default_factory=list,
                                 description="Actions ruled out: the target lane does not exist, or (a checkpoint "
                                             "trained with a shield) the gap rule rejects the lane change.")
    model_version: str = Field(description="Identifier of the policy checkpoint.")
    timing: Timing


class Waypoint(_Strict):
    """A planned future position of the ego [m] at time ``t_s`` after the request [s]."""

    t_s: Finite
    x_m: Finite
    y_m: Finite


class PlanSource(str, Enum):
    """Who produced a plan."""

    LLM = "llm"  # the LLM's answer, validated
    FALLBACK = "fallback"  # the deterministic planner, because the LLM failed or was late
    RETRIEVAL = "retrieval"  # the deterministic planner, selected on its own (backend "none")


class CacheStatus(str, Enum):
    HIT = "hit"
    MISS = "miss"
    BYPASS = "bypass"  # cache disabled or unreachable


class RetrievedNeighbour(_Strict):
    """A past trajectory from the knowledge base."""

    distance: Finite = Field(description="Squared L2 distance in normalised feature space.")
    maneuver: Action = Field(description="What the driver actually did over the horizon.")
    future_dx_m: list[Finite] = Field(description="Future x offsets at the plan steps [m].")
    future_dy_m: list[Finite] = Field(description="Future y offsets at the plan steps [m].")
    source: str = Field(description="recording/vehicle/frame of the window.")


class Validation(_Strict):
    passed: bool
    failed_checks: list[str] = Field(default_factory=list)


class LLMUsage(_Strict):
    model: str = Field(description="The model that answered (for the fine-tuned one: base+adapter).")
    prompt_tokens: int = 0
    completion_tokens: int = 0
    adapter: str | None = Field(default=None, description="The LoRA adapter of the model, if any.")
    prompt_style: str | None = Field(default=None, description="The prompt style it was sent.")


class PlanRequest(_Strict):
    """Ask for the next three waypoints for a meta-action."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"observation": _EXAMPLE_OBSERVATION, "action": "LLC"}, {"observation": _EXAMPLE_OBSERVATION}]})
    observation: Observation
    action: Action | None = Field(default=None, description="Meta-action to plan for; the policy's if omitted.")


class PlanResponse(_Strict):
    action: Action
    waypoints: list[Waypoint] = Field(min_length=3, max_length=3)
    reason: str
    source: PlanSource
    neighbours: list[RetrievedNeighbour]
    cache: CacheStatus
    validation: Validation = Field(description="Outcome of validating the LLM's answer "
                                               "(passed with no checks for the deterministic planner).")
    llm: LLMUsage | None = None
    timing: Timing


class SafetyCheckRequest(_Strict):
    """Ask the LLM safety layer whether the RL's proposed action may run."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"observation": _EXAMPLE_OBSERVATION, "proposed_action": "LLC"}]})
    observation: Observation
    proposed_action: Action


class SafetyCheckResponse(_Strict):
    proposed_action: Action
    llm_action: Action | None = Field(description="The LLM's own choice; null when it was not asked.")
    executed_action: Action = Field(description="proposed_action when all agree, otherwise LK.")
    agreed: bool
    gap_acceptance_ok: bool = Field(description="Deterministic gap rule of the target lane: minimum gaps and a 5 s "
                                                "prediction (the new follower's braking, TTC; the others at their "
                                                "measured acceleration; a follower assumed just out of view when "
                                                "visible_behind_m is short); headway / TTC thresholds instead with "
                                                "HIGHWAYLLM_SAFETY_PREDICTION=false.")
    fast_path: bool = Field(description="True when the LLM was not consulted (LK proposed).")
    reason: str
    source: PlanSource
    llm: LLMUsage | None = None
    timing: Timing


class ErrorBody(BaseModel):
    """Stable error body of every non-2xx answer."""

    code: str = Field(description="Machine-readable error code.")
    detail: str | list[dict[str, object]] = Field(description="What went wrong, for a person.")
