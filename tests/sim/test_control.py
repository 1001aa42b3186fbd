"""Controllers and dynamics on their own: IDM, PID, waypoint tracker, point mass."""

from __future__ import annotations

import math

import pytest

from client.idm import IDMParams, desired_gap_m, idm_acceleration, imposed_acceleration
from client.models import Waypoint
from sim.control.pid import PID, PIDGains
from sim.control.waypoints import WaypointTracker, validate_waypoints
from sim.vehicle import VehicleLimits, VehicleState, step

DT = 1 / 25


def test_idm_parameters_are_the_papers() -> None:
    p = IDMParams()
    assert (p.s0_m, p.a_max_mps2, p.b_max_mps2, p.b_safe_mps2, p.delta) == (10.0, 3.0, 5.0, 4.0, 4.0)
    assert p.v0_mps * 3.6 == pytest.approx(130.0)


def test_idm_free_road_equilibrium_and_limits() -> None:
    p = IDMParams()
    assert idm_acceleration(0.0, None, None, p) == pytest.approx(3.0)
    assert idm_acceleration(p.v0_mps, None, None, p) == pytest.approx(0.0, abs=1e-12)
    # Following at the desired gap of an equal-speed leader: a = a_max * (1 - (v/v0)^4 - 1) < 0
    v = 25.0
    a = idm_acceleration(v, desired_gap_m(v, v, p), v, p)
    assert a == pytest.approx(-3.0 * (v / p.v0_mps) ** 4)
    assert desired_gap_m(v, v, p) == pytest.approx(10.0 + 25.0 * 1.5)
    # Closing fast on a short gap saturates at b_max, never beyond.
    assert idm_acceleration(30.0, 5.0, 0.0, p) == -5.0
    assert idm_acceleration(30.0, -1.0, 0.0, p) == -5.0


def test_the_braking_a_lane_change_imposes_does_not_count_a_fast_followers_free_road_term() -> None:
    """A follower at 160 km/h, 180 m behind a car at 120 km/h that moves in: the paper's IDM (v0 = 130 km/h)
    brakes it at its limit whatever the gap; the braking the lane change imposes is mild."""
    p = IDMParams()
    assert idm_acceleration(44.0, 180.0, 33.3, p) == -5.0
    assert -2.5 < imposed_acceleration(44.0, 180.0, 33.3, p) < -1.5
    assert imposed_acceleration(44.0, 10.0, 33.3, p) == -5.0  # close behind: it must brake hard
    # Below v0 it is IDM itself.
    assert imposed_acceleration(30.0, 40.0, 28.0, p) == idm_acceleration(30.0, 40.0, 28.0, p)


def test_idm_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="s0_m"):
        IDMParams(s0_m=-1.0)


def _lane_change(dy: float, gains: PIDGains = PIDGains(), seconds: float = 12.0) -> tuple[list[float], list[float]]:
    pid, ego = PID(gains), VehicleState(0.0, 0.0, 30.0, 0.0)
    ys, ays = [], []
    for _ in range(int(seconds / DT)):
        ay = pid.update(dy - ego.y_m, -ego.vy_mps, DT)
        step(ego, 0.0, ay, DT)
        ys.append(ego.y_m)
        ays.append(ego.ay_mps2)
    return ys, ays


@pytest.mark.parametrize("lane_width_m", [3.5, 3.75, 4.1, -3.75])
def test_pid_settles_on_new_lane_within_stated_time_without_oscillation(lane_width_m: float) -> None:
    ys, ays = _lane_change(lane_width_m)
    err = [y - lane_width_m for y in ys]
    settle = next(i for i in range(len(err)) if all(abs(e) < 0.1 for e in err[i:])) * DT
    assert 3.0 < settle <= 5.0, f"settling time {settle:.2f} s"  # stated: ~4.6 s
    overshoot = max(math.copysign(1, lane_width_m) * e for e in err)
    assert overshoot < 0.1 * abs(lane_width_m)  # bounded (< 10 % of the lane width)
    assert overshoot < 0.03
    sign_changes = sum(1 for a, b in zip(err, err[1:]) if a * b < 0)
    assert sign_changes <= 1, "oscillates"
    assert max(abs(a) for a in ays) <= PIDGains().output_limit_mps2 + 1e-9
    assert abs(err[-1]) < 0.01


def test_pid_anti_windup_keeps_integral_bounded() -> None:
    pid = PID(PIDGains(ki=1.0))
    for _ in range(1000):  # a huge constant error while saturated
        pid.update(10.0, 0.0, DT)
    assert pid.integral_ms == 0.0  # outside the integration zone nothing accumulates
    for _ in range(10000):
        pid.update(0.4, 0.0, DT)
    assert abs(pid.integral_ms) <= PIDGains().integral_limit_ms


def test_point_mass_follows_the_papers_euler_equations_and_limits() -> None:
    s = VehicleState(x_m=0.0, y_m=10.0, vx_mps=20.0, vy_mps=0.5)
    step(s, 1.0, 0.2, 0.1)
    assert (s.x_m, s.y_m) == pytest.approx((2.0, 10.05))  # positions move with the old velocities
    assert (s.vx_mps, s.vy_mps) == pytest.approx((20.1, 0.52))
    step(s, -50.0, 50.0, 0.1)  # clipped to the physical limits
    lim = VehicleLimits()
    assert s.ax_mps2 == lim.ax_min_mps2 and s.ay_mps2 == lim.ay_max_mps2
    slow = VehicleState(0.0, 0.0, 0.1, 0.0)
    step(slow, -9.0, 0.0, 0.1)
    assert slow.vx_mps == 0.0 and slow.ax_mps2 == pytest.approx(-1.0)  # stops, never reverses


def test_waypoint_tracker_reference_and_validation() -> None:
    wps = [Waypoint(t_s=1.0, x_m=30.0, y_m=1.0), Waypoint(t_s=2.0, x_m=60.0, y_m=2.0),
           Waypoint(t_s=3.0, x_m=90.0, y_m=3.0)]
    tr = WaypointTracker(wps, 0.0, 0.0)
    assert tr.reference(0.5) == pytest.approx((15.0, 0.5, 30.0, 1.0))
    assert tr.reference(4.0) == pytest.approx((120.0, 3.0, 30.0, 0.0))
    ego = VehicleState(0.0, 0.0, 25.0, 0.0)
    for k in range(int(3.0 / DT)):
        ax, ay = tr.command(k * DT, ego.x_m, ego.y_m, ego.vx_mps, ego.vy_mps, DT)
        step(ego, ax, ay, DT)
    assert ego.x_m == pytest.approx(90.0, abs=3.0)
    assert ego.y_m == pytest.approx(3.0, abs=0.5)
    with pytest.raises(ValueError, match=r"waypoints\[1\]\.t_s"):
        validate_waypoints([Waypoint(t_s=1.0, x_m=0.0, y_m=0.0), Waypoint(t_s=1.0, x_m=1.0, y_m=0.0)])
    with pytest.raises(ValueError, match="at least one"):
        validate_waypoints([])
