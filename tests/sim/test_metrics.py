"""Per-episode metrics and their aggregation."""

from __future__ import annotations

import json
import math

import pytest

from sim.collisions import Collision, CollisionKind
from sim.metrics import EpisodeMetrics, Stat, aggregate


def _m(speed: float, collisions: tuple[Collision, ...] = (), ttc: float = math.inf,
       termination: str = "end_of_road") -> EpisodeMetrics:
    return EpisodeMetrics(recording_id=5, ego_id=1, termination=termination, duration_s=10.0, distance_m=300.0,
                          mean_speed_kmh=speed, collisions=collisions, lane_changes=1, min_ttc_s=ttc,
                          min_thw_s=1.5, peak_abs_ay_mps2=1.2, peak_abs_ax_mps2=2.0, peak_jerk_mps3=3.0,
                          decisions=10, invalid_actions=0, ticks=250)


def test_aggregate_mean_std_and_counts() -> None:
    hit = (Collision(CollisionKind.REAR_ENDED, 7, 3.0), Collision(CollisionKind.OFF_ROAD, None, 4.0))
    a = aggregate([_m(100.0), _m(120.0, hit, ttc=2.0, termination="collision"), _m(110.0, ttc=4.0)])
    s = a.stats["mean_speed_kmh"]
    assert (s.mean, s.std, s.n, s.median) == pytest.approx((110.0, 10.0, 3, 110.0))
    assert a.stats["n_collisions"].mean == pytest.approx(2 / 3)
    assert a.collisions_by_kind[CollisionKind.REAR_ENDED].mean == pytest.approx(1 / 3)
    assert a.collisions_by_kind[CollisionKind.EGO_REAR_END].mean == 0.0
    assert a.stats["min_ttc_s"].n == 2 and a.stats["min_ttc_s"].mean == pytest.approx(3.0)  # inf left out
    assert a.episodes_with_collision == 1 and a.collision_rate == pytest.approx(1 / 3)
    assert a.terminations == {"end_of_road": 2, "collision": 1}


def test_as_dict_is_json_and_counts_kinds() -> None:
    d = _m(100.0, (Collision(CollisionKind.SIDE_SWIPE, 3, 1.0, 0.5),)).as_dict()
    text = json.dumps(d, allow_nan=False)  # inf became None
    assert d["min_ttc_s"] is None and d["collisions_by_kind"]["side_swipe"] == 1
    assert json.loads(text)["collisions"][0]["kind"] == "side_swipe"


def test_stat_edge_cases() -> None:
    assert Stat.of([]).n == 0 and str(Stat.of([])) == "n/a"
    assert Stat.of([2.0]).std == 0.0
    with pytest.raises(ValueError, match="at least one"):
        aggregate([])
