"""Deep Q-learning (Mnih et al. 2013/2015) of the LLC / RLC / LK policy, CleanRL-style.

One readable function, :func:`train_dqn`: epsilon-greedy exploration among the valid
actions, an experience-replay buffer, a target network refreshed every
``target_update_interval`` steps, Adam on the Huber TD loss, and, by default, the
Double-DQN target (van Hasselt et al. 2016: the online network picks a', the target
network values it), which curbs the max-operator's over-estimation. The paper's target
is ``r + gamma * max_a' Q(s', a'; theta^-)``; ``--no-double-dqn`` trains exactly that.

With ``n_step`` > 1 the target sums n discounted rewards before bootstrapping (Sutton
1988; one of Rainbow's parts), which carries a collision's penalty back to the lane
change that caused it a few decisions earlier (the shipped policy uses n = 3;
``--n-step 1`` is the paper's one-step target).

Invalid actions (a lane change towards a lane that does not exist) are never sampled
nor bootstrapped from: exploration draws among the valid actions, the greedy choice and
the target's max/argmax run over the valid actions of s' only (same mask as serving).

With ``imitation_weight`` > 0 the TD loss gains DQfD's large-margin term (Hester et al. 2018,
eq. 2): ``max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)``, with ``l`` = ``imitation_margin`` for
every ``a`` but the teacher's ``a_E``, on every sampled transition whose state carries a
teacher's action (``info["teacher_action"]``, which ``training.env.HighwayEnv`` gives when
built with a teacher such as IDM + MOBIL). The greedy policy then follows the teacher unless
the TD values, learned from the agent's own experience, say another action is worth more.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from service.policy.checkpoint import CheckpointConfig, save_checkpoint
from service.policy.network import QNetwork
from training.config import DQNConfig

log = logging.getLogger(__name__)


class TrainEnv(Protocol):
    """What DQN needs from an environment (``training.env.HighwayEnv`` is one)."""

    obs_dim: int
    n_actions: int

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]: ...


class ReplayBuffer:
    """Fixed-size ring buffer of transitions, with the valid-action mask of s'."""

    def __init__(self, capacity: int, obs_dim: int, n_actions: int, rng: np.random.Generator) -> None:
        self.capacity = capacity
        self.rng = rng
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros(capacity, np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, np.float32)
        self.next_mask = np.ones((capacity, n_actions), bool)
        self.discount = np.zeros(capacity, np.float32)  # gamma ** (steps summed into the reward)
        self.teacher = np.full(capacity, -1, np.int64)  # the teacher's action at obs, -1: none
        self.pos = 0
        self.size = 0

    def add(self, obs: np.ndarray, action: int, reward: float, next_obs: np.ndarray,
            terminated: bool, next_mask: np.ndarray, discount: float, teacher: int = -1) -> None:
        i = self.pos
        self.obs[i], self.actions[i], self.rewards[i] = obs, action, reward
        self.next_obs[i], self.terminated[i], self.next_mask[i] = next_obs, float(terminated), next_mask
        self.discount[i], self.teacher[i] = discount, teacher
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, n: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, self.size, n)
        return (torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx]),
                torch.from_numpy(self.rewards[idx]), torch.from_numpy(self.next_obs[idx]),
                torch.from_numpy(self.terminated[idx]), torch.from_numpy(self.next_mask[idx]),
                torch.from_numpy(self.discount[idx]), torch.from_numpy(self.teacher[idx]))


