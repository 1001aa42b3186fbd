"""The observation encoding: fixed size, bounded, stable, and the same for sim and wire."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import ACTION_ORDER, Action, DecideRequest, Observation, Slot, SurroundingVehicle
from service.policy.encoding import FEATURE_NAMES, OBS_DIM, action_mask, encode


def _obs(**over) -> Observation:
    d = DecideRequest.model_json_schema()["examples"][0]["observation"]
    d = {**d, **over}
    return Observation.model_validate(d)


def test_shape_dtype_and_bounds() -> None:
    x = encode(_obs())
    assert x.shape == (OBS_DIM,) and x.dtype == np.float32
    assert len(FEATURE_NAMES) == OBS_DIM
    assert np.all(np.abs(x) <= 1.0)


def test_known_values_of_the_example() -> None:
    x = dict(zip(FEATURE_NAMES, encode(_obs()).tolist()))
    # ego at y=25.0 in lane 1 (23.2..27.0, centre 25.1, width 3.8)
    assert x["ego_lane_offset"] == pytest.approx((25.0 - 25.1) / 3.8, abs=1e-6)
    assert x["ego_lane_index"] == pytest.approx(0.5)
    assert x["ego_vx"] == pytest.approx(30.0 / 50.0)
    # preceding: centres 40 m apart, lengths 12 and 4.6 -> bumper gap 31.7 m, 6 m/s slower
    assert x["preceding_present"] == 1.0
    assert x["preceding_gap"] == pytest.approx(31.7 / 200.0, abs=1e-6)
    assert x["preceding_dv"] == pytest.approx(-6.0 / 20.0)
    assert x["preceding_inv_ttc"] == pytest.approx(6.0 / 31.7, abs=1e-6)
    # left follower 3 m/s faster, 45.45 m behind (bumper to bumper)
    assert x["left_following_gap"] == pytest.approx((50.0 - 4.55) / 200.0, abs=1e-6)
    assert x["left_following_inv_ttc"] == pytest.approx(3.0 / 45.45, abs=1e-6)
    # empty slots read as "nothing within the radar range"
    assert (x["following_present"], x["following_gap"], x["following_dv"]) == (0.0, 1.0, 0.0)
    assert x["left_lane_exists"] == 1.0 and x["right_lane_exists"] == 1.0


def test_stable_and_pure() -> None:
    o = _obs()
    a, b = encode(o), encode(Observation.model_validate_json(o.model_dump_json()))
    np.testing.assert_array_equal(a, b)


def test_extreme_values_stay_bounded() -> None:
    o = _obs(ego={"x_m": 0.0, "y_m": 20.0, "vx_mps": 80.0, "vy_mps": -10.0, "ax_mps2": -15.0,
                  "ay_mps2": 0.0},
             surrounding=[{"slot": "preceding", "x_m": 3.0, "y_m": 20.0, "vx_mps": 0.0},
                          {"slot": "following", "x_m": -3.0, "y_m": 20.0, "vx_mps": 80.0}],
             lanes={"markings_y_m": [19.2, 23.2, 27.0], "ego_lane": 0})
    # lane 0 has no left lane: its slots read as empty whatever was sent (the contract refuses a
    # left_* vehicle there, so only an unvalidated observation can carry one)
    o = o.model_construct(**{**dict(o), "surrounding": [*o.surrounding, SurroundingVehicle(
        slot=Slot.LEFT_ALONGSIDE, x_m=1.0, y_m=17.0, vx_mps=79.0)]})
    x = dict(zip(FEATURE_NAMES, encode(o).tolist()))
    assert all(-1.0 <= v <= 1.0 for v in x.values())
    assert x["preceding_inv_ttc"] == 1.0 and x["preceding_gap"] < 0  # overlapping boxes
    assert x["left_lane_exists"] == 0.0 and x["left_alongside_present"] == 0.0


def test_action_mask_follows_lane_existence() -> None:
    m3 = [19.2, 23.2, 27.0, 30.9]
    idx = {a: i for i, a in enumerate(ACTION_ORDER)}
    ego = {"x_m": 0.0, "vx_mps": 30.0, "vy_mps": 0.0, "ax_mps2": 0.0, "ay_mps2": 0.0}
    left = action_mask(_obs(ego={**ego, "y_m": 21.2}, lanes={"markings_y_m": m3, "ego_lane": 0}, surrounding=[]))
    right = action_mask(_obs(ego={**ego, "y_m": 29.0}, lanes={"markings_y_m": m3, "ego_lane": 2}, surrounding=[]))
    assert not left[idx[Action.LLC]] and left[idx[Action.RLC]] and left[idx[Action.LK]]
    assert right[idx[Action.LLC]] and not right[idx[Action.RLC]]
    single = action_mask(_obs(ego={"x_m": 0.0, "y_m": 21.0, "vx_mps": 30.0, "vy_mps": 0.0,
                                   "ax_mps2": 0.0, "ay_mps2": 0.0},
                              lanes={"markings_y_m": [19.2, 23.2], "ego_lane": 0}, surrounding=[]))
    assert single.tolist() == [a is Action.LK for a in ACTION_ORDER]


def test_an_unseen_rear_reads_as_the_phantom_follower_in_an_adjacent_lane() -> None:
    # The example seen only 30 m back (the start of a recorded section): the empty right lane's rear
    # slot holds a car whose front bumper is at the edge of the view, at the lane's speed (no right
    # leader in view: the ego's 30 m/s); the left follower in view stays; the ego's own rear stays empty.
    x = dict(zip(FEATURE_NAMES, encode(_obs(visible_behind_m=30.0)).tolist()))
    assert x["right_following_present"] == 1.0
    assert x["right_following_gap"] == pytest.approx((30.0 - 4.6 / 2) / 200.0, abs=1e-6)
    assert x["right_following_dv"] == 0.0
    assert x["left_following_gap"] == pytest.approx((50.0 - 4.55) / 200.0, abs=1e-6)
    assert (x["following_present"], x["following_gap"]) == (0.0, 1.0)
    # With the rear in view, or the phantom turned off, an empty slot reads as empty.
    assert encode(_obs(visible_behind_m=None)).tolist() == encode(_obs()).tolist()
    off = dict(zip(FEATURE_NAMES, encode(_obs(visible_behind_m=30.0), phantom_rear=False).tolist()))
    assert (off["right_following_present"], off["right_following_gap"]) == (0.0, 1.0)


def test_the_phantom_comes_at_the_speed_its_lane_flows_at() -> None:
    o = _obs(visible_behind_m=10.0, surrounding=[{"slot": "right_preceding", "x_m": 150.0, "y_m": 29.0,
                                                   "vx_mps": 36.0}])
    x = dict(zip(FEATURE_NAMES, encode(o).tolist()))
    assert x["right_following_present"] == 1.0 and x["right_following_dv"] == pytest.approx(6.0 / 20.0)
    assert x["right_following_inv_ttc"] > 0.0  # closing in on the ego
