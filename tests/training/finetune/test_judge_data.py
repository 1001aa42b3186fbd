"""The judge's data: rollout-labelled windows of closed-loop episodes, statistics and verdict examples."""

from __future__ import annotations

from pathlib import Path

from client.models import Action
from service.llm.prompt_styles import safety_spec
from service.llm.schema import Verdict, parse_judge_answer
from sim.episode import EpisodeConfig
from sim.scenes import LOWER_MARKINGS_3, TrackSpec, build_scene
from training.finetune.judge_data import (
    _balanced,
    build_windows,
    judge_examples,
    observation_of,
    phantom_vetoed,
    read_jsonl,
    statistics,
    write_jsonl,
)

LEFT, MIDDLE, RIGHT = [(a + b) / 2 for a, b in zip(LOWER_MARKINGS_3, LOWER_MARKINGS_3[1:])]


def _recordings(tmp_path: Path) -> dict:
    # A car stays alongside on the left (every LLC unsafe); the right lane is empty (every RLC safe);
    # vehicle 4 is a driver who changes to the right lane.
    rec = build_scene(tmp_path, [TrackSpec(1, 60.0, MIDDLE, 30.0), TrackSpec(2, 60.0, LEFT, 30.0),
                                 TrackSpec(4, 20.0, MIDDLE, 30.0, y_velocity_mps=1.0, n_frames=100)],
                      n_frames=300)
    return {rec.recording_id: rec}


def test_windows_statistics_and_balanced_verdicts(tmp_path: Path) -> None:
    recs = _recordings(tmp_path)
    cfg = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=12.0)
    rows = build_windows(recs, 3, seed=0, config=cfg, proposer=lambda ep, obs: Action.LK, progress=False)
    assert rows and {r["origin"] for r in rows} <= {"dqn", "driver", "alternative"}
    stats = statistics(rows)
    assert stats["windows"] == len(rows) and stats["by_action"]["LLC"]["unsafe"] >= 1
    assert stats["by_action"]["RLC"]["windows"] >= 1
    path = write_jsonl(rows, tmp_path / "labels.jsonl")
    assert read_jsonl(path) == rows

    examples = judge_examples(rows, n_per_class=2, seed=0)
    spec = safety_spec("fast-judge")
    verdicts = [parse_judge_answer(e.answer) for e in examples]
    assert sum(v is not Verdict.SAFE for v in verdicts) == 2 and sum(v is Verdict.SAFE for v in verdicts) <= 2
    for e, v in zip(examples, verdicts):
        assert e.answer_format == "judge" and e.messages[1]["content"].split(".")[0] in ("LLC", "RLC")
        # The car alongside on the left is in the prompt: that is the hazard named.
        if e.messages[1]["content"].startswith("LLC") and "alongside" in e.messages[1]["content"]:
            assert v is Verdict.ALONGSIDE
    unsafe_row = next(r for r in rows if r["unsafe"])
    assert spec.messages(observation_of(unsafe_row), Action(unsafe_row["action"]))[1]["content"].startswith(
        unsafe_row["action"])


def test_labels_from_two_worker_processes_equal_the_sequential_ones(tmp_path: Path) -> None:
    """The shipped DQN proposes (loaded once per worker); the rows, in order, as in one process."""
    from sim.parallel import Parallelism

    recs = _recordings(tmp_path)
    cfg = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=8.0)
    one = build_windows(recs, 2, seed=1, config=cfg, progress=False)
    two = build_windows(recs, 2, seed=1, config=cfg, progress=False, parallel=Parallelism(workers=2))
    assert one and two == one


def test_balanced_hazards_draw_the_rare_ones_whole() -> None:
    import numpy as np

    rare, rarer, common = [10, 11], [12], list(range(10))
    drawn = _balanced([common, rare, rarer], 6, np.random.default_rng(0))
    assert len(drawn) == len(set(drawn)) == 6 and set(rare + rarer) <= set(drawn)
    assert sum(i in common for i in drawn) == 3
    # Fewer than asked when the groups run out; nothing from an empty group.
    assert sorted(_balanced([[1], [], [2, 3]], 10, np.random.default_rng(0))) == [1, 2, 3]


def test_a_phantom_share_draws_the_windows_the_rule_vetoes_for_unseen_traffic(tmp_path: Path) -> None:
    recs = _recordings(tmp_path)
    # Episodes from the section's entry: the right lane's rear is unseen at first (a phantom veto of RLC).
    cfg = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=12.0)
    rows = build_windows(recs, 3, seed=0, config=cfg, proposer=lambda ep, obs: Action.LK, progress=False)
    flagged = [r for r in rows if phantom_vetoed(r)]
    assert flagged and all(observation_of(r).visible_behind_m is not None for r in flagged)
    assert len(flagged) < len(rows)
    n = 4
    # A safe example's maneuver is its lane change: with the source, it names the window (the same
    # window may come from a DQN and a driver episode of the same ego: counted as often).
    safe_flagged = [(f"{r['recording_id']}/{r['ego_id']}/{r['time_s']}", r["action"]) for r in flagged
                    if not r["unsafe"]]
    examples = judge_examples(rows, n_per_class=n, seed=0, style="fast-judge-view", phantom_share=1.0)
    drawn = [e for e in examples
             if parse_judge_answer(e.answer) is Verdict.SAFE and (e.source, e.maneuver.value) in safe_flagged]
    # Share 1: the safe class is drawn from the phantom-vetoed windows first, as many as there are.
    assert safe_flagged and len(drawn) == min(n, len(safe_flagged))
    assert all(" view " in e.messages[1]["content"] for e in drawn)
    # Share 0 is the draw without the option.
    view = "fast-judge-view"
    assert judge_examples(rows, n, 0, view) == judge_examples(rows, n, 0, view, phantom_share=0.0)
