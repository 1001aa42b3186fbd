"""The shipped samples of the traffic families (sim/data/family_samples): one per family, readable
without SUMO, each with the family's road and ego candidates."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.data.families import FAMILIES
from sim.data.highd import find_recordings, read_recording
from sim.data.sample import pooled_statistics
from sim.data.sumo import ScenarioConfig
from sim.episode import EpisodeConfig
from sim.sampling import candidate_egos

SAMPLES = Path(__file__).resolve().parents[3] / "sim" / "data" / "family_samples"


def test_every_family_ships_a_small_sample() -> None:
    assert sorted(p.name for p in SAMPLES.iterdir() if p.is_dir()) == sorted(FAMILIES)
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*.csv.gz"))
    assert total < 8e6, f"the family samples take {total / 1e6:.1f} MB"


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_a_family_sample_has_its_road_and_ego_candidates(name: str) -> None:
    cfg = ScenarioConfig(**FAMILIES[name].settings)  # type: ignore[arg-type]
    (files,) = find_recordings(SAMPLES / name)
    rec = read_recording(files)
    assert {cw.n_lanes for cw in rec.carriageways.values()} == {cfg.section_lanes}
    assert rec.carriageways[2].x_extent_m == pytest.approx(cfg.length_m, abs=1.0)
    assert len(candidate_egos(rec, EpisodeConfig(min_road_ahead_m=200.0))) >= 10


def _density_veh_per_km_lane(name: str) -> float:
    return pooled_statistics(find_recordings(SAMPLES / name))["density_veh_per_km_lane"]


def test_dense_is_denser_than_free() -> None:
    # With vehicles entering at their maximum speed SUMO delivered ~9.5 veh/km/lane for both;
    # dense enters them at the lane's mean speed (ScenarioConfig.depart_speed).
    assert _density_veh_per_km_lane("dense") > 1.5 * _density_veh_per_km_lane("free")


def test_a_departure_speed_sumo_does_not_know_is_refused() -> None:
    with pytest.raises(ValueError, match="depart_speed"):
        ScenarioConfig(depart_speed="fast")


def test_the_on_ramp_sample_merges_from_its_acceleration_lane() -> None:
    # Four lanes per direction in the section, the rightmost being the ramp's acceleration lane, which ends
    # after the section: vehicles that enter in it leave it inside the section.
    (files,) = find_recordings(SAMPLES / "on-ramp")
    rec = read_recording(files)
    first, last = rec.tracks.groupby("id").first(), rec.tracks.groupby("id").last()
    ramp = first.index[first["lane"] == 3]
    assert sum(last.loc[i, "lane"] < 3 for i in ramp) >= 5
