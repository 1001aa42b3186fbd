"""Tunables of training, as frozen dataclasses whose field docstrings are the CLI help.

Kept free of torch and the simulator so that ``highwayllm --help`` stays fast.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class DQNConfig:
    """Hyper-parameters of DQN training (the field docstrings are the CLI help)."""

    total_steps: int = 60_000
    """Environment steps (decisions) to train for."""
    seed: int = 0
    """Seed of torch, numpy, the episode pool and exploration."""
    learning_rate: float = 5e-4
    """Adam learning rate."""
    gamma: float = 0.95
    """Discount factor per decision (1 s): an effective horizon of about 20 s."""
    buffer_size: int = 50_000
    """Capacity of the experience-replay buffer [transitions]."""
    batch_size: int = 64
    """Transitions per gradient step."""
    learning_starts: int = 1_000
    """Steps of pure exploration before the first gradient step."""
    train_frequency: int = 2
    """Environment steps between gradient steps."""
    target_update_interval: int = 500
    """Environment steps between copies of the online network into the target network."""
    epsilon_start: float = 1.0
    """Initial exploration rate."""
    epsilon_end: float = 0.05
    """Final exploration rate."""
    exploration_fraction: float = 0.4
    """Fraction of total_steps over which epsilon decays linearly."""
    double_dqn: bool = True
    """Use the Double-DQN target (online argmax, target value)."""
    n_step: int = 3
    """Steps of reward summed before bootstrapping (1: the paper's one-step target; 3 carries a collision back
    to the lane change that caused it)."""
    hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the Q-network."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip."""
    eval_interval: int = 5_000
    """Steps between greedy evaluations on TRAINING-recording episodes (0: none); the best-scoring network is saved."""
    eval_episodes: int = 100
    """Episodes per evaluation during training (seeded, the same list every time)."""
    imitation_weight: float = 0.0
    """Weight of DQfD's large-margin loss towards the teacher's action (imitation_teacher, asked in every state
    the agent visits) added to the TD loss (0: off, pure DQN)."""
    imitation_margin: float = 0.8
    """Margin by which the teacher's action's Q-value must exceed every other action's (DQfD's 0.8)."""
    imitation_teacher: str = "mobil"
    """The teacher: mobil (IDM + MOBIL's action in every state) or mobil-lane-changes (only the lane changes
    MOBIL starts that the service's gap rule accepts)."""
    shield: str = "none"
    """none, or gap-rule: the lane changes the service's gap rule rejects are not the agent's to choose (masked in
    exploration, the greedy choice and the bootstrap target; service.policy.shield), and the checkpoint keeps them
    masked when it serves."""

    def __post_init__(self) -> None:
        positive = ("total_steps", "learning_rate", "buffer_size", "batch_size", "train_frequency",
                    "target_update_interval", "max_grad_norm", "n_step")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"DQNConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"DQNConfig.gamma must be in [0, 1], got {self.gamma}")
        for name in ("epsilon_start", "epsilon_end", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DQNConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.eval_interval < 0 or self.eval_episodes < 1:
            raise ValueError(f"DQNConfig: need eval_interval >= 0 and eval_episodes >= 1, got "
                             f"{self.eval_interval} and {self.eval_episodes}")
        if self.imitation_weight < 0 or self.imitation_margin < 0:
            raise ValueError(f"DQNConfig: need imitation_weight >= 0 and imitation_margin >= 0, got "
                             f"{self.imitation_weight} and {self.imitation_margin}")
        if self.imitation_teacher not in ("mobil", "mobil-lane-changes"):  # training.env.TEACHERS
            raise ValueError(f"DQNConfig.imitation_teacher must be mobil or mobil-lane-changes, got "
                             f"{self.imitation_teacher!r}")
        if self.shield not in ("none", "gap-rule"):  # service.policy.shield.SHIELDS
            raise ValueError(f"DQNConfig.shield must be none or gap-rule, got {self.shield!r}")
        if self.learning_starts < 0:
            raise ValueError(f"DQNConfig.learning_starts must be >= 0, got {self.learning_starts}")
        if not self.hidden or any(h <= 0 for h in self.hidden):
            raise ValueError(f"DQNConfig.hidden must be positive widths, got {self.hidden}")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms (see the module docstring)."""

    target_speed_mps: float = 36.0
    """Speed [m/s] at which the speed reward saturates at speed_weight (130 km/h, IDM's v0)."""
    min_speed_mps: float = 20.0
    """Speed [m/s] at which the speed reward is 0 (72 km/h): the reward is linear in between."""
    speed_weight: float = 1.0
    """Weight of the normalised-speed reward per decision."""
    collision_penalty: float = 200.0
    """Penalty for an ego-at-fault collision (rear-ending, side-swipe, off-road)."""
    rear_ended_penalty: float = 100.0
    """Penalty when a replayed vehicle runs into the ego."""
    lane_change_cost: float = 0.3
    """Cost per lane change started."""
    thw_safe_s: float = 1.0
    """Time headway [s] below which the headway penalty applies."""
    headway_penalty: float = 1.0
    """Penalty at zero time headway, falling linearly to 0 at thw_safe_s."""
    ttc_safe_s: float = 3.0
    """Time-to-collision [s] below which the TTC penalty applies."""
    ttc_penalty: float = 2.0
    """Penalty at zero TTC, falling linearly to 0 at ttc_safe_s."""
    invalid_action_penalty: float = 1.0
    """Penalty for an action the simulator could not carry out (executed as LK)."""
    rule_veto_penalty: float = 0.0
    """Penalty when the policy starts a lane change that the service's gap rule (``service.safety.gap_acceptance``
    with the default ``PlannerConfig``) rejects; the change still runs (0: off)."""

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"RewardConfig.{k} must be finite and >= 0, got {v}")
        if self.target_speed_mps <= self.min_speed_mps or self.thw_safe_s <= 0 or self.ttc_safe_s <= 0:
            raise ValueError("RewardConfig: need target_speed_mps > min_speed_mps, thw_safe_s > 0, ttc_safe_s > 0")
