"""training.gym_env: the replay simulator as a registered Gymnasium environment; the SB3 example."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from client.models import ACTION_ORDER, Action
from training.gym_env import ENV_ID, ReplayHighwayEnv

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def env() -> ReplayHighwayEnv:
    made = gym.make(ENV_ID, render_mode="rgb_array")
    assert isinstance(made.unwrapped, ReplayHighwayEnv)
    return made.unwrapped


def test_check_env_passes(env: ReplayHighwayEnv) -> None:
    check_env(env, skip_render_check=False)


def test_the_module_prefix_registers_the_id() -> None:
    made = gym.make(f"training.gym_env:{ENV_ID}")
    assert made.action_space == gym.spaces.Discrete(len(ACTION_ORDER))
    assert made.observation_space.shape == made.reset(seed=0)[0].shape


def test_a_seed_picks_the_episode_and_options_name_one(env: ReplayHighwayEnv) -> None:
    a, ia = env.reset(seed=7)
    b, ib = env.reset(seed=7)
    assert ia["episode_id"] == ib["episode_id"] and np.array_equal(a, b)
    other = next(p for p in env.pool if p != ia["episode_id"])
    _, io = env.reset(options={"episode": other})
    assert io["episode_id"] == other
    with pytest.raises(ValueError, match="not in the pool"):
        env.reset(options={"episode": (999, 1)})


def test_steps_report_collision_kinds_masks_and_the_episode(env: ReplayHighwayEnv) -> None:
    obs, info = env.reset(seed=3)
    assert info["action_mask"].dtype == bool and info["action_mask"][ACTION_ORDER.index(Action.LK)]
    lk = ACTION_ORDER.index(Action.LK)
    done = False
    steps = 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(lk)
        assert env.observation_space.contains(obs) and isinstance(reward, float)
        assert isinstance(info["collisions"], list) and isinstance(info["at_fault"], bool)
        assert set(info["reward_terms"]) >= {"speed", "collision"}
        done = terminated or truncated
        steps += 1
    assert info["episode"]["length"] == steps and info["termination"]
    with pytest.raises(ValueError, match="action must be an integer"):
        env.reset(seed=3)
        env.step(7)


def test_the_shield_option_masks_what_the_gap_rule_rejects() -> None:
    from service.policy.shield import rule_vetoes

    shielded = ReplayHighwayEnv(shield="gap-rule")
    masked = 0
    for seed in range(5):  # a few episodes' first decisions: the phantom follower makes the rule veto some
        _, info = shielded.reset(seed=seed)
        vetoed = [rule_vetoes(info["observation"], a) for a in ACTION_ORDER]
        assert not any(m and v for m, v in zip(info["action_mask"], vetoed))
        masked += sum(vetoed)
    assert masked > 0
    with pytest.raises(ValueError, match="unknown shield"):
        ReplayHighwayEnv(shield="rules")


def test_render_is_an_rgb_frame(env: ReplayHighwayEnv) -> None:
    env.reset(seed=1)
    frame = env.render()
    assert frame is not None and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # a scene, not a blank
    with pytest.raises(ValueError, match="render_mode"):
        ReplayHighwayEnv(render_mode="human")


@pytest.mark.slow
def test_the_sb3_example_trains_and_compares_on_held_out_episodes() -> None:
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "sb3_dqn.py"), "--steps", "300",
                        "--eval-episodes", "3"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "trained SB3 DQN for 300 steps" in p.stdout
    for name in ("SB3 DQN (300 steps)", "shipped DQN", "IDM + MOBIL"):
        assert name in p.stdout, p.stdout
