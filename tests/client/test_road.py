"""The road model: lanes of a carriageway and the target-lane rule (client.road)."""

from __future__ import annotations

import pytest

from client.models import Action, LaneGeometry
from client.road import Road, lane_after

ROAD = Road((19.2, 23.2, 27.0, 30.9))  # 3 lanes


def test_lanes_centres_and_widths() -> None:
    assert ROAD.n_lanes == 3
    assert ROAD.centres_y_m == pytest.approx((21.2, 25.1, 28.95))
    assert ROAD.centre_y_m(1) == pytest.approx(25.1)
    assert ROAD.width_m(2) == pytest.approx(3.9)


@pytest.mark.parametrize(("y", "lane", "nearest"), [
    (19.0, -1, 0), (19.2, 0, 0), (23.19, 0, 0), (23.2, 1, 1), (30.8, 2, 2), (30.9, -1, 2), (40.0, -1, 2)])
def test_lane_of_a_position(y: float, lane: int, nearest: int) -> None:
    assert ROAD.lane_of(y) == lane  # a marking belongs to the lane right of it; off the road is -1
    assert ROAD.nearest_lane(y) == nearest


def test_the_target_lane_rule() -> None:
    assert [ROAD.lane_after(0, a) for a in (Action.LLC, Action.RLC, Action.LK)] == [None, 1, 0]
    assert [ROAD.lane_after(2, a) for a in (Action.LLC, Action.RLC, Action.LK)] == [1, None, 2]
    assert lane_after(0, 1, Action.RLC) is None and lane_after(0, 1, Action.LK) == 0


@pytest.mark.parametrize("markings", [(), (1.0,), (4.0, 1.0), (1.0, 1.0), (1.0, float("nan"))])
def test_a_road_needs_ascending_finite_markings(markings: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="strictly ascending"):
        Road(markings)


def test_the_wire_form_round_trips() -> None:
    lanes = LaneGeometry.of(ROAD, 1)
    assert lanes.road == ROAD and lanes.n_lanes == ROAD.n_lanes
    assert lanes.target_lane(Action.LLC) == ROAD.lane_after(1, Action.LLC) == 0
    assert lanes.centre_y_m(2) == pytest.approx(ROAD.centre_y_m(2))
