"""Collision detection between the ego's box and the replayed boxes and road edges.

Boxes are axis-aligned in the road frame (x along the road; heading angles on a
highway are below 5°).  Replayed vehicles do not react, so the kind of a collision
says who ran into whom:

* ``ego_rear_end``: the ego's front hits the rear of a vehicle ahead (ego at fault);
* ``rear_ended``: a replayed vehicle behind runs into the ego's rear (a replay
  artefact as much as a fault: the recorded driver never saw the ego);
* ``side_swipe``: the boxes meet side to side and the ego moved sideways into the other
  (typically a lane change into an occupied gap; ego at fault);
* ``cut_in``: the boxes meet side to side while the ego kept its lateral position and a
  replayed vehicle moved sideways into it (its recorded lane change into the ego's lane; as
  with ``rear_ended``, the recorded driver never saw the ego);
* ``off_road``: the ego's box crosses the outer lane markings of its carriageway.

Classification at the first tick of contact: both overlaps (penetration depths) are
divided by the relative speed on that axis, which says how long ago each overlap
began; the one that began last is the face that touched.  A side contact is the ego's unless
the ego was not moving towards the other (lateral speed towards it at most
``LANE_KEEP_VY_MPS``) and the other was: a lane change of the ego, into a vehicle that changes
lanes too, stays the ego's fault.  A contact is reported once at its onset; it can be reported
again only after the boxes have separated.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from sim.vehicle import VehicleState
from sim.world import Traffic

#: Lateral speed towards the other vehicle [m/s] up to which the ego counts as keeping its lateral
#: position at a side contact.  The ego's lane change moves sideways at about 1-2 m/s for most of
#: its duration (3.5 m in ~3 s); lane keeping after it settles well under this.
LANE_KEEP_VY_MPS = 0.3


class CollisionKind(str, Enum):
    EGO_REAR_END = "ego_rear_end"  # ego hits the vehicle ahead
    REAR_ENDED = "rear_ended"  # a replayed vehicle hits the ego from behind
    SIDE_SWIPE = "side_swipe"  # side-to-side contact the ego moved into
    CUT_IN = "cut_in"  # side-to-side contact a replayed vehicle moved into, the ego keeping its lane
    OFF_ROAD = "off_road"  # the ego leaves the carriageway

    @property
    def by_replay(self) -> bool:
        """Whether a replayed vehicle, which cannot react to the ego, ran into it: from behind
        (``rear_ended``) or from the side (``cut_in``)."""
        return self in (CollisionKind.REAR_ENDED, CollisionKind.CUT_IN)

    @property
    def at_fault(self) -> bool:
        """Whether the ego is to blame: every kind but those ``by_replay``.  A side contact during
        the ego's own lane change is the ego's even when the other moved too (the conservative
        choice for a policy's claim)."""
        return not self.by_replay


@dataclass(frozen=True)
class Collision:
    kind: CollisionKind
    other_id: int | None  # replayed vehicle id; None for off_road
    time_s: float  # episode time of the onset [s]
    relative_speed_mps: float = 0.0  # |closing speed| on the contact axis at onset [m/s]


def overlaps(ego: VehicleState, traffic: Traffic) -> np.ndarray:
    """Indices of replayed boxes that overlap the ego's box (touching is not overlapping)."""
    if len(traffic) == 0:
        return np.empty(0, dtype=np.int64)
    hit = (np.abs(traffic.x_m - ego.x_m) < (traffic.length_m + ego.length_m) / 2.0) & \
          (np.abs(traffic.y_m - ego.y_m) < (traffic.width_m + ego.width_m) / 2.0)
    return np.flatnonzero(hit)


def classify(ego: VehicleState, traffic: Traffic, i: int) -> tuple[CollisionKind, float]:
    """Kind of the contact between the ego and ``traffic[i]`` and its closing speed [m/s]."""
    dx = float(traffic.x_m[i]) - ego.x_m
    dy = float(traffic.y_m[i]) - ego.y_m
    px = (float(traffic.length_m[i]) + ego.length_m) / 2.0 - abs(dx)  # longitudinal penetration [m]
    py = (float(traffic.width_m[i]) + ego.width_m) / 2.0 - abs(dy)  # lateral penetration [m]
    dvx = abs(float(traffic.vx_mps[i]) - ego.vx_mps)
    dvy = abs(float(traffic.vy_mps[i]) - ego.vy_mps)
    # Seconds since each overlap began (inf when that axis is not closing).
    age_x = px / dvx if dvx > 1e-6 else float("inf")
    age_y = py / dvy if dvy > 1e-6 else float("inf")
    if age_x == age_y == float("inf"):  # no relative motion: the shallower overlap is the contact face
        age_x, age_y = px, py
    if age_x <= age_y:
        return (CollisionKind.EGO_REAR_END if dx > 0 else CollisionKind.REAR_ENDED), dvx
    side = 1.0 if dy >= 0 else -1.0  # where the other is, across the road
    ego_towards = ego.vy_mps * side  # [m/s], > 0: the ego moves towards the other
    other_towards = -float(traffic.vy_mps[i]) * side  # [m/s], > 0: the other moves towards the ego
    if ego_towards <= LANE_KEEP_VY_MPS and other_towards > ego_towards:
        return CollisionKind.CUT_IN, dvy
    return CollisionKind.SIDE_SWIPE, dvy


def is_off_road(ego: VehicleState, road_min_y_m: float, road_max_y_m: float) -> bool:
    """True when the ego's box crosses an outer marking of the carriageway."""
    half = ego.width_m / 2.0
    return ego.y_m - half < road_min_y_m or ego.y_m + half > road_max_y_m


class CollisionDetector:
    """Reports each contact once at its onset (box overlap or leaving the road)."""

    def __init__(self, road_min_y_m: float, road_max_y_m: float) -> None:
        self.road_min_y_m = road_min_y_m
        self.road_max_y_m = road_max_y_m
        self._touching: set[int] = set()
        self._off_road = False

    def copy(self) -> CollisionDetector:
        """An independent detector in the same state (contacts under way stay known)."""
        other = CollisionDetector(self.road_min_y_m, self.road_max_y_m)
        other._touching = set(self._touching)
        other._off_road = self._off_road
        return other

    def check(self, ego: VehicleState, traffic: Traffic, time_s: float,
              overlapping: np.ndarray | None = None) -> list[Collision]:
        """New collisions at this tick (empty list most of the time); ``overlapping`` are the
        indices of :func:`overlaps` when the caller has computed them already."""
        found: list[Collision] = []
        idx = overlaps(ego, traffic) if overlapping is None else overlapping
        if len(idx) or self._touching:
            now = {int(traffic.ids[i]) for i in idx}
            for i in idx:
                vid = int(traffic.ids[i])
                if vid not in self._touching:
                    kind, speed = classify(ego, traffic, int(i))
                    found.append(Collision(kind, vid, time_s, speed))
            self._touching = now
        off = is_off_road(ego, self.road_min_y_m, self.road_max_y_m)
        if off and not self._off_road:
            found.append(Collision(CollisionKind.OFF_ROAD, None, time_s, abs(ego.vy_mps)))
        self._off_road = off
        return found
