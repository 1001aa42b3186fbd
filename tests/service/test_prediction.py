"""The gap rule's prediction of a lane change (service.prediction): the new follower's braking, the TTCs."""

from __future__ import annotations

from dataclasses import replace

import pytest

from client.models import Action, Slot
from service.planner.config import PlannerConfig
from service.prediction import PredictionConfig, predict_change, predict_return
from service.safety import gap_acceptance
from tests.service.llm.helpers import car, obs

CFG = PlannerConfig()
LEFT, RIGHT = 21.2, 28.95  # lane centres beside the ego's (helpers.MARKINGS)


def test_an_empty_target_lane_passes():
    p = predict_change(obs(), Action.LLC)
    assert p.follower_accel_mps2 == float("inf") and p.min_ttc_s == float("inf")
    assert p.failure(PredictionConfig()) is None
    assert gap_acceptance(obs(), Action.LLC, CFG).ok


def test_a_close_faster_follower_passes_the_thresholds_but_would_have_to_brake_hard():
    # 35 m behind at +3 m/s: headway 1.06 s and TTC 12 s pass the instant's thresholds; an IDM follower
    # at 33 m/s wants ~70 m there, so it would brake at its limit once the ego is in its lane.
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -40.0, LEFT, 33.0)])
    assert gap_acceptance(o, Action.LLC, replace(CFG, safety_prediction=False)).ok
    p = predict_change(o, Action.LLC)
    assert p.follower_accel_mps2 < -4.0 and p.follower_accel_at_s == pytest.approx(1.5)
    verdict = gap_acceptance(o, Action.LLC, CFG)
    assert not verdict.ok and "new follower would have to brake at" in verdict.reason and "b_safe 4" in verdict.reason


def test_with_the_prediction_the_instantaneous_thresholds_do_not_apply():
    # A leader 25 m ahead at the ego's speed: headway 0.68 s < 1 s fails the thresholds; the ego
    # eases off behind it and nobody has to brake for the ego, so the prediction lets it run.
    o = obs(surrounding=[car(Slot.LEFT_PRECEDING, 29.5, LEFT, 30.0)])
    assert not gap_acceptance(o, Action.LLC, replace(CFG, safety_prediction=False)).ok
    assert gap_acceptance(o, Action.LLC, CFG).ok
    # The minimum bumper gap still holds.
    assert "gap to the new leader" in gap_acceptance(obs(surrounding=[car(Slot.LEFT_PRECEDING, 6.0, LEFT, 30.0)]),
                                                     Action.LLC, CFG).reason


def test_an_accelerating_follower_closes_faster_than_its_speed_says():
    # 60 m behind at the ego's speed: no hazard at constant speed; accelerating at 1.5 m/s2 it is
    # 7.5 m/s faster after 5 s and would have to brake hard behind the ego.
    follower = car(Slot.LEFT_FOLLOWING, -60.0, LEFT, 30.0)
    assert gap_acceptance(obs(surrounding=[follower]), Action.LLC, CFG).ok
    o = obs(surrounding=[follower.model_copy(update={"ax_mps2": 1.5})])
    assert not gap_acceptance(o, Action.LLC, CFG).ok
    assert "new follower" in gap_acceptance(o, Action.LLC, CFG).reason
    # Constant speed (the prediction before it read the acceleration) lets it run.
    assert gap_acceptance(o, Action.LLC, replace(CFG, prediction=PredictionConfig(constant_accel=False))).ok


def test_a_braking_new_leader_makes_the_ego_brake_in_front_of_its_new_follower():
    # Leader 60 m ahead, follower 80 m behind, all at 30 m/s: fine at constant speed. The leader
    # braking at 4 m/s2 makes the ego brake behind it, and the follower would have to brake harder.
    lead = car(Slot.LEFT_PRECEDING, 60.0, LEFT, 30.0)
    follow = car(Slot.LEFT_FOLLOWING, -80.0, LEFT, 30.0)
    assert gap_acceptance(obs(surrounding=[lead, follow]), Action.LLC, CFG).ok
    braking = obs(surrounding=[lead.model_copy(update={"ax_mps2": -4.0}), follow])
    verdict = gap_acceptance(braking, Action.LLC, CFG)
    assert not verdict.ok and "new follower would have to brake" in verdict.reason


def test_a_braking_vehicle_stops_and_stays_stopped():
    # 20 m/s braking at 5 m/s2 stops after 4 s, 40 m on; it does not roll backwards after.
    from service.prediction import _at

    stopping = car(Slot.LEFT_PRECEDING, 50.0, LEFT, 20.0).model_copy(update={"ax_mps2": -5.0})
    assert _at(stopping, 4.9, True) == pytest.approx((stopping.x_m + 40.0, 0.0))
    assert _at(stopping, 2.0, True) == pytest.approx((stopping.x_m + 30.0, 10.0))
    assert _at(stopping, 2.0, False) == pytest.approx((stopping.x_m + 40.0, 20.0))


def test_a_short_view_behind_assumes_a_follower_just_out_of_view():
    # The ego 5 m into a recorded section: nobody can be seen behind it, but somebody may be there.
    blind = obs().model_copy(update={"visible_behind_m": 5.0})
    verdict = gap_acceptance(blind, Action.LLC, CFG)
    assert not verdict.ok and "assumed just out of view behind" in verdict.reason
    p = predict_change(blind, Action.LLC)
    assert p.phantom and p.follower_accel_mps2 < -4.0
    # Seeing far enough back (or the whole radar range: null) lets it run; so does turning the phantom off.
    assert gap_acceptance(obs().model_copy(update={"visible_behind_m": 150.0}), Action.LLC, CFG).ok
    assert gap_acceptance(obs(), Action.LLC, CFG).ok
    assert gap_acceptance(blind, Action.LLC, replace(CFG, prediction=PredictionConfig(phantom_follower=False))).ok
    # A follower in view is what counts, not the phantom behind it.
    seen = blind.model_copy(update={"surrounding": [car(Slot.LEFT_FOLLOWING, -4.0 - 4.5, LEFT, 20.0)]})
    assert not predict_change(seen, Action.LLC).phantom


