"""The lane-change state machine on its own (sim.lane_change): no episode, no traffic."""

from __future__ import annotations

import pytest

from client.models import Action
from client.road import Road
from sim.control.pid import PIDGains
from sim.lane_change import Command, LaneChange

ROAD = Road((0.0, 4.0, 8.0, 12.0))  # 3 lanes, centres 2, 6, 10
GAINS, ABORT = PIDGains(), PIDGains(output_limit_mps2=3.0, rate_limit_mps3=10.0)


def _machine(y_m: float = 6.0) -> LaneChange:
    return LaneChange(ROAD, y_m, GAINS, ABORT, done_m=0.3)


def test_starts_in_the_nearest_lane_not_changing() -> None:
    assert _machine(6.1).lane == 1 and _machine(-1.0).lane == 0 and _machine(13.0).lane == 2
    m = _machine()
    assert not m.in_progress and m.target_lane == m.origin_lane == 1 and m.lane_changes == 0


def test_invalid_where_no_lane_exists() -> None:
    m = _machine(2.0)
    assert m.valid_actions() == (Action.RLC, Action.LK)
    assert m.command(Action.LLC) == Command(invalid=True) and m.target_lane == 0


def test_a_lane_change_starts_continues_and_ends_near_the_target_centre() -> None:
    m = _machine()
    assert m.command(Action.RLC) == Command(started=True) and m.target_lane == 2 and m.in_progress
    assert m.valid_actions() == (Action.LLC, Action.RLC, Action.LK)  # continue or abort
    assert m.command(Action.RLC) == Command() and m.command(Action.LK) == Command()  # it continues
    m.observe(8.5)  # crossed the marking: the lane of the centre changed
    assert m.lane == 2 and m.lane_changes == 1 and m.in_progress
    m.observe(9.8)  # within done_m of the centre (10 m)
    assert not m.in_progress and m.origin_lane == 2


def test_an_abort_returns_with_firmer_limits_until_back_on_the_centre() -> None:
    m = _machine()
    m.command(Action.LLC)
    m.observe(3.9)  # over the marking into lane 0
    assert m.command(Action.RLC) == Command(aborted=True)
    assert m.target_lane == 1 and m.in_progress and m.pid.gains is ABORT  # the return is under way
    m.observe(4.5)  # back in lane 1: counted again (highD's definition)
    assert m.lane_changes == 2 and m.pid.gains is ABORT and m.in_progress
    m.observe(5.8)
    assert m.pid.gains is GAINS and not m.in_progress


def test_the_direction_back_during_an_abort_continues_it_and_starts_nothing_beyond() -> None:
    m = _machine()
    m.command(Action.LLC)
    m.observe(3.9)  # in lane 0, heading left
    m.command(Action.RLC)  # abort: back to lane 1
    # Before the fix this started a change from lane 1 to lane 2 while the ego was still in lane 0:
    # two lanes in one movement.
    assert m.command(Action.RLC) == Command() and m.target_lane == 1 and m.pid.gains is ABORT
    assert m.valid_actions() == (Action.LLC, Action.RLC, Action.LK)
    # The other direction heads for the aborted lane again: a new change from the origin.
    assert m.command(Action.LLC) == Command(started=True) and m.target_lane == 0 and m.pid.gains is GAINS
    m.observe(2.1)
    assert not m.in_progress and m.origin_lane == 0


def test_the_lateral_command_steers_to_the_target_centre() -> None:
    m = _machine()
    assert m.lateral(6.0, 0.0, 0.04) == pytest.approx(0.0)
    m.command(Action.RLC)
    assert m.lateral(6.0, 0.0, 0.04) > 0.0  # the target (10 m) lies right, y grows to the right
    m2 = _machine()
    m2.command(Action.LLC)
    assert m2.lateral(6.0, 0.0, 0.04) < 0.0


def test_a_copy_is_independent() -> None:
    m = _machine()
    c = m.copy()
    c.command(Action.RLC)
    c.lateral(6.0, 0.0, 0.04)
    assert not m.in_progress and c.in_progress and c.pid is not m.pid


def test_keep_clear_ref_moves_over_within_the_lane() -> None:
    from sim.lane_change import keep_clear_ref

    inf = float("inf")
    assert keep_clear_ref(6.0, 5.0, 7.0, -inf, inf) == 6.0  # nothing alongside: the centre
    assert keep_clear_ref(6.0, 5.0, 7.0, -inf, 5.6) == 5.6  # a box above in y: moves down to clear it
    assert keep_clear_ref(6.0, 5.0, 7.0, 6.3, inf) == 6.3  # a box below: moves up
    assert keep_clear_ref(6.0, 5.0, 7.0, -inf, 3.0) == 5.0  # never out of its lane
    assert keep_clear_ref(6.0, 5.0, 7.0, 6.4, 6.0) == pytest.approx(6.2)  # squeezed: the middle
    assert keep_clear_ref(6.0, 5.0, 7.0, 4.0, 8.0) == 6.0  # loose bounds change nothing
