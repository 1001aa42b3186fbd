"""Live SUMO (sim.live_sumo, `highwayllm sim live`): the ego in a running SUMO motorway whose
traffic reacts, driven in process and through the real service over HTTP."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from highwayllm.cli import main as cli_main
from sim.data.sumo import ScenarioConfig, sumo_available
from sim.experiment.modes import Mode, baseline_driver
from sim.live_sumo import LiveConfig, run_live_episode
from tests.e2e.service import running_service

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not sumo_available(), reason="eclipse-sumo not installed")]
SHORT = LiveConfig(scenario=ScenarioConfig(duration_s=30.0), max_time_s=15.0)


def test_an_episode_drives_and_repeats_for_its_seed() -> None:
    a = run_live_episode(baseline_driver(Mode.MOBIL), Mode.MOBIL, SHORT, seed=4)
    m = a.metrics
    assert m.termination in ("time_limit", "end_of_road") and m.decisions >= 10
    assert 50.0 < m.mean_speed_kmh < 200.0 and m.distance_m > 200.0
    assert m.ticks == round(m.duration_s / 0.04) and m.min_thw_s > 0
    b = run_live_episode(baseline_driver(Mode.MOBIL), Mode.MOBIL, SHORT, seed=4)
    assert json.dumps(b.metrics.as_dict(), default=str) == json.dumps(m.as_dict(), default=str)


def test_the_trajectory_mode_is_refused() -> None:
    with pytest.raises(ValueError, match="cannot drive in live SUMO"):
        run_live_episode(baseline_driver(Mode.MOBIL), Mode.RL_LLM_TRAJECTORY, SHORT, seed=0)


@pytest.fixture(scope="module")
def service_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with running_service(tmp_path_factory.mktemp("kb"), {"HIGHWAYLLM_LLM_BACKEND": "none",
                                                         "HIGHWAYLLM_CACHE_ENABLED": "false"}) as url:
        yield url


def test_the_service_drives_in_live_sumo(service_url: str, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "live"
    assert cli_main(["sim", "live", "--modes", "rl-idm,idm", "--episodes", "1", "--max-time-s", "12",
                     "--service-url", service_url, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "Live SUMO" in printed and "RL+IDM" in printed
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [r["mode"] for r in rows] == ["rl-idm", "idm"]
    summary = json.loads((out / "summary.json").read_text())
    rl = next(m for m in summary["modes"] if m["mode"] == "rl-idm")
    assert 50.0 < rl["velocity_kmh"]["mean"] < 200.0


def test_unsupported_modes_are_a_cli_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main(["sim", "live", "--modes", "rl-llm-trajectory"])
    assert exc.value.code == 2 and "unsupported mode(s) ['rl-llm-trajectory']" in capsys.readouterr().err
