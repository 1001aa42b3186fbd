"""Per-episode metrics and their aggregation."""

from __future__ import annotations

import json
import math
import statistics

import pytest

from sim.collisions import Collision, CollisionKind
from sim.metrics import EpisodeMetrics, MetricsAccumulator, Rate, Stat, aggregate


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


def test_only_a_replayed_car_running_into_the_ego_is_not_the_egos_fault() -> None:
    assert [k for k in CollisionKind if not k.at_fault] == [CollisionKind.REAR_ENDED, CollisionKind.CUT_IN]


def test_rates_sum_events_over_the_distance_and_time_driven() -> None:
    hit = (Collision(CollisionKind.SIDE_SWIPE, 7, 3.0), Collision(CollisionKind.REAR_ENDED, 8, 4.0))
    cut = (Collision(CollisionKind.CUT_IN, 9, 5.0),)
    a = aggregate([_m(100.0), _m(120.0, hit, termination="collision"), _m(110.0, cut)])
    assert a.distance_km == pytest.approx(0.9) and a.hours == pytest.approx(30.0 / 3600)
    fault = a.per_100km["at_fault_collisions"]
    assert fault.events == 1 and fault.value == pytest.approx(1 / 0.009)
    assert a.per_hour["rear_ended_by_replay"].value == pytest.approx(1 / (30.0 / 3600))
    assert a.per_100km["cut_in_by_replay"].events == 1
    assert a.stats["at_fault_collisions"].mean == pytest.approx(1 / 3)


@pytest.mark.parametrize("events,low,high", [(0, 0.0, 3.689), (1, 0.0253, 5.572), (10, 4.795, 18.39)])
def test_poisson_interval_is_garwoods_exact_one(events: int, low: float, high: float) -> None:
    """Reference values of the exact 95 % interval of a Poisson count (Garwood, 1936)."""
    lo, hi = Rate(events, 2.0, "100 km").ci()
    assert (lo * 2.0, hi * 2.0) == pytest.approx((low, high), rel=1e-3, abs=1e-4)


def test_near_misses_and_hard_brakes_count_onsets_not_ticks() -> None:
    acc = MetricsAccumulator()
    ttcs = [5.0, 1.2, 1.0, 1.4, 3.0, 1.1, math.inf]  # two near misses: ticks 1-3 and tick 5
    axs = [0.0, -3.5, -4.0, -1.0, -3.2, 0.0, 0.0]  # two hard brakes
    for ttc, ax in zip(ttcs, axs):
        acc.tick(20.0, ax, 0.0, ttc, 2.0, None)
    assert (acc.near_misses, acc.hard_brakes) == (2, 2)
    assert acc.min_ttc_s == 1.0 and acc.peak_ax == 4.0 and acc.sum_vx == pytest.approx(140.0)
    copy = acc.copy()
    copy.tick(20.0, -5.0, 0.0, 0.5, 2.0, None)
    assert (acc.near_misses, acc.hard_brakes, copy.near_misses, copy.hard_brakes) == (2, 2, 3, 3)


@pytest.mark.parametrize("k1,e1,k2,e2", [(2, 1.0, 1, 1.0), (3, 0.5, 7, 0.8), (1, 0.4, 4, 0.4), (0, 0.5, 3, 0.6)])
def test_rate_ratio_interval_is_the_exact_conditional_one(k1: int, e1: float, k2: int, e2: float) -> None:
    """Given both counts, k1 is binomial: scipy's Clopper-Pearson interval of p, as odds times E2/E1."""
    from scipy.stats import binomtest

    ratio, lo, hi = Rate(k1, e1, "100 km").ratio_to(Rate(k2, e2, "100 km"))
    ci = binomtest(k1, k1 + k2).proportion_ci(confidence_level=0.95, method="exact")
    odds = [p / (1 - p) * e2 / e1 for p in (ci.low, ci.high)]
    assert ratio == pytest.approx((k1 / e1) / (k2 / e2))
    assert (lo, hi) == pytest.approx(odds, rel=1e-6, abs=1e-12)
    assert lo <= ratio <= hi


def test_rate_ratio_without_events() -> None:
    assert all(math.isnan(v) for v in Rate(0, 1.0, "100 km").ratio_to(Rate(0, 2.0, "100 km")))
    ratio, lo, hi = Rate(2, 1.0, "100 km").ratio_to(Rate(0, 1.0, "100 km"))
    assert ratio == math.inf and hi == math.inf and 0 < lo < 1


def test_paired_difference() -> None:
    from sim.metrics import PairedDifference

    d = PairedDifference.of([10.0, 12.0, 11.0, 9.0], [10.0, 11.0, 10.0, 10.0])
    assert d.mean == pytest.approx(0.25) and d.n == 4 and d.differ == 3
    half = 1.96 * statistics.stdev([0.0, 1.0, 1.0, -1.0]) / 2.0
    assert d.ci95 == pytest.approx((0.25 - half, 0.25 + half))
    with pytest.raises(ValueError, match="as many values"):
        PairedDifference.of([1.0], [1.0, 2.0])
