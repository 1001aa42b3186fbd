"""The training environment: reward terms and termination behave as its docstring says."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from client.models import ACTION_ORDER, Action, Observation
from service.policy.encoding import OBS_DIM, encode
from sim.collisions import Collision, CollisionKind
from sim.episode import EpisodeConfig
from sim.scenes import TrackSpec
from training.config import RewardConfig
from training.env import HighwayEnv, reward_terms, rule_vetoes

from .conftest import LANE_Y, SceneFactory

CFG = EpisodeConfig(record_trace=False, max_time_s=20.0, min_road_ahead_m=100.0)
IDX = {a: i for i, a in enumerate(ACTION_ORDER)}


def _outcome(**kw: object) -> SimpleNamespace:
    base = dict(collisions=(), invalid_action=False, lane_change_started=False, mean_speed_mps=28.0,
                min_ttc_s=float("inf"), min_thw_s=float("inf"))
    return SimpleNamespace(**{**base, **kw})


def test_reward_terms_as_documented() -> None:
    r = RewardConfig()
    assert reward_terms(_outcome(), r) == pytest.approx(
        {"speed": 0.5, "collision": 0.0, "lane_change": 0.0, "headway": 0.0, "ttc": 0.0, "invalid": 0.0,
         "rule_veto": 0.0})
    assert reward_terms(_outcome(mean_speed_mps=50.0), r)["speed"] == 1.0  # saturates
    assert reward_terms(_outcome(mean_speed_mps=10.0), r)["speed"] == 0.0
    t = reward_terms(_outcome(min_thw_s=0.5, min_ttc_s=1.5, lane_change_started=True, invalid_action=True), r)
    assert t["headway"] == pytest.approx(-0.5 * r.headway_penalty)
    assert t["ttc"] == pytest.approx(-0.5 * r.ttc_penalty)
    assert t["lane_change"] == -r.lane_change_cost and t["invalid"] == -r.invalid_action_penalty
    hit = Collision(CollisionKind.EGO_REAR_END, 3, 1.0)
    hit_from_behind = Collision(CollisionKind.REAR_ENDED, 4, 1.0)
    assert reward_terms(_outcome(collisions=(hit,)), r)["collision"] == -r.collision_penalty
    assert reward_terms(_outcome(collisions=(hit_from_behind,)), r)["collision"] == -r.rear_ended_penalty
    # both at once: the at-fault penalty only, not the sum
    assert reward_terms(_outcome(collisions=(hit, hit_from_behind)), r)["collision"] == -r.collision_penalty
    # a replayed car's cut-in costs what it did when it counted at fault (the checkpoints' training)
    cut_in = Collision(CollisionKind.CUT_IN, 5, 1.0)
    assert reward_terms(_outcome(collisions=(cut_in,)), r)["collision"] == -r.collision_penalty


def test_free_road_is_truncated_not_terminated(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    obs, info = env.reset(seed=0)
    assert obs.shape == (OBS_DIM,) and info["action_mask"].all()
    steps, total = 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(IDX[Action.LK])
        steps += 1
        total += reward
        assert np.all(np.abs(obs) <= 1.0)
        terms = info["reward_terms"]
        assert reward == pytest.approx(sum(terms.values()))
        assert terms["speed"] == pytest.approx(np.clip((info["outcome"].mean_speed_mps - 20.0) / 16.0, 0.0, 1.0))
        assert {k: v for k, v in terms.items() if k != "speed"} == dict.fromkeys(
            ("collision", "lane_change", "headway", "ttc", "invalid", "rule_veto"), 0.0)
        if terminated or truncated:
            break
    assert truncated and not terminated
    assert info["termination"] in ("end_of_road", "time_limit")
    assert info["episode"]["return"] == pytest.approx(total)
    assert info["episode"]["collision"] == 0.0 and info["episode"]["length"] == steps
    with pytest.raises(RuntimeError, match="reset"):
        env.step(IDX[Action.LK])


def test_collision_terminates_with_the_penalty(scene: SceneFactory) -> None:
    # A stopped vehicle 40 m ahead of an ego at 30 m/s: IDM's 5 m/s2 cannot stop in time.
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 60.0, LANE_Y[1], 0.001)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    env.reset()
    for _ in range(10):
        _, reward, terminated, truncated, info = env.step(IDX[Action.LK])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["termination"] == "collision"
    assert info["reward_terms"]["collision"] == -RewardConfig().collision_penalty
    assert info["episode"]["at_fault"] == 1.0


def test_rear_ended_has_its_own_penalty(scene: SceneFactory) -> None:
    # A replayed car at 45 m/s behind the ego does not react: it runs into it.
    rec = scene([TrackSpec(1, 60.0, LANE_Y[1], 25.0), TrackSpec(2, 20.0, LANE_Y[1], 45.0)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    env.reset()
    for _ in range(10):
        _, _, terminated, truncated, info = env.step(IDX[Action.LK])
        if terminated or truncated:
            break
    assert terminated and info["reward_terms"]["collision"] == -RewardConfig().rear_ended_penalty
    assert info["episode"]["at_fault"] == 0.0


def test_lane_change_cost_and_invalid_action(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[0], 30.0)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    _, info = env.reset()
    assert not info["action_mask"][IDX[Action.LLC]] and info["action_mask"][IDX[Action.RLC]]
    _, _, _, _, info = env.step(IDX[Action.LLC])  # leftmost lane: no lane to the left
    assert info["reward_terms"]["invalid"] == -RewardConfig().invalid_action_penalty
    assert info["reward_terms"]["lane_change"] == 0.0
    _, _, _, _, info = env.step(Action.RLC)
    assert info["reward_terms"]["lane_change"] == -RewardConfig().lane_change_cost
    assert info["reward_terms"]["invalid"] == 0.0


def test_a_lane_change_the_gap_rule_rejects_costs_the_rule_veto_penalty(scene: SceneFactory) -> None:
    r = RewardConfig(rule_veto_penalty=5.0)
    # Lane 1, far enough into the section for the rear to be in view (no phantom follower); a car
    # alongside in the right lane (lane 2), the left lane (0) empty.
    rec = scene([TrackSpec(1, 150.0, LANE_Y[1], 30.0), TrackSpec(2, 151.0, LANE_Y[2], 30.0)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG, reward=r)
    _, info = env.reset()
    assert rule_vetoes(info["observation"], Action.RLC) and not rule_vetoes(info["observation"], Action.LLC)
    _, _, _, _, info = env.step(Action.RLC)  # runs all the same: the penalty is the only difference
    assert info["outcome"].lane_change_started and info["reward_terms"]["rule_veto"] == -5.0
    env.reset()
    _, _, _, _, info = env.step(Action.LLC)  # the empty lane passes
    assert info["outcome"].lane_change_started and info["reward_terms"]["rule_veto"] == 0.0
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)  # off by default
    env.reset()
    assert env.step(Action.RLC)[4]["reward_terms"]["rule_veto"] == 0.0


def test_sim_and_wire_observations_encode_identically(scene: SceneFactory) -> None:
    rec = scene([TrackSpec(1, 20.0, LANE_Y[1], 30.0), TrackSpec(2, 70.0, LANE_Y[1], 25.0),
                 TrackSpec(3, 0.0, LANE_Y[0], 35.0), TrackSpec(4, 22.0, LANE_Y[2], 29.0)], 25 * 30)
    env = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    vec, info = env.reset()
    sim_obs: Observation = info["observation"]
    assert len(sim_obs.surrounding) == 3
    wire_obs = Observation.model_validate_json(sim_obs.model_dump_json())  # what /decide receives
    np.testing.assert_array_equal(vec, encode(wire_obs))


def test_reset_draws_from_the_seeded_pool(scene: SceneFactory) -> None:
    specs = [TrackSpec(i, 20.0 + 15.0 * i, LANE_Y[i % 3], 30.0) for i in range(1, 7)]
    rec = scene(specs, 25 * 30)
    a = HighwayEnv({1: rec}, n_episodes=20, seed=5, episode_config=CFG)
    b = HighwayEnv({1: rec}, n_episodes=20, seed=5, episode_config=CFG)
    assert a.pool == b.pool
    drawn_a = [(a.reset(seed=9 if i == 0 else None), a.current)[1] for i in range(5)]
    drawn_b = [(b.reset(seed=9 if i == 0 else None), b.current)[1] for i in range(5)]
    assert drawn_a == drawn_b
    every = HighwayEnv({1: rec}, episode_config=CFG)  # default: every candidate ego
    assert sorted(e for _, e in every.pool) == list(range(1, 7))
    with pytest.raises(ValueError, match="not given"):
        HighwayEnv({1: rec}, pool=[(2, 1)], episode_config=CFG)


def test_the_teachers_action_is_in_info_and_lk_where_it_is_not_valid(scene: SceneFactory) -> None:
    from sim.scenes import dense_traffic_specs

    rec = scene(dense_traffic_specs(12), 25 * 30)
    cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)
    left = HighwayEnv({1: rec}, n_episodes=3, seed=0, episode_config=cfg, teacher=lambda obs: Action.LLC)
    seen = set()
    for pair in left.pool:
        _, info = left.reset(pair=pair)
        want = Action.LLC if info["action_mask"][ACTION_ORDER.index(Action.LLC)] else Action.LK
        assert info["teacher_action"] == ACTION_ORDER.index(want)
        seen.add(want)
        _, _, _, _, info = left.step(Action.LK)
        assert "teacher_action" in info
    assert Action.LLC in seen
    _, info = HighwayEnv({1: rec}, n_episodes=3, seed=0, episode_config=cfg).reset()
    assert "teacher_action" not in info


def test_teachers_by_name_and_a_teacher_without_an_opinion(scene: SceneFactory) -> None:
    from sim.scenes import dense_traffic_specs
    from training.config import DQNConfig
    from training.env import TEACHERS, teacher_by_name

    for name in TEACHERS:  # every teacher the environment knows, the config accepts
        DQNConfig(imitation_teacher=name)
        assert callable(teacher_by_name(name))
    with pytest.raises(ValueError, match="mobil-lane-changes"):
        teacher_by_name("mobi")
    with pytest.raises(ValueError, match="imitation_teacher"):
        DQNConfig(imitation_teacher="mobi")
    rec = scene(dense_traffic_specs(12), 25 * 30)
    cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)
    env = HighwayEnv({1: rec}, n_episodes=3, seed=0, episode_config=cfg, teacher=teacher_by_name("mobil-lane-changes"))
    labels = set()
    for pair in env.pool:
        _, info = env.reset(pair=pair)
        for _ in range(5):
            labels.add(info["teacher_action"])
            _, _, terminated, truncated, info = env.step(Action.LK)
            if terminated or truncated:
                break
    assert -1 in labels and IDX[Action.LK] not in labels  # no opinion, never "keep the lane"


def test_behind_the_gap_rule_shield_a_rejected_lane_change_is_not_a_valid_action(scene: SceneFactory) -> None:
    # The scene above: a car alongside on the right, the left lane empty.
    rec = scene([TrackSpec(1, 150.0, LANE_Y[1], 30.0), TrackSpec(2, 151.0, LANE_Y[2], 30.0)], 25 * 30)
    plain = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG)
    shielded = HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG, shield="gap-rule")
    _, info = plain.reset()
    assert info["action_mask"].all()
    _, info = shielded.reset()
    assert info["action_mask"].tolist() == [a is not Action.RLC for a in ACTION_ORDER]
    with pytest.raises(ValueError, match="unknown shield 'rules'; choose from none, gap-rule"):
        HighwayEnv({1: rec}, pool=[(1, 1)], episode_config=CFG, shield="rules")
