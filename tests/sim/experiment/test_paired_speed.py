"""A mode's mean speed against the first mode's, paired by episode, and what the difference is put down to."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from client.models import Action
from highwayllm.cli import main as cli_main
from sim.experiment.modes import Mode
from sim.experiment.paired import paired_speed
from sim.experiment.runner import EpisodeResult, ProposalLabel
from sim.metrics import EpisodeMetrics

_METRICS = EpisodeMetrics(recording_id=1, ego_id=0, termination="end_of_road", duration_s=30.0, distance_m=500.0,
                          mean_speed_kmh=60.0, collisions=(), lane_changes=0, min_ttc_s=math.inf,
                          min_thw_s=math.inf, peak_abs_ay_mps2=0.0, peak_abs_ax_mps2=0.0, peak_jerk_mps3=0.0,
                          decisions=30, invalid_actions=0, ticks=750)


def _result(mode: Mode, ego: int, kmh: float, proposals: tuple[tuple[float, bool, bool], ...] = ()) -> EpisodeResult:
    return EpisodeResult(mode, 1, ego, replace(_METRICS, ego_id=ego, mean_speed_kmh=kmh),
                         proposals=[ProposalLabel(t, Action.LLC, unsafe, ran) for t, unsafe, ran in proposals])


def test_the_difference_is_put_down_to_the_label_of_the_first_veto() -> None:
    base, layer = Mode.RL_IDM, Mode.RL_IDM_LLM_SAFETY
    results = [_result(base, e, 80.0) for e in range(4)] + [
        # First veto unsafe (a later safe one does not count), then safe, then none; the last is unchanged.
        _result(layer, 0, 20.0, ((2.0, True, False), (5.0, False, False))),
        _result(layer, 1, 70.0, ((1.0, False, False), (3.0, True, False))),
        _result(layer, 2, 90.0, ((4.0, False, True),)),
        _result(layer, 3, 80.0),
    ]
    p = paired_speed(results, layer, base)
    assert p is not None and p.pairs == 4 and p.differ == 3
    assert p.mean_kmh == pytest.approx((-60 - 10 + 10) / 4)
    assert p.by_cause_kmh == pytest.approx({"unsafe vetoed": -15.0, "safe vetoed": -2.5, "no veto": 2.5})
    assert p.by_cause_episodes == {"unsafe vetoed": 1, "safe vetoed": 1, "no veto": 1}
    lo, hi = p.ci95_kmh
    assert lo < p.mean_kmh < hi
    # Episodes the baseline did not drive are not paired.
    assert paired_speed(results[4:], layer, base) is None


def test_the_experiment_reports_the_paired_difference_of_its_episodes(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    assert cli_main(["experiment", "--modes", "idm,mobil", "--episodes", "4", "--max-time-s", "20",
                     "--no-figures", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    speed = {(r["mode"], r["recording"], r["ego"]): float(r["mean_velocity_kmh"]) for r in rows}
    diffs = [v - speed[("idm", rec, ego)] for (mode, rec, ego), v in speed.items() if mode == "mobil"]
    idm, mobil = json.loads((out / "summary.json").read_text())["modes"]
    assert "paired_speed" not in idm  # the first mode is the baseline
    p = mobil["paired_speed"]
    assert p["baseline"] == "idm" and p["pairs"] == 4
    assert p["mean_kmh"] == pytest.approx(sum(diffs) / 4, abs=0.01)  # episodes.csv rounds to 0.01
    assert p["ci95_low"] <= p["mean_kmh"] <= p["ci95_high"]
    assert "## Mean speed against IDM (keep lane), paired by episode" in (out / "report.md").read_text()
