"""What prompts, validation, the fallback and the safety check read off an observation (gaps, lanes)."""

from __future__ import annotations

from dataclasses import dataclass

from client.models import RADAR_RANGE_M, Action, EgoState, Observation, Slot, SurroundingVehicle
from service.ports import Neighbour

#: The slots of the target lane of a lane change: (leader, alongside, follower).
TARGET_LANE_SLOTS: dict[Action, tuple[Slot, Slot, Slot]] = {
    Action.LLC: (Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING),
    Action.RLC: (Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE, Slot.RIGHT_FOLLOWING),
}


def target_lane(obs: Observation, action: Action) -> int | None:
    """Index of the lane ``action`` leads to, or None when that lane does not exist."""
    return obs.lanes.target_lane(action)


def bumper_gap_m(ego: EgoState, other: SurroundingVehicle) -> float:
    """Longitudinal bumper-to-bumper gap [m]: positive when ``other`` is clear ahead or behind."""
    return abs(other.x_m - ego.x_m) - (other.length_m + ego.length_m) / 2.0


@dataclass(frozen=True)
class SightDistances:
    """The paper's S_surrounding: gaps in the ego lane, capped at the radar range."""

    front_m: float  # bumper gap to the preceding vehicle [m]; RADAR_RANGE_M when none
    back_m: float  # bumper gap to the following vehicle [m]; RADAR_RANGE_M when none
    preceding_vx_mps: float  # preceding vehicle's x velocity [m/s]; 0 when none (as highD)


def sight_distances(obs: Observation) -> SightDistances:
    def gap(slot: Slot) -> float:
        v = obs.neighbour(slot)
        return RADAR_RANGE_M if v is None else min(RADAR_RANGE_M, max(0.0, bumper_gap_m(obs.ego, v)))

    lead = obs.neighbour(Slot.PRECEDING)
    return SightDistances(front_m=gap(Slot.PRECEDING), back_m=gap(Slot.FOLLOWING),
                          preceding_vx_mps=0.0 if lead is None else lead.vx_mps)


def speed_aligned_dx_m(ego: EgoState, nb: Neighbour, plan_step_s: float) -> tuple[float, ...]:
    """A neighbour's future x offsets [m] aligned to the ego's speed.

    ``vx_ego * t_k + (dx_k - vx_nb * t_k)``: the ego's constant-speed progress plus the
    human's deviation from its own constant speed (its acceleration profile).  The
    neighbour's speed is its stored state ``vx_mps``, else its first-step mean speed.
    """
    v_nb = float(nb.state.get("vx_mps", 0.0)) or (nb.future_dx_m[0] / plan_step_s if nb.future_dx_m else 0.0)
    ts = (k * plan_step_s for k in range(1, len(nb.future_dx_m) + 1))
    return tuple(ego.vx_mps * t + (dx - v_nb * t) for t, dx in zip(ts, nb.future_dx_m))
