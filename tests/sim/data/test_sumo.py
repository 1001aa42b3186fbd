"""The SUMO generator end to end, and the shipped sample.

Generation needs eclipse-sumo (the ``sumo`` extra, installed in CI); the sample tests
need nothing but the reader.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from highwayllm.cli import main
from sim.data.highd import TRACKS_COLUMNS, find_recordings, read_recording
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR, TRAIN_IDS, sample_recordings
from sim.data.sumo import ScenarioConfig, sumo_available

needs_sumo = pytest.mark.skipif(not sumo_available(), reason="eclipse-sumo is not installed")

# Lateral motion per frame at 25 Hz: SUMO's lane changes move at most 1 m/s (0.04 m).
MAX_DY_PER_FRAME_M = 0.2


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny recording made through the CLI: 400 m, 40 s, dense enough to change lanes."""
    if not sumo_available():
        pytest.skip("eclipse-sumo is not installed")
    out = tmp_path_factory.mktemp("sumo")
    code = main(["data", "generate", "--out", str(out), "--recordings", "1", "--first-id", "7",
                 "--lanes", "3", "--length-m", "400", "--duration-s", "40",
                 "--density-veh-per-km-lane", "10", "--truck-share", "0.2", "--seed", "3"])
    assert code == 0
    return out


def _assert_continuous_lane_changes(tracks: pd.DataFrame) -> int:
    """Every frame-to-frame lateral step is small; returns how many lane changes were seen."""
    t = tracks.sort_values(["id", "frame"])
    same = t["id"].diff().to_numpy() == 0
    dy = np.abs(t["y_m"].diff().to_numpy())[same]
    assert dy.max() < MAX_DY_PER_FRAME_M, f"lateral jump of {dy.max():.2f} m in one frame"
    lane = t["laneId"].to_numpy()
    changes = np.flatnonzero(same & (np.r_[0, np.diff(lane)] != 0))
    for i in changes:
        # Around the crossing the vehicle is moving sideways: y before and after differ
        # by far less than a lane, and it keeps moving over several frames.
        window = t["y_m"].to_numpy()[max(i - 12, 0):i + 12]
        ids = t["id"].to_numpy()[max(i - 12, 0):i + 12]
        window = window[ids == ids[12 if i >= 12 else i]]
        assert 0.2 < np.ptp(window) < 3.0, "a lane change must pass through intermediate positions"
    return len(changes)


@pytest.mark.slow
@needs_sumo
def test_generated_recording_reads_back_with_every_column(generated: Path) -> None:
    files = find_recordings(generated)
    assert [f.recording_id for f in files] == [7]
    assert files[0].tracks.name == "07_tracks.csv.gz"
    raw = pd.read_csv(files[0].tracks)
    assert tuple(raw.columns) == TRACKS_COLUMNS
    rec = read_recording(files[0])
    assert rec.frame_rate_hz == 25 and rec.speed_limit_mps is None
    assert rec.tracks["frame"].min() == 1 and rec.tracks["frame"].max() == 40 * 25
    assert {cw.n_lanes for cw in rec.carriageways.values()} == {3}
    np.testing.assert_allclose(np.diff(rec.carriageways[2].road.markings_y_m), 3.75)
    v = rec.vehicles
    assert len(v) >= 20 and set(v["drivingDirection"]) == {1, 2} and set(v["class"]) == {"Car", "Truck"}
    assert int(rec.meta["numVehicles"]) == len(v)
    # Everyone drives forward in the road frame, at motorway speeds, inside the section.
    t = rec.tracks
    assert (t["vx_mps"] > 0).all() and t["vx_mps"].median() > 20
    assert t["x_m"].min() >= 0 and t["x_m"].max() <= 400
    assert (t["lane"] >= 0).all(), "every vehicle is on a lane of its carriageway"
    assert set(t["laneId"]) <= {2, 3, 4, 6, 7, 8}
    # Neighbour ids and headways are filled in (not all zero) and consistent.
    assert (t["precedingId"] > 0).mean() > 0.3 and (t["leftFollowingId"] > 0).any()
    with_pre = t["precedingId"] > 0
    assert (t.loc[with_pre, "dhw"] >= 0).all() and (t.loc[~with_pre, "dhw"] == 0).all()
    assert np.allclose(t.loc[with_pre & (t["dhw"] > 0), "thw"],
                       t.loc[with_pre & (t["dhw"] > 0), "dhw"] / t.loc[with_pre & (t["dhw"] > 0), "vx_mps"],
                       atol=0.02)
    # Meta agrees with the tracks.
    counts = t.groupby("id")["laneId"].apply(lambda s: int((s.diff().fillna(0) != 0).sum()))
    assert (counts == v.loc[counts.index, "numLaneChanges"]).all()


