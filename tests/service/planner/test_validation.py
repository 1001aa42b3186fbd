"""Each named check fails on the trajectory it is meant to catch, and only there."""

from __future__ import annotations

import math

import pytest

from client.models import Action, Slot
from service.planner.config import PlannerConfig
from service.planner.validation import CHECKS, implied_accels, validate_waypoints
from tests.service.llm.helpers import car, obs

CFG = PlannerConfig()


def lk(o):  # a clean lane-keeping trajectory at constant speed
    return [o.ego.x_m + o.ego.vx_mps * k for k in (1, 2, 3)], [o.ego.y_m] * 3


def test_clean_lane_keeping_passes():
    o = obs()
    assert validate_waypoints(o, Action.LK, *lk(o), CFG) == []


def test_implied_accels_constant_acceleration():
    # x = v0 t + a t^2 / 2 with a = 2: every implied acceleration is 2.
    acc = implied_accels(0.0, 10.0, [10 + 1, 20 + 4, 30 + 9], 1.0)
    assert acc == pytest.approx([2.0, 2.0, 2.0])


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_fails_finite_only(bad):
    o = obs()
    xs, ys = lk(o)
    xs[1] = bad
    assert validate_waypoints(o, Action.LK, xs, ys, CFG) == ["finite"]


def test_standing_still_fails_progress():
    o = obs()
    failed = validate_waypoints(o, Action.LK, [o.ego.x_m] * 3, [o.ego.y_m] * 3, CFG)
    assert "forward_progress" in failed and "longitudinal_accel" in failed


def test_too_fast_fails_progress_and_accel():
    o = obs(vx=20.0)
    xs = [o.ego.x_m + 40 * k for k in (1, 2, 3)]
    failed = validate_waypoints(o, Action.LK, xs, [o.ego.y_m] * 3, CFG)
    assert failed[:2] == ["forward_progress", "longitudinal_accel"]


def test_lateral_jump_fails_lateral_accel():
    o = obs()
    xs, _ = lk(o)
    ys = [o.ego.y_m - 3.9] * 3  # the whole lane change in the first second
    assert "lateral_accel" in validate_waypoints(o, Action.LLC, xs, ys, CFG)


def test_off_road_fails_inside_road():
    o = obs(lane=0)
    xs, _ = lk(o)
    ys = [o.ego.y_m - 0.5, o.ego.y_m - 1.2, o.ego.y_m - 2.0]
    failed = validate_waypoints(o, Action.LLC, xs, ys, CFG)
    assert "inside_road" in failed and "maneuver" in failed  # no left lane from lane 0 either


@pytest.mark.parametrize("action, sign, ok", [
    (Action.LLC, -1, True), (Action.LLC, +1, False), (Action.RLC, +1, True), (Action.RLC, -1, False),
    (Action.LK, -1, False),
])
def test_maneuver_direction(action, sign, ok):
    o = obs()
    xs, _ = lk(o)
    ys = [o.ego.y_m + sign * d for d in (0.4, 1.8, 3.2)]
    assert ("maneuver" not in validate_waypoints(o, action, xs, ys, CFG)) is ok


def test_overshooting_target_lane_fails_maneuver():
    o = obs(lane=2)  # y 28.95; the left lane spans 23.2..27.0
    xs, _ = lk(o)
    ys = [o.ego.y_m - d for d in (1.0, 3.5, 6.5)]  # ends at 22.45, past the target lane's left marking
    assert validate_waypoints(o, Action.LLC, xs, ys, CFG) == ["maneuver"]


def test_overlap_with_constant_velocity_leader():
    # A slow leader 20 m ahead: the ego at 30 m/s reaches it within the horizon.
    o = obs(surrounding=[car(Slot.PRECEDING, 20.0, 25.1, 20.0)])
    assert validate_waypoints(o, Action.LK, *lk(o), CFG) == ["no_overlap"]


def test_checks_are_reported_in_declared_order():
    o = obs(vx=20.0, surrounding=[car(Slot.PRECEDING, 10.0, 25.1, 5.0)])
    xs = [o.ego.x_m + 40 * k for k in (1, 2, 3)]
    failed = validate_waypoints(o, Action.LK, xs, [o.ego.y_m] * 3, CFG)
    assert failed == sorted(failed, key=CHECKS.index)


def test_wrong_length_is_a_programming_error():
    with pytest.raises(ValueError, match="3 x and 3 y"):
        validate_waypoints(obs(), Action.LK, [1.0, 2.0], [1.0, 2.0], CFG)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="plan_step_s"):
        PlannerConfig(plan_step_s=0.0)
    with pytest.raises(ValueError, match="max_accel_mps2"):
        PlannerConfig(max_accel_mps2=math.nan)
