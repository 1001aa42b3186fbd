"""Windows: maneuver labels from real lane changes, relative futures, sources, stride."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import Action
from service.retrieval.windows import MANEUVER_CODES, WindowConfig, Windows
from training.windows import build_windows, build_windows_many

STEP = 25  # frames per 1 s plan step at 25 Hz
H = 3


def _crossing_frame(rec, vid: int) -> int:
    tr = rec.track(vid)
    lane = tr["lane"].to_numpy()
    return int(tr["frame"].to_numpy()[np.flatnonzero(lane != lane[0])[0]])


@pytest.mark.parametrize("vid, label", [(1, Action.LLC), (3, Action.RLC), (6, Action.LLC), (8, Action.LLC)])
def test_maneuver_label_follows_the_lane_index_rule(synth_rec, vid: int, label: Action) -> None:
    w = build_windows(synth_rec, WindowConfig(stride_frames=1))
    mine = w.vehicle_id == vid
    frames = w.frame[mine]
    cross = _crossing_frame(synth_rec, vid)
    # The lane at t + 3 s differs from the lane at t exactly when the crossing lies in (t, t + 3 s].
    expected = np.where((frames < cross) & (frames + H * STEP >= cross), MANEUVER_CODES[label],
                        MANEUVER_CODES[Action.LK])
    np.testing.assert_array_equal(w.maneuver[mine], expected)
    assert np.sum(w.maneuver[mine] == MANEUVER_CODES[label]) == H * STEP


def test_vehicles_without_lane_change_are_all_lane_keeping(synth_rec) -> None:
    w = build_windows(synth_rec, WindowConfig(stride_frames=5))
    for vid in (2, 4, 5, 7):
        assert np.all(w.maneuver[w.vehicle_id == vid] == MANEUVER_CODES[Action.LK])
    counts = w.counts()
    assert counts[Action.LLC] > 0 and counts[Action.RLC] > 0 and counts[Action.LK] > counts[Action.LLC]


def test_futures_are_relative_positions_at_the_plan_steps(synth_rec) -> None:
    w = build_windows(synth_rec, WindowConfig(stride_frames=10))
    t = synth_rec.tracks.set_index(["id", "frame"])
    for i in range(0, len(w), 37):
        vid, f = int(w.vehicle_id[i]), int(w.frame[i])
        x0, y0 = t.loc[(vid, f), ["x_m", "y_m"]]
        for k in range(1, H + 1):
            xk, yk = t.loc[(vid, f + k * STEP), ["x_m", "y_m"]]
            assert w.future_dx_m[i, k - 1] == pytest.approx(xk - x0, abs=1e-3)
            assert w.future_dy_m[i, k - 1] == pytest.approx(yk - y0, abs=1e-3)
    # Road frame: everyone drives forwards (direction 1 mirrored), ~speed x time.
    assert np.all(w.future_dx_m[:, 0] > 20.0)
    lc = w.maneuver == MANEUVER_CODES[Action.LLC]
    assert np.all(w.future_dy_m[lc, -1] < 0)  # a left lane change decreases y
    assert np.all(w.future_dy_m[w.maneuver == MANEUVER_CODES[Action.RLC], -1] > 0)


def test_stride_horizon_and_source(synth_rec) -> None:
    cfg = WindowConfig(stride_frames=20, plan_step_s=0.4, horizon_steps=3)  # 10-frame steps
    w = build_windows(synth_rec, cfg)
    assert np.all(w.frame % 20 == 0)
    assert w.future_dx_m.shape == (len(w), 3)
    final = synth_rec.vehicles["finalFrame"].reindex(w.vehicle_id).to_numpy()
    assert np.all(w.frame + 30 <= final)
    # Every frame of a vehicle that has 30 frames of future ahead is a window.
    v1 = synth_rec.track(1)["frame"].to_numpy()
    assert set(w.frame[w.vehicle_id == 1]) == {f for f in v1 if f % 20 == 0 and f + 30 <= v1.max()}
    assert w.source(0) == f"1/{w.vehicle_id[0]}/{w.frame[0]}"
    assert np.all(w.recording_id == 1)


def test_config_validation(synth_rec) -> None:
    with pytest.raises(ValueError, match="whole number of frames"):
        build_windows(synth_rec, WindowConfig(plan_step_s=0.33))
    with pytest.raises(ValueError, match="stride_frames"):
        WindowConfig(stride_frames=0)
    with pytest.raises(ValueError, match="plan_step_s"):
        WindowConfig(plan_step_s=float("nan"))


def test_track_shorter_than_horizon_gives_no_windows(highd_min_dir) -> None:
    from sim.data.highd import read_recording

    rec = read_recording(highd_min_dir, 1)  # three frames per vehicle
    assert len(build_windows(rec)) == 0
    with pytest.raises(ValueError, match="no windows"):
        build_windows_many([rec], progress=False)


def test_concat_and_subset(synth_rec) -> None:
    w = build_windows(synth_rec)
    both = Windows.concat([w, w])
    assert len(both) == 2 * len(w)
    sub = both.subset(np.array([0, len(w)]))
    np.testing.assert_array_equal(sub.raw[0], sub.raw[1])