@pytest.mark.slow
@needs_sumo
def test_generated_lane_changes_move_continuously(generated: Path) -> None:
    rec = read_recording(find_recordings(generated)[0])
    assert _assert_continuous_lane_changes(rec.tracks) >= 1, "the seeded scenario has lane changes"


@needs_sumo
def test_generate_rejects_bad_settings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "generate", "--out", str(tmp_path), "--recordings", "0"]) == 2
    assert "--recordings" in capsys.readouterr().err
    assert main(["data", "generate", "--out", str(tmp_path), "--truck-share", "1.5"]) == 2
    assert "truck_share" in capsys.readouterr().err
    assert main(["data", "generate", "--out", str(tmp_path), "--first-id", "0"]) == 2
    assert "--first-id" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_scenario_config_validates() -> None:
    with pytest.raises(ValueError, match="n_lanes"):
        ScenarioConfig(n_lanes=0)
    with pytest.raises(ValueError, match="density"):
        ScenarioConfig(density_veh_per_km_lane=1000.0)
    cfg = ScenarioConfig(n_lanes=2, median_m=4.0)
    assert cfg.upper_markings_m.tolist() == [8.0, 11.75, 15.5]
    assert cfg.lower_markings_m.tolist() == [19.5, 23.25, 27.0]


# ---------------------------------------------------------------------------------
# The shipped sample (no SUMO needed)
# ---------------------------------------------------------------------------------

def test_sample_split_is_disjoint_and_complete() -> None:
    assert TRAIN_IDS and HELDOUT_IDS and not set(TRAIN_IDS) & set(HELDOUT_IDS)
    assert [f.recording_id for f in sample_recordings("train")] == list(TRAIN_IDS)
    assert [f.recording_id for f in sample_recordings("heldout")] == list(HELDOUT_IDS)
    assert [f.recording_id for f in sample_recordings("all")] == sorted(TRAIN_IDS + HELDOUT_IDS)
    assert [f.recording_id for f in find_recordings(SAMPLE_DIR)] == sorted(TRAIN_IDS + HELDOUT_IDS)
    with pytest.raises(ValueError, match="split"):
        sample_recordings("test")  # type: ignore[arg-type]


def test_sample_is_small_enough_to_ship() -> None:
    total = sum(p.stat().st_size for p in SAMPLE_DIR.glob("*.csv.gz"))
    assert total < 15e6, f"the sample is {total / 1e6:.1f} MB"
    assert (SAMPLE_DIR / "README.md").exists()


@pytest.mark.slow
def test_sample_reads_and_looks_like_a_motorway() -> None:
    for files in sample_recordings("all"):
        rec = read_recording(files)
        v, t = rec.vehicles, rec.tracks
        assert rec.frame_rate_hz == 25 and {cw.n_lanes for cw in rec.carriageways.values()} == {3}
        assert len(v) >= 100 and set(v["drivingDirection"]) == {1, 2}
        # Many vehicles cross the whole 1000 m section (ego episodes need ~1000 m).
        assert (v["traveledDistance"] > 900).sum() >= 50
        assert v["numLaneChanges"].sum() >= 10
        _assert_continuous_lane_changes(t)


