"""What prompts, validation, the fallback and the safety check read off an observation (gaps, lanes)."""

from __future__ import annotations

from dataclasses import dataclass

from client.models import RADAR_RANGE_M, Action, EgoState, Observation, Slot, SurroundingVehicle


def target_lane(obs: Observation, action: Action) -> int | None:
    """Index of the lane ``action`` leads to, or None when that lane does not exist."""
    lane = obs.lanes.ego_lane + {Action.LLC: -1, Action.RLC: 1, Action.LK: 0}[action]
    return lane if 0 <= lane < obs.lanes.n_lanes else None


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
