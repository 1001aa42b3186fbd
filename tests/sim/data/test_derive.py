"""Derived highD columns from hand-made frames with known neighbours (no SUMO needed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from sim.data.derive import derive_tracks, derive_tracks_meta, driving_lane_ids, lane_change_events, lane_ids

# Three lanes each way, highD-style markings: upper lanes 2,3,4, median 5, lower 6,7,8.
UPPER = np.array([8.0, 11.75, 15.5, 19.25])
LOWER = np.array([23.25, 27.0, 30.75, 34.5])
X_EXTENT_M = 400.0
LANE_Y = {2: 9.875, 3: 13.625, 4: 17.375, 6: 25.125, 7: 28.875, 8: 32.625}  # lane centres [m]


def _vehicle(vid: int, lane: int, xc: float, vx: float, frame: int = 1, length: float = 4.0,
             width: float = 1.8) -> dict[str, float]:
    direction = 1 if lane < 5 else 2
    return {"frame": frame, "id": vid, "x": xc - length / 2, "y": LANE_Y[lane] - width / 2,
            "width": length, "height": width, "xVelocity": vx, "drivingDirection": direction}


def _frame() -> pd.DataFrame:
    rows = [
        _vehicle(1, 7, 100.0, 30.0),  # ego, lower carriageway, middle lane, towards +x
        _vehicle(2, 7, 130.0, 25.0),  # preceding, slower: closing in
        _vehicle(3, 7, 70.0, 31.0),  # following
        _vehicle(4, 6, 101.0, 29.0),  # left (towards the median) alongside
        _vehicle(5, 6, 140.0, 33.0),  # left preceding
        _vehicle(6, 6, 60.0, 28.0),  # left following
        _vehicle(7, 8, 119.0, 27.0, length=16.0, width=2.5),  # right preceding (a truck)
        # Upper carriageway, towards -x: ahead means smaller x, left means larger y.
        _vehicle(8, 3, 100.0, -30.0),
        _vehicle(9, 4, 90.0, -32.0),  # left preceding of 8
        _vehicle(10, 2, 110.0, -25.0),  # right following of 8
        _vehicle(11, 3, 50.0, -35.0),  # preceding of 8, faster: not closing in
    ]
    return pd.DataFrame(rows)


def test_lane_ids_count_across_both_carriageways() -> None:
    y = np.array([5.0, 9.0, 13.0, 18.0, 21.0, 25.0, 29.0, 33.0, 40.0])
    assert lane_ids(y, UPPER, LOWER).tolist() == [1, 2, 3, 4, 5, 6, 7, 8, 9]
    assert driving_lane_ids(1, UPPER, LOWER).tolist() == [2, 3, 4]
    assert driving_lane_ids(2, UPPER, LOWER).tolist() == [6, 7, 8]
    with pytest.raises(ValueError, match="increase strictly"):
        lane_ids(y, LOWER, UPPER)


def test_neighbours_headways_and_ttc_of_a_known_frame() -> None:
    t = derive_tracks(_frame(), UPPER, LOWER, X_EXTENT_M).set_index("id")
    ego = t.loc[1]
    assert ego["laneId"] == 7
    assert (ego["precedingId"], ego["followingId"]) == (2, 3)
    assert (ego["leftPrecedingId"], ego["leftAlongsideId"], ego["leftFollowingId"]) == (5, 4, 6)
    assert (ego["rightPrecedingId"], ego["rightAlongsideId"], ego["rightFollowingId"]) == (7, 0, 0)
    # Net gap: preceding rear (130 - 2) minus ego front (100 + 2).
    assert ego["dhw"] == pytest.approx(26.0)
    assert ego["thw"] == pytest.approx(26.0 / 30.0)
    assert ego["ttc"] == pytest.approx(26.0 / 5.0)
    assert ego["precedingXVelocity"] == pytest.approx(25.0)
    assert ego["frontSightDistance"] == pytest.approx(300.0)
    assert ego["backSightDistance"] == pytest.approx(100.0)
    # The truck (111..127 m) ends just behind vehicle 2 (128..132 m): its right follower.
    assert t.loc[2, "rightFollowingId"] == 7 and t.loc[2, "precedingId"] == 0
    assert t.loc[2, "dhw"] == 0 and t.loc[2, "ttc"] == 0 and t.loc[2, "precedingXVelocity"] == 0
    # The leftmost lane has no left neighbours (the median is not a lane).
    assert (t.loc[4, ["leftPrecedingId", "leftAlongsideId", "leftFollowingId"]] == 0).all()
    assert t.loc[4, "rightAlongsideId"] == 1


def test_direction_one_uses_its_own_forward_and_left() -> None:
    t = derive_tracks(_frame(), UPPER, LOWER, X_EXTENT_M).set_index("id")
    v = t.loc[8]
    assert v["laneId"] == 3
    assert v["precedingId"] == 11 and v["followingId"] == 0
    assert v["leftPrecedingId"] == 9 and v["rightFollowingId"] == 10
    assert v["dhw"] == pytest.approx((100.0 - 2.0) - (50.0 + 2.0))
    assert v["ttc"] == 0.0, "the preceding vehicle is faster: no collision course"
    assert v["thw"] == pytest.approx(46.0 / 30.0)
    assert v["precedingXVelocity"] == pytest.approx(-35.0)
    assert v["frontSightDistance"] == pytest.approx(100.0) and v["backSightDistance"] == pytest.approx(300.0)
    # No vehicle of one carriageway is a neighbour of the other.
    lower = t[t["drivingDirection"] == 2]
    cols = ["precedingId", "followingId", "leftPrecedingId", "leftAlongsideId", "leftFollowingId",
            "rightPrecedingId", "rightAlongsideId", "rightFollowingId"]
    assert not np.isin(lower[cols].to_numpy(), [8, 9, 10, 11]).any()


def test_frames_are_kept_apart_and_meta_counts_lane_changes() -> None:
    f1 = _frame()
    # Frame 2: the ego has moved into the left lane; vehicles 2 and 4 are gone.
    f2 = _frame()
    f2 = f2[~f2["id"].isin([2, 4])].copy()
    f2["frame"] = 2
    f2.loc[f2["id"] == 1, "y"] = LANE_Y[6] - 0.9
    f2["x"] += f2["xVelocity"] * 0.04
    t = derive_tracks(pd.concat([f1, f2]), UPPER, LOWER, X_EXTENT_M)
    ego = t[t["id"] == 1].set_index("frame")
    assert ego.loc[1, "precedingId"] == 2 and ego.loc[2, "laneId"] == 6
    assert ego.loc[2, "precedingId"] == 5 and ego.loc[2, "followingId"] == 6
    cls = pd.Series("Car", index=range(1, 12))
    cls[7] = "Truck"
    meta = derive_tracks_meta(t, cls).set_index("id")
    assert meta.loc[1, "numLaneChanges"] == 1 and meta.loc[3, "numLaneChanges"] == 0
    assert meta.loc[2, "numFrames"] == 1 and meta.loc[1, "numFrames"] == 2
    assert meta.loc[1, "minDHW"] == pytest.approx(26.0)
    assert meta.loc[5, "minDHW"] == -1 and meta.loc[5, "minTTC"] == -1
    assert meta.loc[7, "class"] == "Truck" and meta.loc[7, "width"] == 16.0
    assert meta.loc[8, "meanXVelocity"] == pytest.approx(30.0)
    assert meta.loc[1, "traveledDistance"] == pytest.approx(1.2)


def test_lane_change_duration_from_lateral_motion() -> None:
    # A 3.75 m move at 1 m/s over 94 frames (3.76 s), with still frames before and after.
    n_still, n_move = 25, 94
    y = np.r_[np.full(n_still, LANE_Y[7]), LANE_Y[7] - np.arange(1, n_move + 1) * 0.04,
              np.full(n_still, LANE_Y[7] - n_move * 0.04)]
    frames = np.arange(1, len(y) + 1)
    vy = np.gradient(y, 0.04)
    t = pd.DataFrame({"id": 1, "frame": frames, "yVelocity": vy, "laneId": lane_ids(y, UPPER, LOWER)})
    ev = lane_change_events(t, 25.0)
    assert len(ev) == 1 and (ev["fromLane"].iloc[0], ev["toLane"].iloc[0]) == (7, 6)
    assert ev["duration_s"].iloc[0] == pytest.approx((n_move + 1) / 25.0, abs=0.05)


def test_bad_input_is_named() -> None:
    raw = _frame()
    with pytest.raises(ValueError, match="miss columns"):
        derive_tracks(raw.drop(columns=["xVelocity"]), UPPER, LOWER, X_EXTENT_M)
    with pytest.raises(ValueError, match="twice in one frame"):
        derive_tracks(pd.concat([raw, raw.iloc[:1]]), UPPER, LOWER, X_EXTENT_M)
    bad = raw.copy()
    bad.loc[0, "drivingDirection"] = 3
    with pytest.raises(ValueError, match="drivingDirection"):
        derive_tracks(bad, UPPER, LOWER, X_EXTENT_M)
