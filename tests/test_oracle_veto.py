"""scripts/oracle_veto.py's perfect judge vetoes exactly the lane changes the rollout labels unsafe."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from client.models import Action, Observation
from sim.episode import EpisodeConfig
from sim.scenes import LOWER_MARKINGS_3, TrackSpec, build_scene

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))  # the script imports its sibling ablation_rows
_spec = importlib.util.spec_from_file_location("oracle_veto", ROOT / "scripts" / "oracle_veto.py")
assert _spec is not None and _spec.loader is not None
oracle_veto = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(oracle_veto)

LEFT, MIDDLE, _ = [(a + b) / 2 for a, b in zip(LOWER_MARKINGS_3, LOWER_MARKINGS_3[1:])]


def test_the_oracle_vetoes_a_lane_change_into_a_car_alongside_and_the_dqn_alone_runs_it(tmp_path: Path) -> None:
    rec = build_scene(tmp_path, [TrackSpec(1, 60.0, MIDDLE, 30.0), TrackSpec(2, 60.0, LEFT, 30.0)], n_frames=150)
    cfg = EpisodeConfig(record_trace=False, stop_on_collision=False, max_time_s=5.0, min_road_ahead_m=0.0)

    def left(obs: Observation) -> Action:  # a policy that always wants the left lane
        return Action.LLC

    alone, counts_alone = oracle_veto.run_arm(lambda obs, a, unsafe: a, {1: rec}, [(1, 1)], cfg, left)
    assert counts_alone["unsafe"] >= 1 and counts_alone["unsafe_ran"] == counts_alone["unsafe"]
    assert counts_alone["vetoed"] == 0 and alone[0].n_collisions >= 1  # it side-swipes the car alongside

    judged = oracle_veto.run_arm(oracle_veto.oracle_action, {1: rec}, [(1, 1)], cfg, left)
    vetoed, counts = judged
    assert counts["unsafe"] >= 1 and counts["vetoed"] == counts["unsafe"] and counts["unsafe_ran"] == 0
    assert counts["safe_vetoed"] == 0 and vetoed[0].n_collisions == 0