def test_the_phantom_comes_at_the_speed_the_target_lane_flows_at():
    # Stopped in a queue 40 m into the section beside a lane that flows at 16 m/s: whoever enters
    # behind comes at the lane's speed, not at the ego's 0 m/s.
    queued = obs(vx=0.0).model_copy(update={"visible_behind_m": 40.0})
    flowing = queued.model_copy(update={"surrounding": [car(Slot.LEFT_PRECEDING, 30.0, LEFT, 16.0)]})
    verdict = gap_acceptance(flowing, Action.LLC, CFG)
    assert not verdict.ok and "assumed just out of view behind" in verdict.reason
    # a lane that is not seen to flow (no leader in view, or one as slow as the ego): at the ego's speed
    assert gap_acceptance(queued, Action.LLC, CFG).ok
    stopped = queued.model_copy(update={"surrounding": [car(Slot.LEFT_PRECEDING, 30.0, LEFT, 0.0)]})
    assert gap_acceptance(stopped, Action.LLC, CFG).ok
    # a fixed speed overrides it; the assumption before was the ego's speed
    for before in (PredictionConfig(phantom_speed_mps=0.0), PredictionConfig(phantom_at_lane_speed=False)):
        assert gap_acceptance(flowing, Action.LLC, replace(CFG, prediction=before)).ok


def test_a_far_follower_passes():
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -120.0, LEFT, 32.0)])
    assert gap_acceptance(o, Action.LLC, CFG).ok


def test_a_slow_new_leader_makes_the_ego_brake_in_front_of_its_new_follower():
    # The follower keeps 1.5 s behind at the ego's speed (fine now), but the new leader 40 m ahead drives
    # 10 m/s slower: the ego brakes behind it and the follower, at constant speed, runs into the ego.
    surrounding = [car(Slot.RIGHT_FOLLOWING, -50.0, RIGHT, 30.0), car(Slot.RIGHT_PRECEDING, 60.0, RIGHT, 22.0)]
    o = obs(surrounding=surrounding)
    assert gap_acceptance(o, Action.RLC, replace(CFG, safety_prediction=False)).ok
    assert not gap_acceptance(o, Action.RLC, CFG).ok
    alone = obs(surrounding=surrounding[1:])  # without the follower nobody has to brake for the ego
    assert predict_change(alone, Action.RLC).follower_accel_mps2 == float("inf")


def test_a_change_under_way_has_the_follower_behind_the_ego_now():
    o = obs(surrounding=[car(Slot.LEFT_FOLLOWING, -40.0, LEFT, 33.0)])
    assert predict_change(o, Action.LLC, under_way=True).follower_accel_at_s == pytest.approx(0.0)


def test_the_ttc_with_the_new_leader_is_watched():
    # Closing at 14 m/s on a leader 70 m ahead: TTC 5 s now, and the ego's IDM brakes late enough
    # that the TTC falls under 1.5 s.
    o = obs(vx=34.0, surrounding=[car(Slot.LEFT_PRECEDING, 74.5, LEFT, 20.0)])
    p = predict_change(o, Action.LLC)
    assert p.ttc_with == "new leader"
    assert (p.min_ttc_s < 1.5) == (p.failure(PredictionConfig()) is not None)


@pytest.mark.parametrize("field, value", [("horizon_s", 0.0), ("step_s", -0.1), ("b_safe_mps2", float("nan")),
                                          ("lane_entry_s", -1.0), ("phantom_length_m", 40.0),
                                          ("phantom_speed_mps", -1.0)])
def test_the_prediction_config_is_validated(field: str, value: float):
    with pytest.raises(ValueError, match=f"PredictionConfig.{field}"):
        PredictionConfig(**{field: value})


def test_the_prediction_belongs_to_the_planner_config():
    with pytest.raises(ValueError, match="PlannerConfig.prediction"):
        PlannerConfig(prediction="5 s")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="PlannerConfig.safety_prediction"):
        PlannerConfig(safety_prediction=1)  # type: ignore[arg-type]


def test_the_way_back_is_predicted_against_the_egos_own_leader_and_follower():
    """predict_return: an abort heads back into the ego's lane from now on; its own follower (not a
    target lane's) is the one that may have to brake, and the reasons name it so."""
    closing = obs(surrounding=[car(Slot.FOLLOWING, -9.0, 25.1, 37.0), car(Slot.LEFT_FOLLOWING, -60.0, LEFT, 30.0)])
    p = predict_return(closing)
    assert p.follower_accel_mps2 < -4.0 and p.follower_accel_at_s == pytest.approx(0.0)
    reason = p.failure(PredictionConfig())
    assert reason is not None and reason.startswith("the follower would have to brake")
    assert predict_return(obs(surrounding=[car(Slot.LEFT_FOLLOWING, -9.0, LEFT, 37.0)])).failure(PredictionConfig()) \
        is None  # the target lane's follower is not on the way back
    far = obs(surrounding=[car(Slot.FOLLOWING, -80.0, 25.1, 31.0), car(Slot.PRECEDING, 60.0, 25.1, 30.0)])
    assert predict_return(far).failure(PredictionConfig()) is None
