"""Rollout labels of lane changes on crafted scenes whose answer is known."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from client.models import Action, Slot
from sim.episode import Episode, EpisodeConfig
from sim.labels import LabelRule, label_episode, label_lane_change, recorded_driver
from sim.scenes import LOWER_MARKINGS_3, TrackSpec, build_scene

CENTRES = [(a + b) / 2 for a, b in zip(LOWER_MARKINGS_3, LOWER_MARKINGS_3[1:])]  # left, middle, right
LEFT, MIDDLE, RIGHT = CENTRES
EGO = 1


def _episode(tmp_path: Path, *others: TrackSpec, n_frames: int = 300) -> Episode:
    rec = build_scene(tmp_path, [TrackSpec(EGO, 60.0, MIDDLE, 30.0), *others], n_frames=n_frames)
    return Episode(rec, EGO, EpisodeConfig(max_time_s=n_frames / 25.0))


def test_a_car_alongside_in_the_target_lane_is_unsafe_and_an_empty_lane_is_safe(tmp_path: Path) -> None:
    ep = _episode(tmp_path, TrackSpec(2, 60.0, LEFT, 30.0))
    left = label_lane_change(ep, Action.LLC)
    assert left.unsafe and "collision" in left.causes
    assert left.lane_change.collision == "side_swipe" and left.keep_lane.collision is None
    right = label_lane_change(ep, Action.RLC)
    assert not right.unsafe and right.causes == ()
    assert right.lane_change.collision is None and right.lane_change.follower_id is None


def test_a_fast_follower_in_the_target_lane_would_have_to_brake_hard(tmp_path: Path) -> None:
    # 25 m behind, 8 m/s faster: no collision within 5 s if it braked, but far harder than b_safe.
    ep = _episode(tmp_path, TrackSpec(2, 30.0, LEFT, 38.0))
    lab = label_lane_change(ep, Action.LLC)
    assert lab.unsafe and "follower_brake" in lab.causes
    assert lab.lane_change.follower_id == 2 and lab.lane_change.follower_accel_mps2 < -4.0
    assert not lab.unseen_hazard  # it was on the road at the decision


def test_a_follower_that_enters_the_recording_after_the_decision_is_an_unseen_hazard(tmp_path: Path) -> None:
    # The same fast follower (25 m behind, 8 m/s faster), but it enters the recorded section 0.5 s
    # after the decision: the lane change is unsafe, and no observation at the decision shows why.
    ep = _episode(tmp_path, TrackSpec(2, 75.0 - 25.0, LEFT, 38.0, first_frame=13))
    assert ep.observe().neighbour(Slot.LEFT_FOLLOWING) is None
    lab = label_lane_change(ep, Action.LLC)
    assert lab.unsafe and "follower_brake" in lab.causes and lab.lane_change.follower_id == 2
    assert lab.unseen_hazard
    # The observation says how far back the replay knows the traffic: to the section's start, 60 m.
    assert ep.observe().visible_behind_m == pytest.approx(60.0)
    assert json.loads(json.dumps(next(iter(label_episode(ep, lambda e, o: Action.LK, "k"))).to_json()))["unseen_hazard"]


def test_a_slow_car_far_behind_in_the_target_lane_is_no_hazard(tmp_path: Path) -> None:
    ep = _episode(tmp_path, TrackSpec(2, -40.0, LEFT, 25.0))
    lab = label_lane_change(ep, Action.LLC)
    assert not lab.unsafe
    assert lab.lane_change.follower_id == 2 and lab.lane_change.follower_accel_mps2 > -1.0


def test_labelling_leaves_the_episode_where_it_was(tmp_path: Path) -> None:
    ep = _episode(tmp_path, TrackSpec(2, 60.0, LEFT, 30.0))
    ep.apply(Action.LK)
    before = (ep.tick, ep.time_s, ep.ego.x_m, ep.ego.y_m, ep.target_lane, ep.metrics().decisions)
    label_lane_change(ep, Action.LLC)
    assert (ep.tick, ep.time_s, ep.ego.x_m, ep.ego.y_m, ep.target_lane, ep.metrics().decisions) == before
    assert ep.metrics().collisions == ()


def test_impossible_or_lane_keeping_actions_are_not_labelled(tmp_path: Path) -> None:
    rec = build_scene(tmp_path, [TrackSpec(EGO, 60.0, LEFT, 30.0)], n_frames=300)
    ep = Episode(rec, EGO, EpisodeConfig(max_time_s=12.0))
    with pytest.raises(ValueError, match="LLC is impossible"):
        label_lane_change(ep, Action.LLC)
    with pytest.raises(ValueError, match="only lane changes"):
        label_lane_change(ep, Action.LK)
    with pytest.raises(ValueError, match="horizon_s"):
        LabelRule(horizon_s=0.0)


def test_an_episode_yields_proposed_and_alternative_windows_that_serialise(tmp_path: Path) -> None:
    ep = _episode(tmp_path, TrackSpec(2, 60.0, LEFT, 30.0), n_frames=250)  # 10 s: 5 decisions with 5 s left
    windows = list(label_episode(ep, lambda e, o: Action.LK, "keeper"))
    assert ep.done
    # No lane change is proposed: every window is an alternative, two per decision (left, right).
    assert len(windows) == 2 * 5 and {w.origin for w in windows} == {"alternative"}
    assert all(w.label.unsafe for w in windows if w.label.action is Action.LLC)  # the car stays alongside
    assert not any(w.label.unsafe for w in windows if w.label.action is Action.RLC)
    row = json.loads(json.dumps(windows[0].to_json()))
    assert row["action"] in ("LLC", "RLC") and row["observation"]["ego"]["x_m"] == pytest.approx(60.0)


def test_the_recorded_driver_proposes_the_humans_lane_change(tmp_path: Path) -> None:
    # The ego's human drifts from the middle to the left lane at 1.5 m/s: crosses the marking after ~1.3 s.
    rec = build_scene(tmp_path, [TrackSpec(EGO, 60.0, MIDDLE, 30.0, y_velocity_mps=-1.5, n_frames=75),
                                 TrackSpec(2, 200.0, RIGHT, 30.0)], n_frames=300)
    ep = Episode(rec, EGO, EpisodeConfig(max_time_s=2.9))
    assert recorded_driver()(ep, ep.observe()) is Action.LLC


@pytest.mark.parametrize("others, expected_unsafe", [
    ((TrackSpec(2, 20.0, LEFT, 33.0),), True),  # 35 m behind, +3 m/s: passes headway / TTC thresholds
    ((TrackSpec(2, 10.0, LEFT, 30.0), TrackSpec(3, 120.0, LEFT, 22.0)), True),  # the ego brakes behind a slow leader
    ((TrackSpec(2, -60.0, LEFT, 30.0),), False),
    ((TrackSpec(3, 110.0, LEFT, 30.0),), False),  # a leader 45 m ahead at the ego's speed
])
def test_the_service_rule_with_its_prediction_agrees_with_the_rollout_label(tmp_path: Path, others, expected_unsafe):
    """The service's gap rule predicts what the rollout labels measure (service.prediction)."""
    from dataclasses import replace

    from service.planner.config import PlannerConfig
    from service.safety import gap_acceptance

    ep = _episode(tmp_path, *others)
    obs = ep.observe()
    assert label_lane_change(ep, Action.LLC).unsafe is expected_unsafe
    assert gap_acceptance(obs, Action.LLC, PlannerConfig()).ok is not expected_unsafe
    if expected_unsafe and len(others) == 1:  # the rule before its prediction let this one run
        assert gap_acceptance(obs, Action.LLC, replace(PlannerConfig(), safety_prediction=False)).ok


def test_a_fast_follower_far_behind_is_no_hazard_though_it_drives_above_idms_desired_speed(tmp_path: Path) -> None:
    """A follower at 158 km/h, 180 m behind an ego at 130 km/h: with the paper's v0 = 130 km/h its IDM
    brakes it at 5 m/s² on an empty road; the braking the lane change imposes is what counts
    (client.idm.imposed_acceleration), and it is mild: safe, for the labels and the gap rule alike."""
    from service.planner.config import PlannerConfig
    from service.safety import gap_acceptance

    rec = build_scene(tmp_path, [TrackSpec(EGO, 200.0, MIDDLE, 36.0), TrackSpec(2, 20.0, LEFT, 44.0)], n_frames=300)
    ep = Episode(rec, EGO, EpisodeConfig(max_time_s=12.0, min_road_ahead_m=0.0))
    lab = label_lane_change(ep, Action.LLC)
    assert lab.lane_change.follower_id == 2 and -4.0 < lab.lane_change.follower_accel_mps2 < -1.0
    assert not lab.unsafe
    assert gap_acceptance(ep.observe(), Action.LLC, PlannerConfig()).ok
