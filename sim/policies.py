"""In-process baseline policies: a policy is a callable ``Observation -> Action``.

* :class:`IDMKeepLane`: never changes lanes (IDM does the rest inside the episode).
* :class:`MobilPolicy`: IDM + MOBIL lane changes (``sim.control.mobil``), computed from
  the Observation alone (the radar's neighbour slots), so it runs against the same
  information the service gets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from client.idm import IDMParams
from client.models import Action, Observation, Slot, SurroundingVehicle
from sim.control.mobil import Car, MOBILParams, evaluate_change


class Policy(Protocol):
    def __call__(self, obs: Observation) -> Action: ...


@dataclass(frozen=True)
class IDMKeepLane:
    """Lane keeping only: the IDM + PID ego of the episode, no lane changes."""

    name: str = "idm"

    def __call__(self, obs: Observation) -> Action:
        return Action.LK


def _car(v: SurroundingVehicle | None) -> Car | None:
    return None if v is None else Car(v.x_m, v.vx_mps, v.length_m)


@dataclass(frozen=True)
class MobilPolicy:
    """IDM + MOBIL (Kesting 2007); parameters documented in ``sim.control.mobil``.

    While the ego is still changing lanes (more than ``settled_m`` off its lane's
    centre, or moving sideways faster than ``settled_vy_mps``) it keeps the manoeuvre
    going (LK), unless the change has not crossed the marking yet and the target lane
    has become unsafe (a vehicle alongside, or MOBIL's safety criterion fails): then it
    aborts with the opposite action (``sim.episode`` semantics).  Kesting's MOBIL decides
    only once per change; the abort matters in replay, where recorded vehicles appear
    at the section entrance next to an ego that started there.  A lane with a vehicle
    alongside is never a target.
    """

    mobil: MOBILParams = field(default_factory=MOBILParams)
    idm: IDMParams = field(default_factory=IDMParams)
    settled_m: float = 0.4  # [m]
    settled_vy_mps: float = 0.3  # [m/s]
    name: str = "mobil"

    def __call__(self, obs: Observation) -> Action:
        e, lanes = obs.ego, obs.lanes
        ego = Car(e.x_m, e.vx_mps, e.length_m)
        leader, follower = _car(obs.neighbour(Slot.PRECEDING)), _car(obs.neighbour(Slot.FOLLOWING))
        offset = e.y_m - lanes.centre_y_m(lanes.ego_lane)
        if abs(offset) > self.settled_m or abs(e.vy_mps) > self.settled_vy_mps:
            return self._while_changing(obs, ego, leader, follower, offset)
        best, best_margin = Action.LK, 0.0
        for action, lane, pre, along, fol in self._options(lanes.ego_lane):
            if not 0 <= lane < lanes.n_lanes or obs.neighbour(along) is not None:
                continue
            safe, margin = evaluate_change(ego, leader, follower, _car(obs.neighbour(pre)),
                                           _car(obs.neighbour(fol)), action is Action.LLC, self.idm, self.mobil)
            if safe and margin > best_margin:
                best, best_margin = action, margin
        return best

    @staticmethod
    def _options(ego_lane: int) -> tuple[tuple[Action, int, Slot, Slot, Slot], ...]:
        return ((Action.LLC, ego_lane - 1, Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING),
                (Action.RLC, ego_lane + 1, Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE, Slot.RIGHT_FOLLOWING))

    def _while_changing(self, obs: Observation, ego: Car, leader: Car | None, follower: Car | None,
                        offset_m: float) -> Action:
        """LK to let a change finish, or the opposite action to abort one into a lane gone unsafe."""
        vy = obs.ego.vy_mps
        # An abort only makes sense for a change this policy started: after the first
        # decision, moving fast away from the centre of the lane the ego is still in (not
        # yet across the marking).  A recorded ego that starts mid-manoeuvre is brought
        # back to its lane centre by the episode's PID; it needs no abort.
        if obs.time_s <= 0.0 or abs(vy) <= self.settled_vy_mps or vy * offset_m <= 0.0:
            return Action.LK
        direction = 1 if vy > 0 else -1
        action, lane, pre, along, fol = self._options(obs.lanes.ego_lane)[0 if direction < 0 else 1]
        if not 0 <= lane < obs.lanes.n_lanes:
            return Action.LK
        unsafe = obs.neighbour(along) is not None or not evaluate_change(
            ego, leader, follower, _car(obs.neighbour(pre)), _car(obs.neighbour(fol)), direction < 0,
            self.idm, self.mobil)[0]
        if unsafe:
            return action.opposite
        return Action.LK