@needs_sumo
def test_a_section_whose_warm_up_is_not_whole_steps_generates(tmp_path: Path) -> None:
    # (1000 + 450) m / 20 m/s = 72.5 s, half a 0.04 s step: unrounded, two SUMO steps landed in
    # one frame and the writer refused "a vehicle appears twice in one frame".
    cfg = ScenarioConfig(length_m=450.0, duration_s=20.0, density_veh_per_km_lane=8.0)
    assert cfg.warmup_time_s == pytest.approx(72.52)
    assert main(["data", "generate", "--out", str(tmp_path), "--length-m", "450", "--duration-s", "20",
                 "--density-veh-per-km-lane", "8", "--seed", "3"]) == 0
    rec = read_recording(tmp_path, 1)
    assert not rec.tracks.duplicated(["id", "frame"]).any() and rec.carriageways[2].x_extent_m <= 450.0 + 1e-6


@needs_sumo
def test_a_bottleneck_after_the_section_queues_traffic_into_it(tmp_path: Path) -> None:
    free = ScenarioConfig(length_m=300.0, downstream_m=50.0, duration_s=30.0, density_veh_per_km_lane=24.0,
                          warmup_s=150.0)
    from dataclasses import replace

    from sim.data.generate import generate_recording

    speeds = {}
    for name, cfg in (("free", free), ("bottleneck", replace(free, bottleneck_lanes=1))):
        generate_recording(cfg, 1, 4, tmp_path / name)
        rec = read_recording(tmp_path / name, 1)
        assert {cw.n_lanes for cw in rec.carriageways.values()} == {3}  # the section keeps its lanes
        speeds[name] = float(rec.tracks["vx_mps"].abs().median()) * 3.6
    assert speeds["free"] > 80.0 and speeds["bottleneck"] < 40.0, speeds


@needs_sumo
def test_an_on_ramp_adds_an_acceleration_lane_whose_traffic_merges_inside_the_section(tmp_path: Path) -> None:
    from sim.data.generate import generate_recording

    cfg = ScenarioConfig(length_m=300.0, downstream_m=40.0, duration_s=40.0, density_veh_per_km_lane=10.0,
                         upstream_m=600.0, ramp_flow_veh_per_s=0.3)
    generate_recording(cfg, 1, 5, tmp_path)
    rec = read_recording(tmp_path, 1)
    assert {cw.n_lanes for cw in rec.carriageways.values()} == {4}  # 3 lanes + the acceleration lane
    first, last = rec.tracks.groupby("id").first(), rec.tracks.groupby("id").last()
    ramp = first.index[first["lane"] == 3]  # entered the section in the acceleration lane (the rightmost)
    merged = [i for i in ramp if last.loc[i, "lane"] < 3]
    assert len(merged) >= 5, f"{len(merged)} of {len(ramp)} ramp vehicles merged"
    # Ramp traffic enters slower than the main lanes' (the ramp's 80 km/h limit).
    assert first.loc[ramp, "vx_mps"].abs().median() < first.loc[first["lane"] < 3, "vx_mps"].abs().median() - 3.0
    # Nobody jumps sideways across the join (a merging car may wait astride the marking for a gap, so
    # _assert_continuous_lane_changes' "moving sideways around the crossing" does not hold here).
    t = rec.tracks.sort_values(["id", "frame"])
    same = t["id"].diff().to_numpy() == 0
    assert np.abs(t["y_m"].diff().to_numpy())[same].max() < MAX_DY_PER_FRAME_M


def test_an_on_ramp_and_a_bottleneck_cannot_be_combined() -> None:
    with pytest.raises(ValueError, match="on-ramp"):
        ScenarioConfig(ramp_flow_veh_per_s=0.2, bottleneck_lanes=2)
    with pytest.raises(ValueError, match="ramp_flow_veh_per_s"):
        ScenarioConfig(ramp_flow_veh_per_s=1.5)
