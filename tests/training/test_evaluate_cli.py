"""Evaluation runs every policy on the same episodes; the train/evaluate commands work end to end."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from service.policy import load_policy
from sim.episode import EpisodeConfig
from sim.scenes import dense_traffic_specs, write_scene
from training import policy_cli
from training.evaluate import evaluate, summary

from .conftest import SceneFactory


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    policy_cli.register(p.add_subparsers(dest="command", required=True))
    return p


def test_evaluate_runs_all_policies_on_the_same_episodes(scene: SceneFactory, tmp_path: Path) -> None:
    rec = scene(dense_traffic_specs(24), 25 * 40)
    cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)
    report = evaluate(load_policy(), {1: rec}, n_episodes=3, seed=0, episode_config=cfg, progress=False)
    assert list(report.policies) == ["DQN", "DQN + gap rule", "IDM keep-lane", "IDM + MOBIL"]
    for pr in report.policies.values():
        assert [(m.recording_id, m.ego_id) for m in pr.episodes] == list(report.pairs)
    assert report.policies["IDM keep-lane"].aggregate.stats["lane_changes"].mean == 0.0
    s = summary(report)
    assert s["DQN"]["episodes"] == 3 and "ego_rear_end" in s["DQN"]["collisions_by_kind_per_episode"]
    vs = s["DQN"]["vs_reference"]  # against IDM + MOBIL, episode by episode
    dqn, mobil = (report.policies[n].aggregate.stats["mean_speed_kmh"].mean for n in ("DQN", "IDM + MOBIL"))
    assert vs["policy"] == "IDM + MOBIL" and vs["mean_speed_kmh"]["n"] == 3
    assert vs["mean_speed_kmh"]["mean"] == pytest.approx(dqn - mobil)
    assert set(vs["at_fault_rate_ratio"]) == {"ratio", "ci95_low", "ci95_high"}
    assert "vs_reference" not in s["IDM + MOBIL"]


def test_the_gap_rule_keeps_the_lane_when_the_target_lane_is_taken() -> None:
    from client.models import Action, Slot
    from tests.service.llm.helpers import car, obs
    from training.evaluate import with_gap_rule

    change_left = with_gap_rule(lambda o: Action.LLC)
    assert change_left(obs()) is Action.LLC  # an empty left lane
    assert change_left(obs(surrounding=[car(Slot.LEFT_ALONGSIDE, 0.0, 21.2, 33.0)])) is Action.LK
    assert change_left(obs(lane=0)) is Action.LK  # no lane on the left


@pytest.mark.slow
def test_train_then_evaluate_commands(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = write_scene(tmp_path / "data", dense_traffic_specs(24), 25 * 40)
    out = tmp_path / "run"
    args = _parser().parse_args(["train", "dqn", "--recordings", str(data), "--ids", "1", "--out", str(out),
                                 "--total-steps", "120", "--learning-starts", "60", "--hidden", "16",
                                 "--max-time-s", "8", "--eval-episodes", "2", "--rule-veto-penalty", "5"])
    assert args.handler(args) == 0
    assert "saved the network of step 120" in capsys.readouterr().out
    assert (out / "dqn.pt").is_file() and (out / "training_curve.png").is_file()
    import torch

    config = torch.load(out / "dqn.pt", weights_only=False)["config"]
    assert config["hyperparameters"]["reward"]["rule_veto_penalty"] == 5.0  # the card can say what it was
    assert json.loads((out / "history.json").read_text())
    args = _parser().parse_args(["train", "evaluate", "--episodes", "2", "--checkpoint", str(out / "dqn.pt"),
                                 "--recordings", str(data), "--ids", "1", "--max-time-s", "8",
                                 "--json", str(tmp_path / "eval.json")])
    assert args.handler(args) == 0
    text = capsys.readouterr().out
    assert "IDM + MOBIL" in text and "at-fault" in text
    assert json.loads((tmp_path / "eval.json").read_text())["episodes"] == 2
    args = _parser().parse_args(["train", "evaluate", "--episodes", "2", "--checkpoint", str(out / "dqn.pt"),
                                 "--recordings", str(data), "--ids", "1", "--max-time-s", "8", "--no-baselines",
                                 "--json", str(tmp_path / "dqn_only.json")])
    assert args.handler(args) == 0
    assert list(json.loads((tmp_path / "dqn_only.json").read_text())["policies"]) == ["DQN"]


def test_a_warm_start_with_other_widths_is_refused_naming_the_flag(tmp_path: Path) -> None:
    from service.policy import DEFAULT_CHECKPOINT

    data = write_scene(tmp_path / "data", dense_traffic_specs(12), 25 * 20)
    args = _parser().parse_args(["train", "dqn", "--recordings", str(data), "--ids", "1", "--out", str(tmp_path / "r"),
                                 "--init-checkpoint", str(DEFAULT_CHECKPOINT), "--hidden", "16"])
    with pytest.raises(ValueError, match=r"--init-checkpoint .* --hidden 128 128"):
        args.handler(args)
    args = _parser().parse_args(["train", "dqn", "--recordings", str(data), "--out", str(tmp_path / "r"),
                                 "--init-checkpoint", str(tmp_path / "none.pt")])
    with pytest.raises(ValueError, match="--init-checkpoint: no file"):
        args.handler(args)


def test_bad_cli_values_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="gamma"):
        args = _parser().parse_args(["train", "dqn", "--gamma", "2", "--out", str(tmp_path)])
        args.handler(args)
    with pytest.raises(SystemExit) as exc:  # argparse refuses it, naming the option
        _parser().parse_args(["train", "evaluate", "--episodes", "0"])
    assert exc.value.code == 2


def test_two_worker_processes_give_the_sequential_evaluation(scene: SceneFactory) -> None:
    from sim.parallel import Parallelism

    rec = scene(dense_traffic_specs(24), 25 * 40)
    cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)
    one = evaluate(load_policy(), {1: rec}, n_episodes=4, seed=2, episode_config=cfg, progress=False)
    two = evaluate(load_policy(), {1: rec}, n_episodes=4, seed=2, episode_config=cfg, progress=False,
                   parallel=Parallelism(workers=2))
    for name, pr in one.policies.items():
        assert [json.dumps(m.as_dict(), default=str) for m in two.policies[name].episodes] == \
            [json.dumps(m.as_dict(), default=str) for m in pr.episodes], name
