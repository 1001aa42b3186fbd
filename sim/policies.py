"""In-process baseline policies: a policy is a callable ``Observation -> Action``.

* :class:`IDMKeepLane`: never changes lanes (IDM does the rest inside the episode).
* :class:`MobilPolicy`: IDM + MOBIL lane changes (``sim.control.mobil``), computed from
  the Observation alone (the radar's neighbour slots), so it runs against the same
  information the service gets.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from client.models import Action, Observation, Slot, SurroundingVehicle
from sim.control.idm import IDMParams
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
    going (LK).  A lane with a vehicle alongside is never a target.
    """

    mobil: MOBILParams = field(default_factory=MOBILParams)
    idm: IDMParams = field(default_factory=IDMParams)
    settled_m: float = 0.4  # [m]
    settled_vy_mps: float = 0.3  # [m/s]
    name: str = "mobil"

    def __call__(self, obs: Observation) -> Action:
        e, lanes = obs.ego, obs.lanes
        if abs(e.y_m - lanes.centre_y_m(lanes.ego_lane)) > self.settled_m or abs(e.vy_mps) > self.settled_vy_mps:
            return Action.LK
        ego = Car(e.x_m, e.vx_mps, e.length_m)
        leader, follower = _car(obs.neighbour(Slot.PRECEDING)), _car(obs.neighbour(Slot.FOLLOWING))
        best, best_margin = Action.LK, 0.0
        options = ((Action.LLC, lanes.ego_lane - 1, Slot.LEFT_PRECEDING, Slot.LEFT_ALONGSIDE, Slot.LEFT_FOLLOWING),
                   (Action.RLC, lanes.ego_lane + 1, Slot.RIGHT_PRECEDING, Slot.RIGHT_ALONGSIDE,
                    Slot.RIGHT_FOLLOWING))
        for action, lane, pre, along, fol in options:
            if not 0 <= lane < lanes.n_lanes or obs.neighbour(along) is not None:
                continue
            safe, margin = evaluate_change(ego, leader, follower, _car(obs.neighbour(pre)),
                                           _car(obs.neighbour(fol)), action is Action.LLC, self.idm, self.mobil)
            if safe and margin > best_margin:
                best, best_margin = action, margin
        return best
