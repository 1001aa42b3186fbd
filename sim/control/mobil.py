"""MOBIL lane-change model (Kesting, Treiber, Helbing 2007, "General lane-changing model MOBIL").

For a change of the ego ``c`` into a target lane, with ``o`` the old follower (behind
the ego now), ``n`` the new follower (behind the ego in the target lane) and ``a~``
accelerations after the change (IDM everywhere):

* safety criterion (Kesting Eq. 2):  ``a~_n >= -b_safe``, and neither the new
  leader nor the new follower overlaps the ego;
* incentive criterion (Eq. 3, with the keep-right asymmetry of Sec. 3.2 reduced to
  a bias):  ``a~_c - a_c + p * [(a~_n - a_n) + (a~_o - a_o)] > delta_a_th + bias``
  where ``bias = +a_bias`` for a change to the left (towards the fast lane: it must
  pay more) and ``-a_bias`` for a change to the right (European keep-right rule).

Parameters (Kesting's values): politeness p = 0.3 (0 = selfish, 1 = altruistic;
0.2-0.5 fit observed drivers), switching threshold delta_a_th = 0.1 m/s2,
b_safe = 4 m/s2 (also the paper's "safe deceleration"), bias a_bias = 0.3 m/s2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from client.idm import IDMParams, idm_acceleration, imposed_acceleration


@dataclass(frozen=True)
class MOBILParams:
    politeness: float = 0.3  # p [-]
    delta_a_th_mps2: float = 0.1  # switching threshold [m/s2]
    b_safe_mps2: float = 4.0  # maximum safe deceleration imposed on the new follower [m/s2]
    a_bias_mps2: float = 0.3  # keep-right bias [m/s2]

    def __post_init__(self) -> None:
        if not 0.0 <= self.politeness <= 1.0:
            raise ValueError(f"MOBILParams.politeness must be in [0, 1], got {self.politeness!r}")
        if self.b_safe_mps2 <= 0:
            raise ValueError(f"MOBILParams.b_safe_mps2 must be positive, got {self.b_safe_mps2!r}")


class Car(NamedTuple):
    """A vehicle on one lane, for MOBIL: box centre x [m], speed [m/s], length [m]."""

    x_m: float
    vx_mps: float
    length_m: float


def gap_m(follower: Car, leader: Car) -> float:
    """Bumper-to-bumper gap [m] from ``follower`` to ``leader``."""
    return leader.x_m - follower.x_m - (leader.length_m + follower.length_m) / 2.0


def acc(follower: Car | None, leader: Car | None, idm: IDMParams) -> float:
    """IDM acceleration of ``follower`` behind ``leader`` (free road when None); 0 without follower."""
    if follower is None:
        return 0.0
    if leader is None:
        return idm_acceleration(follower.vx_mps, None, None, idm)
    return idm_acceleration(follower.vx_mps, gap_m(follower, leader), leader.vx_mps, idm)


def evaluate_change(ego: Car, leader: Car | None, follower: Car | None, new_leader: Car | None,
                    new_follower: Car | None, to_left: bool, idm: IDMParams = IDMParams(),
                    p: MOBILParams = MOBILParams()) -> tuple[bool, float]:
    """MOBIL for one target lane: (safe, incentive margin [m/s2]); change when safe and margin > 0."""
    if (new_leader is not None and gap_m(ego, new_leader) <= 0.0) or \
            (new_follower is not None and gap_m(new_follower, ego) <= 0.0):
        return False, float("-inf")
    # The safety criterion bounds the braking the change imposes (client.idm.imposed_acceleration);
    # the incentive below compares IDM accelerations, where the free-road term cancels out.
    if new_follower is not None and \
            imposed_acceleration(new_follower.vx_mps, gap_m(new_follower, ego), ego.vx_mps, idm) < -p.b_safe_mps2:
        return False, float("-inf")
    a_n_new = acc(new_follower, ego, idm)
    a_c, a_c_new = acc(ego, leader, idm), acc(ego, new_leader, idm)
    a_n = acc(new_follower, new_leader, idm)
    a_o, a_o_new = acc(follower, ego, idm), acc(follower, leader, idm)
    gain = a_c_new - a_c + p.politeness * ((a_n_new - a_n) + (a_o_new - a_o))
    bias = p.a_bias_mps2 if to_left else -p.a_bias_mps2
    return True, gain - (p.delta_a_th_mps2 + bias)
