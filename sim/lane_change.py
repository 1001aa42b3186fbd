"""The ego's lane-change state machine and its lateral control (PID to the target lane's centre).

Meta-action semantics (also mid-lane-change):

* ``LK`` keeps the current *target* lane: a lane change in progress continues.
* ``LLC`` / ``RLC`` while not changing lanes: the target becomes the adjacent lane if it
  exists (the target-lane rule, :meth:`client.road.Road.lane_after`); otherwise the action
  is invalid and runs as LK.
* The same direction during a lane change: nothing new (the change continues; not invalid,
  not a new start).
* The opposite direction during a lane change: abort, the target returns to the lane the
  change started from; until the ego is back within ``done_m`` of that lane's centre the
  lateral PID runs with the firmer ``abort_gains`` (a safety manoeuvre, not a comfortable one).
* During an abort's return the direction back is the change under way: it continues it; the
  other direction heads for the aborted lane again (a new start).  Without that, a lane change
  in the direction back would start from the origin lane onwards while the ego is still in the
  aborted one: two lanes in one movement, the second one never checked.
* A lane change, an abort's return included, is in progress from its start until the ego's
  centre is within ``done_m`` of the target lane's centre.
* ``lane_changes`` counts how often the lane of the ego's centre changed (highD's
  definition), so an abort after crossing a marking counts twice.

Lane keeping keeps clear (:func:`keep_clear_ref`): while no change is under way the lateral
reference is the lane's centre moved, within the lane, away from a vehicle alongside whose box
reaches towards the ego (a truck astride a marking), as a driver moves over in the lane.
Without it the PID steers a driver who sat off-centre to keep away from such a truck back to
the centre, into the truck.
"""

from __future__ import annotations

import bisect
import copy
from dataclasses import dataclass

from client.models import ACTION_ORDER, Action
from client.road import Road
from sim.control.pid import PID, PIDGains


@dataclass(frozen=True)
class Command:
    """What one meta-action did to the state machine."""

    invalid: bool = False  # a lane change towards a lane that does not exist (run as LK)
    started: bool = False  # a new lane change began
    aborted: bool = False  # the opposite action during a lane change: back to the origin lane


class LaneChange:
    """Lane state of the ego on ``road``: its lane, the lane a change started from and the target.

    ``y_m`` is the ego's lateral position at the start [m]; the ego starts in the nearest lane,
    not changing lanes.
    """

    def __init__(self, road: Road, y_m: float, gains: PIDGains, abort_gains: PIDGains, done_m: float) -> None:
        self.road = road
        self._markings, self._centres = road.markings_y_m, road.centres_y_m
        self.lane = road.nearest_lane(y_m)  # lane of the ego's centre
        self.target_lane = self.lane
        self.origin_lane = self.lane  # where the current change started (= target when none)
        self.aborted_lane: int | None = None  # during an abort's return: the lane it aborted
        self.lane_changes = 0
        self.gains, self.abort_gains, self.done_m = gains, abort_gains, done_m
        self.pid = PID(gains)
        self.pid.reset(output=0.0)

    def copy(self) -> LaneChange:
        """An independent copy (counterfactual rollouts); the road and gains are shared (immutable)."""
        other = copy.copy(self)
        other.pid = copy.copy(self.pid)
        return other

    @property
    def in_progress(self) -> bool:
        return self.target_lane != self.origin_lane or self.aborted_lane is not None

    def valid_actions(self) -> tuple[Action, ...]:
        """LK always; LLC / RLC when the lane they lead to exists (during a lane change one
        continues it and the other aborts it: both valid)."""
        if self.in_progress:
            return (Action.LLC, Action.RLC, Action.LK)
        return tuple(a for a in ACTION_ORDER if self.road.lane_after(self.origin_lane, a) is not None)

    def command(self, action: Action) -> Command:
        """Apply one meta-action to the target lane."""
        if action is Action.LK:
            return Command()
        d = -1 if action is Action.LLC else 1
        if self.aborted_lane is not None:  # an abort's return
            if (self.origin_lane - self.aborted_lane) * d > 0:
                return Command()  # the direction back: the return continues
            self.aborted_lane = None  # towards the aborted lane again: a new change from the origin
            self.pid.gains = self.gains
        elif self.in_progress:
            if (self.target_lane - self.origin_lane) * d > 0:
                return Command()  # same direction: the change continues
            self.aborted_lane = self.target_lane
            self.target_lane = self.origin_lane  # opposite: abort
            self.pid.integral_ms = 0.0
            self.pid.gains = self.abort_gains  # until the ego is back on the lane centre
            return Command(aborted=True)
        new = self.road.lane_after(self.origin_lane, action)
        if new is None:
            return Command(invalid=True)
        self.target_lane = new
        self.pid.integral_ms = 0.0  # the old lane's integral means nothing for the new one
        return Command(started=True)

    # lateral() and observe() run every tick (25 Hz per episode, the simulator's hot path): plain
    # attribute and tuple lookups, no property calls.

    def lateral(self, y_m: float, vy_mps: float, dt_s: float, ref_m: float | None = None) -> float:
        """Lateral acceleration command [m/s²] towards ``ref_m`` [m], by default the target lane's centre."""
        return self.pid.update((self._centres[self.target_lane] if ref_m is None else ref_m) - y_m, -vy_mps, dt_s)

    def observe(self, y_m: float) -> None:
        """Update the lanes after a dynamics step that left the ego's centre at ``y_m`` [m]."""
        m = self._markings
        lane = bisect.bisect_right(m, y_m) - 1  # Road.lane_of, inlined
        if 0 <= lane < len(m) - 1 and lane != self.lane:
            self.lane_changes += 1
            self.lane = lane
        target = self.target_lane
        near_target = abs(y_m - self._centres[target]) < self.done_m
        if target != self.origin_lane and near_target:
            self.origin_lane = target
        elif near_target and self.aborted_lane is not None:
            self.aborted_lane = None  # an abort is over
            self.pid.gains = self.gains


def keep_clear_ref(centre_m: float, lane_lo_m: float, lane_hi_m: float, min_m: float, max_m: float) -> float:
    """Lane keeping's lateral reference [m]: ``centre_m`` moved into ``[min_m, max_m]`` (the ego
    centre's positions that keep the clearance from the vehicles alongside, below and above it
    in y), never outside ``[lane_lo_m, lane_hi_m]`` (the ego centre's positions that keep its
    box within its lane).  Squeezed from both sides (``min_m > max_m``) it takes the middle."""
    ref = (min_m + max_m) / 2.0 if min_m > max_m else min(max(centre_m, min_m), max_m)
    return min(max(ref, lane_lo_m), lane_hi_m)
