"""The experiment command on the in-process baselines: table, raw data and report."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from highwayllm.cli import main as cli_main
from sim.experiment.modes import Mode
from sim.experiment.table import EGO_AT_FAULT_KINDS


def test_experiment_cli_writes_table_csv_json_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "exp"
    rc = cli_main(["experiment", "--modes", "idm,mobil", "--episodes", "2", "--max-time-s", "20",
                   "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "IDM+MOBIL" in printed and "mean velocity [km/h]" in printed
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [r["mode"] for r in rows] == ["idm", "idm", "mobil", "mobil"]
    # Both modes drive the same seeded episodes.
    assert [(r["recording"], r["ego"]) for r in rows[:2]] == [(r["recording"], r["ego"]) for r in rows[2:]]
    summary = json.loads((out / "summary.json").read_text())
    assert [m["mode"] for m in summary["modes"]] == ["idm", "mobil"]
    for m in summary["modes"]:
        assert 30.0 < m["velocity_kmh"]["mean"] < 200.0
        assert set(EGO_AT_FAULT_KINDS) <= set(m["collisions"])
    # One row per labelled proposal, as many as the summary counts, each with its label.
    proposals = list(csv.DictReader((out / "proposals.csv").open()))
    assert len(proposals) == sum(int(m["shares"].get("proposals_labelled", 0)) for m in summary["modes"])
    assert proposals and {p["label"] for p in proposals} <= {"safe", "unsafe"}
    report = (out / "report.md").read_text()
    assert "## Table I" in report and "figures/modes.png" in report and "figures/episode.gif" in report
    assert (out / "figures" / "modes.png").stat().st_size > 1000
    assert (out / "figures" / "episode.gif").read_bytes()[:3] == b"GIF"


def test_unknown_mode_is_a_clear_cli_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main(["experiment", "--modes", "rl-idm,warp-drive"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "unknown mode(s) ['warp-drive']" in err and Mode.RL_IDM.value in err


def test_service_modes_need_a_reachable_service(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc = cli_main(["experiment", "--modes", "rl-idm", "--episodes", "1", "--service-url", "http://127.0.0.1:9",
                   "--out", str(tmp_path)])
    assert rc == 2
    assert "127.0.0.1:9" in capsys.readouterr().err


def test_parallel_workers_give_the_sequential_results_and_a_rerun_resumes(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    def rows(out: Path) -> list[dict[str, str]]:
        return list(csv.DictReader((out / "episodes.csv").open()))

    common = ["experiment", "--modes", "idm,mobil", "--episodes", "3", "--max-time-s", "15", "--no-figures",
              "--seed", "5"]
    assert cli_main([*common, "--workers", "1", "--out", str(tmp_path / "one")]) == 0
    assert cli_main([*common, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    sequential = rows(tmp_path / "one")
    assert len(sequential) == 6 and rows(tmp_path / "two") == sequential  # episode by episode
    # The same command again finds its finished episodes; --no-resume runs them again.
    with caplog.at_level("INFO", logger="sim.parallel"):
        assert cli_main([*common, "--workers", "2", "--out", str(tmp_path / "two")]) == 0
    assert "resuming: 6 of 6 episodes already finished" in caplog.text
    assert rows(tmp_path / "two") == sequential
    caplog.clear()
    with caplog.at_level("INFO", logger="sim.parallel"):
        assert cli_main([*common, "--workers", "2", "--no-resume", "--out", str(tmp_path / "two")]) == 0
    assert "resuming" not in caplog.text and rows(tmp_path / "two") == sequential


@pytest.mark.parametrize(("argv", "needle"), [
    (["--workers", "0"], "--workers: expected a positive integer, got 0"),
    (["--workers", "two"], "--workers: expected a positive integer, got 'two'"),
])
def test_bad_worker_counts_are_cli_errors(argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli_main(["experiment", "--modes", "idm", *argv])
    assert exc.value.code == 2 and needle in capsys.readouterr().err


def test_an_unreachable_ray_address_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["experiment", "--modes", "idm", "--episodes", "1", "--ray", "127.0.0.1:1",
                   "--out", str(tmp_path)])
    assert rc == 2
    assert "--ray: no Ray cluster answers at 127.0.0.1:1" in capsys.readouterr().err


def test_a_dead_url_in_the_service_list_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli_main(["experiment", "--modes", "rl-idm", "--episodes", "1", "--out", str(tmp_path),
                   "--service-url", "http://127.0.0.1:9,http://127.0.0.1:7"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "planning service at http://127.0.0.1:9 (--service-url, 1 of 2)" in err
