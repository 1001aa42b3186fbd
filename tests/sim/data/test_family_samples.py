"""The shipped samples of the traffic families (sim/data/family_samples): one per family, readable
without SUMO, each with the family's road and ego candidates."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim.data.families import FAMILIES
from sim.data.highd import find_recordings, read_recording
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
    assert {cw.n_lanes for cw in rec.carriageways.values()} == {cfg.n_lanes}
    assert rec.carriageways[2].x_extent_m == pytest.approx(cfg.length_m, abs=1.0)
    assert len(candidate_egos(rec, EpisodeConfig(min_road_ahead_m=200.0))) >= 10
