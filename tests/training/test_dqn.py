"""A tiny DQN run on the real environment completes, learns something and saves a usable checkpoint."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from client.models import ACTION_ORDER
from service.policy import load_policy
from service.policy.network import QNetwork
from sim.episode import EpisodeConfig
from sim.scenes import dense_traffic_specs
from training.config import DQNConfig
from training.dqn import linear_epsilon, train_dqn
from training.env import HighwayEnv

from .conftest import SceneFactory


def test_epsilon_schedule() -> None:
    cfg = DQNConfig(total_steps=1000, exploration_fraction=0.5, epsilon_start=1.0, epsilon_end=0.1)
    assert linear_epsilon(cfg, 0) == 1.0
    assert linear_epsilon(cfg, 250) == pytest.approx(0.55)
    assert linear_epsilon(cfg, 500) == pytest.approx(0.1)
    assert linear_epsilon(cfg, 999) == pytest.approx(0.1)


@pytest.mark.slow
def test_tiny_training_run_changes_weights_and_saves(scene: SceneFactory, tmp_path: Path) -> None:
    rec = scene(dense_traffic_specs(24), 25 * 40)
    env = HighwayEnv({1: rec}, n_episodes=5, seed=0,
                     episode_config=EpisodeConfig(record_trace=False, max_time_s=15.0, min_road_ahead_m=100.0))
    cfg = DQNConfig(total_steps=300, learning_starts=100, batch_size=32, target_update_interval=50,
                    hidden=(32, 32), seed=1)
    torch.manual_seed(cfg.seed)
    initial = QNetwork(env.obs_dim, env.n_actions, cfg.hidden).state_dict()  # what train_dqn starts from
    result = train_dqn(cfg, env, tmp_path / "run", extra_config={"note": "test"}, progress=False)

    changed = [not torch.equal(initial[k], v) for k, v in result.net.state_dict().items()]
    assert all(changed), "every layer should have been updated by 200 gradient steps"
    assert result.losses and all(np.isfinite(result.losses))
    assert result.history and all("return" in h for h in result.history)
    assert result.plot is not None and result.plot.stat().st_size > 1000
    policy = load_policy(result.checkpoint)
    assert policy.config is not None and policy.config.seed == 1
    assert policy.config.hyperparameters["dqn"]["total_steps"] == 300
    assert policy.config.hyperparameters["note"] == "test"
    obs, _ = env.reset(seed=0)
    with torch.no_grad():
        want = result.net(torch.from_numpy(obs)[None])[0].numpy()
    np.testing.assert_allclose(policy.net(obs), want, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_training_is_seeded(scene: SceneFactory) -> None:
    rec = scene(dense_traffic_specs(12), 25 * 30)
    ep_cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)
    cfg = DQNConfig(total_steps=150, learning_starts=50, batch_size=16, hidden=(16,), seed=3)
    nets = [train_dqn(cfg, HighwayEnv({1: rec}, n_episodes=3, seed=3, episode_config=ep_cfg),
                      progress=False).net for _ in range(2)]
    for k, v in nets[0].state_dict().items():
        torch.testing.assert_close(v, nets[1].state_dict()[k])


def _tiny_env(scene: SceneFactory) -> HighwayEnv:
    rec = scene(dense_traffic_specs(12), 25 * 30)
    return HighwayEnv({1: rec}, n_episodes=3, seed=0,
                      episode_config=EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0))


def _scripted_evaluator(scores: list[float], seen: list[dict[str, torch.Tensor]]):  # noqa: ANN202
    """An evaluator that answers ``scores`` in turn and keeps a copy of every network it saw."""
    answers = iter(scores)

    def evaluator(net: QNetwork) -> dict[str, float]:
        seen.append({k: v.clone() for k, v in net.state_dict().items()})
        return {"score": next(answers), "mean_speed_kmh": 100.0, "at_fault_per_episode": 0.0}

    return evaluator


@pytest.mark.slow
def test_the_best_evaluated_network_is_kept(scene: SceneFactory) -> None:
    env = _tiny_env(scene)
    cfg = DQNConfig(total_steps=200, learning_starts=20, batch_size=16, hidden=(16,), eval_interval=50, seed=0)
    seen: list[dict[str, torch.Tensor]] = []
    # The second evaluation (step 100) is the best.
    result = train_dqn(cfg, env, progress=False, evaluator=_scripted_evaluator([1.0, 5.0, 2.0, 0.0], seen))
    assert [e["step"] for e in result.evaluations] == [50, 100, 150, 200]
    assert result.best_step == 100
    for k, v in result.net.state_dict().items():
        torch.testing.assert_close(v, seen[1][k])
    assert not torch.equal(seen[1]["net.0.weight"], seen[3]["net.0.weight"])


def test_n_step_returns() -> None:
    from training.dqn import NStepReturns

    acc = NStepReturns(3, 0.5)
    o = [np.full(2, i, np.float32) for i in range(4)]
    assert acc.push(o[0], 0, 1.0, False) == [] and acc.push(o[1], 1, 2.0, False) == []
    (t,) = acc.push(o[2], 2, 4.0, False)  # 1 + 0.5*2 + 0.25*4
    assert t[1:] == (0, 3.0, 0.125, -1)
    out = acc.push(o[3], 0, 8.0, True)  # episode over: flush 2 + 0.5*4 + 0.25*8, 4 + 0.5*8, 8
    assert [x[1:] for x in out] == [(1, 6.0, 0.125, -1), (2, 8.0, 0.25, -1), (0, 8.0, 0.5, -1)]
    assert not acc.pending
    one = NStepReturns(1, 0.9)
    assert [x[1:] for x in one.push(o[0], 2, 1.5, False, label=1)] == [(2, 1.5, 0.9, 1)]


def test_margin_loss_is_zero_only_when_the_teachers_action_leads_by_the_margin() -> None:
    from training.dqn import _loss

    class Fixed(QNetwork):
        def __init__(self, q: list[list[float]]) -> None:
            super().__init__(2, 3, (4,))
            self.q = torch.nn.Parameter(torch.tensor(q))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.q

    def loss(q: list[list[float]], teacher: list[int], weight: float = 1.0) -> float:
        net = Fixed(q)
        n = len(q)
        taken = torch.tensor([t if t >= 0 else 0 for t in teacher])
        # Rewards equal to the taken action's value with no bootstrap: the TD part is zero.
        batch = (torch.zeros(n, 2), taken, net.q.detach().gather(1, taken[:, None]).squeeze(1),
                 torch.zeros(n, 2), torch.ones(n), torch.ones(n, 3, dtype=torch.bool), torch.ones(n),
                 torch.tensor(teacher))
        cfg = DQNConfig(imitation_weight=weight, imitation_margin=0.8)
        return float(_loss(cfg, net, net, batch).detach())

    assert loss([[2.0, 1.0, 1.1]], [0]) == pytest.approx(0.0)  # leads by 0.9 >= 0.8
    assert loss([[2.0, 1.5, 1.1]], [0]) == pytest.approx(0.3)  # 1.5 + 0.8 - 2.0
    assert loss([[2.0, 1.5, 1.1]], [1]) == pytest.approx(1.3)  # 2.0 + 0.8 - 1.5
    assert loss([[2.0, 1.5, 1.1]], [1], weight=0.5) == pytest.approx(0.65)
    assert loss([[2.0, 1.5, 1.1], [0.0, 3.0, 0.0]], [-1, 0]) == pytest.approx(3.8)  # no teacher: no term
    assert loss([[2.0, 1.5, 1.1]], [1], weight=0.0) == pytest.approx(0.0)


@pytest.mark.slow
def test_imitation_makes_the_greedy_policy_follow_the_teacher(scene: SceneFactory) -> None:
    """A teacher that changes lanes whenever it can (which the reward alone does not favour, every
    change costs): with the imitation term the greedy network does what it says; without, not."""
    from client.models import ACTION_ORDER, Action

    def eager(obs) -> Action:  # noqa: ANN001 - an Observation
        return Action.LLC if obs.lanes.ego_lane > 0 else Action.RLC

    rec = scene(dense_traffic_specs(12), 25 * 30)
    ep_cfg = EpisodeConfig(record_trace=False, max_time_s=10.0, min_road_ahead_m=100.0)

    def agreement(weight: float) -> float:
        env = HighwayEnv({1: rec}, n_episodes=3, seed=0, episode_config=ep_cfg, teacher=eager)
        cfg = DQNConfig(total_steps=400, learning_starts=50, batch_size=32, hidden=(32,), seed=0,
                        imitation_weight=weight)
        net = train_dqn(cfg, env, progress=False).net
        hits = total = 0
        for pair in env.pool:
            obs, info = env.reset(pair=pair)
            if info["teacher_action"] == ACTION_ORDER.index(Action.LK):
                continue
            with torch.no_grad():
                q = net(torch.from_numpy(obs)[None])[0].numpy()
            mask = info["action_mask"]
            hits += int(np.flatnonzero(mask)[np.argmax(q[mask])] == info["teacher_action"])
            total += 1
        assert total > 0
        return hits / total

    assert agreement(5.0) == 1.0
    assert agreement(0.0) < 1.0


@pytest.mark.slow
def test_a_warm_start_begins_from_the_given_network_and_keeps_it_when_nothing_beats_it(scene: SceneFactory) -> None:
    env = _tiny_env(scene)
    cfg = DQNConfig(total_steps=100, learning_starts=20, batch_size=16, hidden=(16,), eval_interval=50, seed=0)
    torch.manual_seed(7)
    init = QNetwork(env.obs_dim, env.n_actions, (16,))
    seen: list[dict[str, torch.Tensor]] = []
    # init's own evaluation (step 0) is the best.
    result = train_dqn(cfg, env, progress=False, evaluator=_scripted_evaluator([5.0, 1.0, 2.0], seen), init=init)
    assert [e["step"] for e in result.evaluations] == [0, 50, 100] and result.best_step == 0
    for k, v in init.state_dict().items():
        torch.testing.assert_close(seen[0][k], v)  # the first evaluation is of init itself
        torch.testing.assert_close(result.net.state_dict()[k], v)
    assert not torch.equal(seen[2]["net.0.weight"], init.state_dict()["net.0.weight"])  # it did train


@pytest.mark.slow
def test_behind_the_shield_training_never_starts_a_lane_change_the_gap_rule_rejects(
        scene: SceneFactory, tmp_path: Path) -> None:
    from service.policy.shield import rule_vetoes

    rec = scene(dense_traffic_specs(24), 25 * 40)
    env = HighwayEnv({1: rec}, n_episodes=5, seed=0, shield="gap-rule",
                     episode_config=EpisodeConfig(record_trace=False, max_time_s=15.0, min_road_ahead_m=100.0))
    chosen: list[bool] = []  # per step: did the agent start a lane change the rule rejects?
    step = env.step

    def watched(action):  # noqa: ANN001, ANN202 - HighwayEnv.step's own signature
        assert env._obs is not None
        chosen.append(rule_vetoes(env._obs, ACTION_ORDER[int(action)]))
        return step(action)

    env.step = watched  # type: ignore[method-assign]
    cfg = DQNConfig(total_steps=300, learning_starts=100, batch_size=32, hidden=(16,), seed=1, shield="gap-rule")
    result = train_dqn(cfg, env, tmp_path / "run", progress=False)  # exploration picks at random for 100+ steps
    assert len(chosen) == 300 and not any(chosen)
    assert load_policy(result.checkpoint).shield == "gap-rule"
    with pytest.raises(ValueError, match="shield is 'none' but the environment masks with 'gap-rule'"):
        train_dqn(DQNConfig(total_steps=10, hidden=(16,)), env, progress=False)
