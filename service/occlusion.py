"""The stand-in for what the sensors cannot see behind: a phantom follower at the edge of the view.

A simulator at the start of a recorded section (``Observation.visible_behind_m`` shorter than the
radar's range) sees nothing behind the section's entry, where vehicles enter unseen; an empty rear
slot there is unknown space, not an empty lane.  Occlusion-aware planning's usual stand-in is a
vehicle just out of view: its front bumper at the edge of the view, at the speed that lane is seen
to flow at, the faster of the ego's and the lane's leader's (the ego's when no leader is in view).
Vehicles entering unseen come at the upstream speed, not the ego's: with the ego stopped in a queue
beside a lane that flows, a phantom at the ego's speed is a parked car.

Two consumers, one definition: the gap rule's prediction (``service.prediction``) assumes it as the
new follower of a lane change, and the DQN's encoding (``service.policy.encoding``) reads it in an
adjacent lane's empty rear slot, so the policy does not take unknown space for an empty lane.
"""

from __future__ import annotations

from client.models import Observation, Slot, SurroundingVehicle

PHANTOM_LENGTH_M = 4.5  # a car [m] (the wire model's range)


def phantom_follower(obs: Observation, slot: Slot, lead: SurroundingVehicle | None,
                     length_m: float = PHANTOM_LENGTH_M, speed_mps: float | None = None,
                     at_lane_speed: bool = True) -> SurroundingVehicle | None:
    """The phantom in rear slot ``slot`` of the lane whose leader is ``lead``; None with a full view
    behind (``visible_behind_m`` None).  ``speed_mps`` [m/s] fixes its speed; otherwise the lane's
    (above), or the ego's without ``at_lane_speed``."""
    if obs.visible_behind_m is None:
        return None
    ego = obs.ego
    speed = speed_mps
    if speed is None:
        speed = max(ego.vx_mps, lead.vx_mps) if lead is not None and at_lane_speed else ego.vx_mps
    edge_m = ego.x_m - obs.visible_behind_m
    return SurroundingVehicle(slot=slot, x_m=edge_m - length_m / 2.0, y_m=ego.y_m, vx_mps=speed, length_m=length_m)
