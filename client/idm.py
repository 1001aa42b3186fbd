"""The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000) with the paper's parameters.

The paper's equation (its Eq. IDM_a)::

    a = a_max * [1 - (v / v_desired)^delta - (s*(v, dv) / s)^2]
    s*(v, dv) = s0 + max(0, v*T + v*dv / (2*sqrt(a_max*b)))       (Treiber's desired gap)

with ``dv = v - v_lead`` (positive when closing in) and ``s`` the bumper-to-bumper gap.

Parameters (paper, Table "IDM Parameters"): s0 = 10 m, v_desired = 130 km/h,
a_max = 3 m/s2, b_max = 5 m/s2, b_safe = 4 m/s2.  How they map onto IDM:

* ``b_safe`` (4 m/s2) is IDM's comfortable deceleration ``b`` inside ``s*``;
* ``b_max`` (5 m/s2) is the hard limit: the output is clipped to [-b_max, a_max];
* ``delta = 4``: the exponent the paper's equation writes (and Treiber's default);
* ``T = 1.5 s``: the paper gives no time headway.  1.5 s is Treiber's highway value
  and close to the median time headway of car-following drivers in highD, so IDM
  followers keep gaps like the recorded humans they drive among.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class IDMParams:
    """IDM parameters (paper's Table; ``delta`` and ``time_headway_s`` as argued above)."""

    s0_m: float = 10.0  # minimum distance (jam gap) [m]
    v0_mps: float = 130.0 / 3.6  # desired velocity [m/s]
    a_max_mps2: float = 3.0  # maximum acceleration [m/s2]
    b_max_mps2: float = 5.0  # maximum deceleration, hard limit of the output [m/s2]
    b_safe_mps2: float = 4.0  # safe (comfortable) deceleration b of s* [m/s2]
    delta: float = 4.0  # acceleration exponent [-]
    time_headway_s: float = 1.5  # desired time headway T [s]

    def __post_init__(self) -> None:
        for name in ("s0_m", "v0_mps", "a_max_mps2", "b_max_mps2", "b_safe_mps2", "delta", "time_headway_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"IDMParams.{name} must be a positive finite number, got {value!r}")


def desired_gap_m(v_mps: float, v_lead_mps: float, p: IDMParams) -> float:
    """Treiber's desired dynamic gap s*(v, dv) [m]."""
    dv = v_mps - v_lead_mps
    return p.s0_m + max(0.0, v_mps * p.time_headway_s + v_mps * dv / (2.0 * math.sqrt(p.a_max_mps2 * p.b_safe_mps2)))


def idm_acceleration(v_mps: float, gap_m: float | None, v_lead_mps: float | None, p: IDMParams) -> float:
    """IDM acceleration [m/s2] of a vehicle at speed ``v_mps`` behind a leader.

    ``gap_m`` is the bumper-to-bumper gap [m] and ``v_lead_mps`` the leader's speed;
    ``None`` for both means a free road.  A gap <= 0 (overlap) gives full braking.
    The result is clipped to [-b_max, a_max].
    """
    free = 1.0 - math.pow(max(v_mps, 0.0) / p.v0_mps, p.delta)  # math.pow: a float (mypy strict)
    if gap_m is None or v_lead_mps is None:
        a = p.a_max_mps2 * free
    elif gap_m <= 0.0:
        return -p.b_max_mps2
    else:
        a = p.a_max_mps2 * (free - (desired_gap_m(v_mps, v_lead_mps, p) / gap_m) ** 2)
    return min(p.a_max_mps2, max(-p.b_max_mps2, a))


def imposed_acceleration(v_mps: float, gap_m: float, v_lead_mps: float, p: IDMParams) -> float:
    """IDM acceleration [m/s2] of a follower behind a vehicle that moves in ahead of it (the ego's lane
    change, the quantity MOBIL's safety criterion bounds by b_safe), with the follower's desired speed
    at least the speed it drives: a vehicle seen faster than ``v0_mps`` wants at least that speed, so its
    free-road term is not braking that the lane change imposes.  (With the paper's v0 = 130 km/h, a car
    at 160 km/h "brakes" at 3.6 m/s2 on an empty road, and a lane change anywhere in its radar range
    would count as forcing it to brake beyond b_safe.)  A gap <= 0 gives full braking."""
    q = p if v_mps <= p.v0_mps else replace(p, v0_mps=v_mps)
    return idm_acceleration(v_mps, gap_m, v_lead_mps, q)