class NStepReturns:
    """Turns (s, a, r, label) per step into n-step transitions (s, a, sum_k gamma^k r_k, gamma^m, label).

    ``push`` returns the transitions whose n-step return is complete; they all bootstrap
    from the state reached after this step.  At the end of an episode every pending step
    is emitted with its shorter sum (m < n rewards, discount gamma^m).  ``label`` travels
    with its step's state unchanged (the teacher's action there, -1 for none).
    """

    def __init__(self, n: int, gamma: float) -> None:
        if n < 1:
            raise ValueError(f"n_step must be >= 1, got {n}")
        self.n, self.gamma = n, gamma
        self.pending: deque[tuple[np.ndarray, int, float, int]] = deque()

    def push(self, obs: np.ndarray, action: int, reward: float, episode_over: bool, label: int = -1
             ) -> list[tuple[np.ndarray, int, float, float, int]]:
        self.pending.append((obs, action, reward, label))
        out = []
        while self.pending and (len(self.pending) == self.n or episode_over):
            o, a, _, lab = self.pending[0]
            ret = sum(self.gamma ** k * r for k, (_, _, r, _) in enumerate(self.pending))
            out.append((o, a, float(ret), self.gamma ** len(self.pending), lab))
            self.pending.popleft()
        return out


def linear_epsilon(cfg: DQNConfig, step: int) -> float:
    """Exploration rate at ``step``: linear from start to end over the exploration fraction."""
    span = max(1.0, cfg.exploration_fraction * cfg.total_steps)
    frac = min(1.0, step / span)
    return cfg.epsilon_start + frac * (cfg.epsilon_end - cfg.epsilon_start)


@dataclass
class TrainResult:
    """What a training run produced."""

    net: QNetwork
    history: list[dict[str, float]] = field(default_factory=list)  # one row per finished episode
    wall_time_s: float = 0.0
    checkpoint: Path | None = None
    plot: Path | None = None
    losses: list[float] = field(default_factory=list)
    evaluations: list[dict[str, float]] = field(default_factory=list)  # step, score and figures
    best_step: int | None = None  # step of the saved network when evaluations ran


