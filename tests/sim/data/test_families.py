"""Traffic families: named generator settings, applied by `highwayllm data generate --family`."""

from __future__ import annotations

from pathlib import Path

import pytest

from highwayllm.cli import main
from sim.data import generate, sumo
from sim.data.families import FAMILIES
from sim.data.sumo import ScenarioConfig


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_every_family_is_a_valid_scenario(name: str) -> None:
    cfg = ScenarioConfig(**FAMILIES[name].settings)
    for key, value in FAMILIES[name].settings.items():
        assert getattr(cfg, key) == value


def test_a_density_sumo_cannot_insert_is_refused_naming_the_limit() -> None:
    with pytest.raises(ValueError, match="at most 38 veh/km/lane"):
        ScenarioConfig(density_veh_per_km_lane=50.0)


def test_the_cli_applies_the_family_and_explicit_options_win(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    seen: list[ScenarioConfig] = []
    # Stand-ins for SUMO: this test is about which settings reach the generator.
    monkeypatch.setattr(sumo, "sumo_available", lambda: True)
    monkeypatch.setattr(generate, "generate_recordings", lambda cfg, *a, **kw: seen.append(cfg))
    assert main(["data", "generate", "--out", str(tmp_path), "--family", "two-lane"]) == 0
    assert main(["data", "generate", "--out", str(tmp_path), "--family", "two-lane", "--lanes", "4"]) == 0
    assert (seen[0].n_lanes, seen[0].density_veh_per_km_lane) == (2, 16.0)
    assert (seen[1].n_lanes, seen[1].density_veh_per_km_lane) == (4, 16.0)


def test_an_unknown_family_names_the_known_ones(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["data", "generate", "--out", str(tmp_path), "--family", "rush-hour"])
    err = capsys.readouterr().err
    assert "invalid choice: 'rush-hour'" in err and "dense" in err and "congested" in err
