"""Features: one definition for recordings and observations; the gap rules; normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from client.models import RADAR_RANGE_M, EgoState, LaneGeometry, Observation, Slot, SurroundingVehicle
from service.retrieval.features import (
    FEATURE_DIM,
    FEATURE_NAMES,
    FLAG_FEATURES,
    FLAG_SCALE,
    Normaliser,
    col,
    from_observation,
)
from service.retrieval.windows import WindowConfig
from training.windows import build_windows, observation_at


def test_recording_and_observation_give_the_same_vector(synth_rec) -> None:
    w = build_windows(synth_rec, WindowConfig(stride_frames=25))
    assert len(w) > 50
    for i in range(len(w)):
        obs = observation_at(synth_rec, int(w.vehicle_id[i]), int(w.frame[i]))
        # The observation went through the pydantic wire model and the per-object path;
        # the window through the vectorised (id, frame) join: same numbers.
        np.testing.assert_allclose(from_observation(obs), w.raw[i], rtol=0, atol=1e-5,
                                   err_msg=f"window {w.source(i)}")


def _obs(surrounding: list[SurroundingVehicle], lane: int = 1, y_m: float = 26.0) -> Observation:
    return Observation(
        ego=EgoState(x_m=100.0, y_m=y_m, vx_mps=30.0, vy_mps=0.2, ax_mps2=0.5, ay_mps2=0.0, length_m=4.0),
        surrounding=surrounding, lanes=LaneGeometry(markings_y_m=[21.0, 25.0, 29.0], ego_lane=lane))


def test_gaps_are_bumper_to_bumper_and_capped() -> None:
    f = from_observation(_obs([
        SurroundingVehicle(slot=Slot.PRECEDING, x_m=140.0, y_m=27.0, vx_mps=25.0, length_m=10.0),
        SurroundingVehicle(slot=Slot.FOLLOWING, x_m=80.0, y_m=27.0, vx_mps=32.0, length_m=4.0),
        SurroundingVehicle(slot=Slot.LEFT_FOLLOWING, x_m=-150.0, y_m=23.0, vx_mps=40.0),  # beyond radar
    ], lane=1, y_m=27.5))
    assert f[col("front_gap_m")] == pytest.approx(140.0 - 5.0 - 102.0)  # 33 m
    assert f[col("back_gap_m")] == pytest.approx(98.0 - 82.0)  # 16 m
    assert f[col("preceding_vx_mps")] == pytest.approx(25.0)
    assert f[col("following_dv_mps")] == pytest.approx(2.0)
    assert f[col("lane_offset_m")] == pytest.approx(0.5)  # lane 1 centre at 27 m
    assert f[col("lane_index")] == 1 and f[col("lanes_right")] == 0
    # Left lane exists but its following vehicle is out of radar range: absent, capped gap.
    assert f[col("left_lane_exists")] == 1
    assert f[col("left_following_present")] == 0
    assert f[col("left_following_gap_m")] == RADAR_RANGE_M
    assert f[col("left_preceding_gap_m")] == RADAR_RANGE_M
    # No right lane: blocked side, gap 0, flags 0.
    assert f[col("right_lane_exists")] == 0
    assert f[col("right_preceding_gap_m")] == 0 and f[col("right_following_present")] == 0


def test_radar_range_is_centre_to_centre_like_the_simulator() -> None:
    near = from_observation(_obs([SurroundingVehicle(slot=Slot.PRECEDING, x_m=300.0, y_m=27.0, vx_mps=25.0,
                                                     length_m=12.0)]))
    assert near[col("preceding_present")] == 1  # centre 200 m ahead: seen
    assert near[col("front_gap_m")] == pytest.approx(300.0 - 6.0 - 102.0)
    far = from_observation(_obs([SurroundingVehicle(slot=Slot.PRECEDING, x_m=300.5, y_m=27.0, vx_mps=25.0,
                                                    length_m=12.0)]))
    assert far[col("preceding_present")] == 0 and far[col("front_gap_m")] == RADAR_RANGE_M
    assert far[col("preceding_vx_mps")] == pytest.approx(30.0)


def test_empty_road_uses_radar_range_and_own_speed() -> None:
    f = from_observation(_obs([], lane=0, y_m=23.0))
    assert f[col("front_gap_m")] == RADAR_RANGE_M and f[col("back_gap_m")] == RADAR_RANGE_M
    assert f[col("preceding_vx_mps")] == pytest.approx(30.0)
    assert f[col("preceding_present")] == 0 and f[col("left_lane_exists")] == 0
    assert f.shape == (FEATURE_DIM,) and f.dtype == np.float32


def test_normaliser_standardises_and_scales_flags() -> None:
    rng = np.random.default_rng(0)
    raw = rng.normal(3.0, 2.0, size=(2000, FEATURE_DIM))
    for name in FLAG_FEATURES:
        raw[:, col(name)] = rng.random(2000) < 0.05
    raw[:, col("length_m")] = 4.5  # constant column
    norm = Normaliser.fit(raw, {"vx_mps": 2.0})
    z = norm(raw)
    assert z[:, col("vy_mps")].mean() == pytest.approx(0.0, abs=1e-4)
    assert z[:, col("vy_mps")].std() == pytest.approx(1.0, abs=1e-3)
    assert z[:, col("vx_mps")].std() == pytest.approx(2.0, abs=1e-3)  # weighted
    assert np.all(z[:, col("length_m")] == 0.0)
    flag = col("left_alongside_present")
    assert norm.std[flag] == FLAG_SCALE
    assert np.ptp(z[:, flag]) == pytest.approx(1.0 / FLAG_SCALE)
    back = Normaliser.from_arrays(norm.to_arrays())
    np.testing.assert_array_equal(back(raw), z)


def test_normaliser_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="feature matrix"):
        Normaliser.fit(np.zeros((0, FEATURE_DIM)))
    with pytest.raises(ValueError, match=">= 0"):
        Normaliser.fit(np.zeros((3, FEATURE_DIM)), {"vx_mps": -1.0})
    with pytest.raises(KeyError, match="unknown feature"):
        Normaliser.fit(np.zeros((3, FEATURE_DIM)), {"speed": 1.0})
    arrays = Normaliser.fit(np.ones((3, FEATURE_DIM))).to_arrays()
    arrays["names"] = np.array(["other"] * FEATURE_DIM)
    with pytest.raises(ValueError, match="fitted on features"):
        Normaliser.from_arrays(arrays)


def test_feature_names_are_unique() -> None:
    assert len(set(FEATURE_NAMES)) == FEATURE_DIM == 30


def test_same_vector_on_a_shipped_sample_recording() -> None:
    """Real SUMO traffic (trucks, neighbours near the radar's edge, lane changes)."""
    from sim.data.highd import read_recording
    from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR

    rec = read_recording(SAMPLE_DIR, HELDOUT_IDS[0])
    w = build_windows(rec, WindowConfig(stride_frames=10))
    rng = np.random.default_rng(0)
    for i in rng.choice(len(w), 60, replace=False):
        obs = observation_at(rec, int(w.vehicle_id[i]), int(w.frame[i]))
        np.testing.assert_allclose(from_observation(obs), w.raw[i], rtol=0, atol=1e-4, err_msg=w.source(i))