def _loss(cfg: DQNConfig, q_net: QNetwork, target_net: QNetwork,
          batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """Huber TD loss, plus ``imitation_weight`` x the large-margin loss where a teacher's action is known."""
    obs, actions, rewards, next_obs, terminated, next_mask, discount, teacher = batch
    with torch.no_grad():
        q_next_target = target_net(next_obs).masked_fill(~next_mask, -torch.inf)
        if cfg.double_dqn:
            a_next = q_net(next_obs).masked_fill(~next_mask, -torch.inf).argmax(dim=1, keepdim=True)
            v_next = q_next_target.gather(1, a_next).squeeze(1)
        else:
            v_next = q_next_target.max(dim=1).values
        target = rewards + discount * (1.0 - terminated) * v_next
    q_all = q_net(obs)
    loss = F.smooth_l1_loss(q_all.gather(1, actions[:, None]).squeeze(1), target)
    known = teacher >= 0
    if cfg.imitation_weight > 0 and bool(known.any()):
        q_t, a_e = q_all[known], teacher[known][:, None]
        # Invalid actions take part in the max too: pushing their values down is harmless, every
        # decision and target masks them.
        plus = (q_t + cfg.imitation_margin).scatter(1, a_e, q_t.gather(1, a_e))
        loss = loss + cfg.imitation_weight * (plus.max(dim=1).values - q_t.gather(1, a_e).squeeze(1)).mean()
    return loss


def _teacher_action(info: dict[str, Any]) -> int:
    return int(info.get("teacher_action", -1))


def train_dqn(cfg: DQNConfig, env: TrainEnv, out_dir: Path | None = None, *,
              extra_config: dict[str, Any] | None = None, progress: bool = True,
              on_episode: Callable[[dict[str, float]], None] | None = None,
              evaluator: Callable[[QNetwork], dict[str, float]] | None = None,
              init: QNetwork | None = None) -> TrainResult:
    """Train a Q-network on ``env``; with ``out_dir``, write ``dqn.pt`` and ``training_curve.png``.

    ``extra_config`` (e.g. the reward and episode settings) is stored in the checkpoint
    beside the hyper-parameters. Episode summaries come from ``info["episode"]`` at the
    end of each episode.  With an ``evaluator`` (greedy figures of a network, with a
    ``score``: higher is better) and ``cfg.eval_interval`` > 0, the network is evaluated
    every ``eval_interval`` steps and at the end, and the best-scoring one is returned
    and saved (model selection on training recordings; DQN's greedy policy is noisy
    from one target update to the next).  With ``init`` (a network of ``cfg.hidden``'s widths)
    training starts from its weights instead of random ones (a warm start: fine-tuning a
    checkpoint), and the first evaluation is of ``init`` itself, so that a fine-tuning that only
    makes it worse returns it unchanged.
    """
    env_shield = getattr(env, "shield", "none")  # an environment without one masks nothing extra
    if env_shield != cfg.shield:  # the checkpoint records the shield it trained behind
        raise ValueError(f"DQNConfig.shield is {cfg.shield!r} but the environment masks with {env_shield!r}")
    torch.set_num_threads(1)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    q_net = QNetwork(env.obs_dim, env.n_actions, cfg.hidden)
    if init is not None:
        q_net.load_state_dict(init.state_dict())  # a size mismatch raises, naming the layer
    target_net = QNetwork(env.obs_dim, env.n_actions, cfg.hidden)
    target_net.load_state_dict(q_net.state_dict())
    optimiser = torch.optim.Adam(q_net.parameters(), lr=cfg.learning_rate)
    buffer = ReplayBuffer(cfg.buffer_size, env.obs_dim, env.n_actions, rng)
    result = TrainResult(net=q_net)

    nstep = NStepReturns(cfg.n_step, cfg.gamma)
    t0 = time.perf_counter()
    obs, info = env.reset(seed=cfg.seed)
    mask, teacher = np.asarray(info["action_mask"], bool), _teacher_action(info)
    best_score, best_state = -np.inf, None

    def run_evaluation(at_step: int) -> None:
        nonlocal best_score, best_state
        q_net.eval()
        assert evaluator is not None  # run only when evaluating (below)
        figures = {"step": float(at_step), **evaluator(q_net)}
        q_net.train()
        result.evaluations.append(figures)
        log.info("evaluation at step %d: %s", at_step, {k: round(v, 3) for k, v in figures.items()})
        if figures["score"] > best_score:
            best_score, result.best_step = figures["score"], at_step
            best_state = {k: v.detach().clone() for k, v in q_net.state_dict().items()}

    evaluating = evaluator is not None and cfg.eval_interval > 0
    if evaluating and init is not None:
        run_evaluation(0)
    bar = tqdm(range(cfg.total_steps), desc="dqn", unit="step", disable=not progress, mininterval=2.0)
    for step in bar:
        eps = linear_epsilon(cfg, step)
        valid = np.flatnonzero(mask)
        if rng.random() < eps:
            action = int(rng.choice(valid))  # explore among valid actions only
        else:
            with torch.no_grad():
                q = q_net(torch.from_numpy(obs)[None])[0].numpy()
            action = int(valid[np.argmax(q[valid])])
        next_obs, reward, terminated, truncated, info = env.step(action)
        next_mask = np.asarray(info["action_mask"], bool)
        # Truncation (time limit, end of the road) is not a terminal state: bootstrap it.
        for o, a, ret, discount, lab in nstep.push(obs, action, reward, terminated or truncated, teacher):
            buffer.add(o, a, ret, next_obs, terminated, next_mask, discount, lab)
        obs, mask, teacher = next_obs, next_mask, _teacher_action(info)
        if terminated or truncated:
            ep = {"step": float(step + 1), "epsilon": eps, **info.get("episode", {})}
            result.history.append(ep)
            if on_episode is not None:
                on_episode(ep)
            recent = result.history[-50:]
            bar.set_postfix(ret=f"{np.mean([h.get('return', 0.0) for h in recent]):.1f}",
                            kmh=f"{np.mean([h.get('mean_speed_mps', 0.0) for h in recent]) * 3.6:.0f}",
                            coll=f"{np.mean([h.get('collision', 0.0) for h in recent]):.2f}",
                            eps=f"{eps:.2f}", refresh=False)
            obs, info = env.reset()
            mask, teacher = np.asarray(info["action_mask"], bool), _teacher_action(info)

        if step >= cfg.learning_starts and step % cfg.train_frequency == 0 and buffer.size > 0:
            loss = _loss(cfg, q_net, target_net, buffer.sample(cfg.batch_size))
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(q_net.parameters(), cfg.max_grad_norm)
            optimiser.step()
            if step % 100 == 0:
                result.losses.append(loss.item())
        if step % cfg.target_update_interval == 0:
            target_net.load_state_dict(q_net.state_dict())
        if evaluating and step > cfg.learning_starts and (step + 1) % cfg.eval_interval == 0:
            run_evaluation(step + 1)
    bar.close()
    if evaluating and (not result.evaluations or result.evaluations[-1]["step"] != cfg.total_steps):
        run_evaluation(cfg.total_steps)
    if best_state is not None:
        q_net.load_state_dict(best_state)
    result.wall_time_s = time.perf_counter() - t0
    q_net.eval()

    if out_dir is not None:
        out_dir = Path(out_dir)
        hp = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(cfg).items()}
        ckpt_cfg = CheckpointConfig(
            hidden=cfg.hidden, seed=cfg.seed, shield=cfg.shield, hyperparameters={"dqn": hp, **(extra_config or {})},
            training={"steps": cfg.total_steps, "episodes": len(result.history),
                      "wall_time_s": round(result.wall_time_s, 1), "torch": str(torch.__version__),
                      "selected_step": result.best_step, "evaluations": result.evaluations})
        result.checkpoint = save_checkpoint(out_dir / "dqn.pt", q_net, ckpt_cfg)
        if result.history:
            result.plot = plot_training_curve(result.history, out_dir / "training_curve.png",
                                              result.evaluations, result.best_step)
    return result


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    n = max(1, min(n, len(x)))
    c = np.cumsum(np.insert(x, 0, 0.0))
    head = c[1:n] / np.arange(1, n)  # shorter windows at the start
    return np.concatenate([head, (c[n:] - c[:-n]) / n])


