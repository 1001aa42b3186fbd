"""The ego's sensors: the paper's radar, packaged as the wire :class:`client.models.Observation`.

Neighbour slots follow highD's neighbour ids so that features computed from an
Observation mean what they mean on recorded data:

* ``preceding`` / ``following``: the nearest vehicle whose centre is in the ego lane,
  with its centre ahead of (``dx >= 0``) / behind the ego's centre;
* ``left_*`` / ``right_*``: vehicles whose centre is in the lane left (``ego_lane - 1``,
  smaller y) / right of the ego lane: ``alongside`` when the boxes overlap
  longitudinally (the nearest centre), otherwise ``preceding`` (ahead) or
  ``following`` (behind), the nearest of each;
* only vehicles within :data:`client.models.RADAR_RANGE_M` (centre to centre along x);
* one departure from highD: a vehicle astride a marking of the ego lane (its centre within
  :data:`client.models.SLOT_LANE_TOLERANCE_M` of it, on the ego lane's side) whose box overlaps
  the ego's along x is reported ``alongside`` in the lane beyond that marking, not as the ego
  lane's leader or follower: it is beside the ego, in the lane a change that way heads to (a
  truck queued on the marking), and the nearest car behind or ahead would otherwise hide it.

Lanes come from the road model (:class:`client.road.Road`; the ego lane from the ego's centre; an ego off
the road is reported in the nearest lane).  Positions are absolute, road frame.
"""

from __future__ import annotations

import math

import numpy as np

from client.models import (
    RADAR_RANGE_M,
    SLOT_LANE_TOLERANCE_M,
    EgoState,
    LaneGeometry,
    Observation,
    Slot,
    SurroundingVehicle,
)
from client.road import Road
from sim.vehicle import VehicleState
from sim.world import Traffic

_SIDE_SLOTS = ((-1, Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING),
               (+1, Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE, Slot.RIGHT_FOLLOWING))


def neighbour_indices(ego: VehicleState, traffic: Traffic, road: Road, ego_lane: int,
                      radar_range_m: float = RADAR_RANGE_M) -> dict[Slot, int]:
    """Index into ``traffic`` of the vehicle in each occupied slot (highD semantics and the one
    departure for vehicles astride a marking, see above)."""
    out: dict[Slot, int] = {}
    if len(traffic) == 0:
        return out
    dx = traffic.x_m - ego.x_m
    in_range = np.abs(dx) <= radar_range_m
    half = (traffic.length_m + ego.length_m) / 2.0
    lane = traffic.lane
    overlap = np.abs(dx) < half
    m = road.markings_y_m
    for offset, marking in ((-1, ego_lane), (+1, ego_lane + 1)):  # the marking on each side of the ego lane
        if 0 <= ego_lane + offset < road.n_lanes:
            astride = overlap & (lane == ego_lane) & (np.abs(traffic.y_m - m[marking]) < SLOT_LANE_TOLERANCE_M)
            if astride.any():
                lane = np.where(astride, ego_lane + offset, lane)

    def pick(mask: np.ndarray, key: np.ndarray, slot: Slot) -> None:
        if mask.any():
            cand = np.flatnonzero(mask)
            out[slot] = int(cand[np.argmin(key[cand])])

    same = in_range & (lane == ego_lane)
    pick(same & (dx >= 0), dx, Slot.PRECEDING)
    pick(same & (dx < 0), -dx, Slot.FOLLOWING)
    for offset, pre, along, fol in _SIDE_SLOTS:
        # lane >= 0: from lane 0, "the lane to the left" (-1) is the code of vehicles off the road
        side = in_range & (lane >= 0) & (lane == ego_lane + offset)
        if not side.any():
            continue
        pick(side & overlap, np.abs(dx), along)
        pick(side & ~overlap & (dx > 0), dx, pre)
        pick(side & ~overlap & (dx < 0), -dx, fol)
    return out


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _measured(v: float, lo: float, hi: float) -> float | None:
    """``v`` clipped into [lo, hi]; None for NaN (a source that does not measure it)."""
    return None if math.isnan(v) else _clip(v, lo, hi)


def observe(ego: VehicleState, traffic: Traffic, road: Road, time_s: float = 0.0,
            radar_range_m: float = RADAR_RANGE_M, changing_to: int | None = None,
            visible_behind_m: float | None = None, returning: bool = False) -> Observation:
    """The Observation the service receives: ego state, up to 8 neighbours, lane geometry
    (``changing_to``: the target lane of a lane change under way, ``returning``: whether that
    change is an abort's return; ``visible_behind_m``: how far back the traffic is known when
    that is less than the radar range [m], else None).

    Values are clipped into the wire model's physical ranges (e.g. a replayed vehicle
    recorded at -0.01 m/s is reported at 0 m/s).
    """
    ego_lane = road.nearest_lane(ego.y_m)
    slots = neighbour_indices(ego, traffic, road, ego_lane, radar_range_m)
    surrounding = [
        SurroundingVehicle(
            slot=slot, x_m=float(traffic.x_m[i]), y_m=float(traffic.y_m[i]),
            vx_mps=_clip(float(traffic.vx_mps[i]), 0.0, 80.0),
            vy_mps=_clip(float(traffic.vy_mps[i]), -10.0, 10.0),
            ax_mps2=_measured(float(traffic.ax_mps2[i]), -15.0, 15.0),
            length_m=_clip(float(traffic.length_m[i]), 0.51, 30.0),
            width_m=_clip(float(traffic.width_m[i]), 0.51, 4.0))
        for slot, i in slots.items()]
    state = EgoState(
        x_m=float(ego.x_m), y_m=float(ego.y_m), vx_mps=_clip(ego.vx_mps, 0.0, 80.0),
        vy_mps=_clip(ego.vy_mps, -10.0, 10.0), ax_mps2=_clip(ego.ax_mps2, -15.0, 15.0),
        ay_mps2=_clip(ego.ay_mps2, -15.0, 15.0), length_m=_clip(ego.length_m, 0.51, 30.0),
        width_m=_clip(ego.width_m, 0.51, 4.0))
    return Observation(ego=state, surrounding=surrounding,
                       lanes=LaneGeometry.of(road, ego_lane, changing_to, returning and changing_to is not None),
                       time_s=max(0.0, float(time_s)),
                       visible_behind_m=None if visible_behind_m is None else max(0.0, float(visible_behind_m)))


def leader_index(ego: VehicleState, traffic: Traffic, lanes: tuple[int, ...]) -> tuple[int, float]:
    """The vehicle the ego follows and the bumper-to-bumper gap [m]; (-1, inf) when none.

    A candidate has its centre ahead of the ego's and either its centre in one of
    ``lanes`` (the ego lane and, during a lane change, the target lane) or a box that
    overlaps the ego's laterally (a vehicle cutting in, or straddling a marking).
    """
    if len(traffic) == 0:
        return -1, float("inf")
    dx = traffic.x_m - ego.x_m
    lane = traffic.lane
    in_lanes = lane == lanes[0]
    for extra in lanes[1:]:
        in_lanes |= lane == extra
    lateral = np.abs(traffic.y_m - ego.y_m) < (traffic.width_m + ego.width_m) / 2.0
    gap = np.where((dx > 0) & (in_lanes | lateral), dx - (traffic.length_m + ego.length_m) / 2.0, np.inf)
    i = int(np.argmin(gap))
    g = float(gap[i])
    return (i, g) if g != float("inf") else (-1, g)
