"""The deterministic planner passes validation in normal traffic and follows its inputs."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import Action, Slot
from service.planner.config import PlannerConfig
from service.planner.fallback import fallback_plan, min_jerk_offsets, neighbour_weights, project_to_limits
from service.planner.validation import implied_accels, validate_waypoints
from tests.service.llm.helpers import MARKINGS, car, neighbour, obs

CFG = PlannerConfig()


@pytest.mark.parametrize("action", list(Action))
@pytest.mark.parametrize("with_neighbours", [False, True])
def test_fallback_passes_validation_in_free_traffic(action, with_neighbours):
    o = obs(lane=1)
    nbs = [neighbour(action, vx=27.0, dy={Action.LLC: -3.0, Action.RLC: 3.0, Action.LK: 0.1}[action],
                     distance=d) for d in (0.1, 0.2, 0.4)] if with_neighbours else []
    plan = fallback_plan(o, action, nbs, CFG)
    assert plan.action is action
    assert validate_waypoints(o, action, plan.xs_m, plan.ys_m, CFG) == []


def test_fallback_passes_validation_with_traffic_around():
    o = obs(lane=1, surrounding=[car(Slot.PRECEDING, 60.0, 25.1, 28.0), car(Slot.FOLLOWING, -30.0, 25.1, 30.0),
                                 car(Slot.LEFT_PRECEDING, 80.0, 21.2, 33.0)])
    for action in (Action.LLC, Action.LK):
        plan = fallback_plan(o, action, [neighbour(action, dy=-3.0 if action is Action.LLC else 0.0)], CFG)
        assert validate_waypoints(o, action, plan.xs_m, plan.ys_m, CFG) == []


def test_x_progress_scaled_to_ego_speed():
    # The neighbour drove 20 m/s; the ego drives 30 m/s: the plan progresses at ~30 m/s.
    o = obs(vx=30.0)
    plan = fallback_plan(o, Action.LK, [neighbour(Action.LK, vx=20.0)], CFG)
    assert [x - o.ego.x_m for x in plan.xs_m] == pytest.approx([30.0, 60.0, 90.0])


def test_lane_change_heads_to_target_lane_centre_monotonically():
    o = obs(lane=1)
    plan = fallback_plan(o, Action.RLC, [], CFG)
    ys = [o.ego.y_m, *plan.ys_m]
    assert all(b >= a for a, b in zip(ys, ys[1:]))
    target = (MARKINGS[2] + MARKINGS[3]) / 2
    assert o.ego.y_m < plan.ys_m[-1] <= target
    assert plan.ys_m[-1] - o.ego.y_m > 0.7 * (target - o.ego.y_m)  # most of the way after 3 of 4 s


def test_impossible_lane_change_becomes_lane_keeping():
    o = obs(lane=0)
    plan = fallback_plan(o, Action.LLC, [], CFG)
    assert plan.action is Action.LK and "does not exist" in plan.reason
    assert validate_waypoints(o, Action.LK, plan.xs_m, plan.ys_m, CFG) == []


def test_slows_behind_slow_leader():
    o = obs(vx=30.0, surrounding=[car(Slot.PRECEDING, 40.0, 25.1, 20.0)])
    plan = fallback_plan(o, Action.LK, [neighbour(Action.LK, vx=30.0)], CFG)
    assert "slowed" in plan.reason
    assert validate_waypoints(o, Action.LK, plan.xs_m, plan.ys_m, CFG) == []
    free = fallback_plan(obs(vx=30.0), Action.LK, [neighbour(Action.LK, vx=30.0)], CFG)
    assert plan.xs_m[-1] < free.xs_m[-1] - 5.0


def test_weights_favour_close_neighbours():
    w = neighbour_weights([neighbour(Action.LK, distance=0.1), neighbour(Action.LK, distance=1.0)])
    assert w.sum() == pytest.approx(1.0) and w[0] > 5 * w[1]


def test_min_jerk_reaches_target_with_zero_end_speed():
    ts = np.array([0.0, 2.0, 4.0, 5.0])
    y = min_jerk_offsets(3.8, 0.0, 4.0, ts)
    assert y == pytest.approx([0.0, 1.9, 3.8, 3.8])


def test_projection_respects_limits():
    xs = project_to_limits(0.0, 30.0, np.array([50.0, 100.0, 150.0]), 1.0, -8.0, 3.0, 0.0)
    assert max(implied_accels(0.0, 30.0, list(xs), 1.0)) <= 3.0 + 1e-9