def plot_training_curve(history: list[dict[str, float]], path: Path,
                        evaluations: list[dict[str, float]] | None = None, best_step: int | None = None) -> Path:
    """PNG of episode return, mean speed [km/h] and collision rate against training steps
    (raw + moving mean), with the greedy evaluations (if any) marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([h["step"] for h in history])
    rets = np.array([h.get("return", np.nan) for h in history])
    kmh = np.array([h.get("mean_speed_mps", np.nan) for h in history]) * 3.6
    coll = np.array([h.get("collision", np.nan) for h in history])
    n = max(1, len(history) // 30)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for ax, y, label in ((axes[0], rets, "episode return"), (axes[1], kmh, "mean speed [km/h]"),
                         (axes[2], coll, "collision rate")):
        if label != "collision rate":
            ax.plot(steps, y, ".", alpha=0.25, ms=3)
        ax.plot(steps, _moving_average(y, n), "-", lw=2, label=f"moving mean ({n} episodes)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    if evaluations:
        es = [e["step"] for e in evaluations]
        axes[1].plot(es, [e["mean_speed_kmh"] for e in evaluations], "o-", color="C3", label="greedy evaluation")
        axes[2].plot(es, [e["at_fault_per_episode"] for e in evaluations], "o-", color="C3",
                     label="greedy: at-fault / episode")
        for ax in axes[1:]:
            if best_step is not None:
                ax.axvline(best_step, color="C3", ls=":", lw=1)
            ax.legend(loc="lower right")
    axes[-1].set_xlabel("training step (decisions, 1 per decision period)")
    fig.suptitle("DQN training curve")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
