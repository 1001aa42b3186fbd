"""``DQNPolicy``: the trained Q-network behind ``service.ports.DecisionPolicy``.

Serving evaluates the weights with numpy (``NumpyQNetwork``): for one observation it is
several times faster than a torch forward (``bench/policy.py``), needs no torch thread
settings and is safe to call from many worker threads at once.
"""

from __future__ import annotations

import numpy as np

from client.models import ACTION_ORDER, Action, Observation
from service.policy.checkpoint import CheckpointConfig
from service.policy.encoding import action_mask, encode
from service.policy.network import NumpyQNetwork
from service.policy.shield import check_shield, shield_mask
from service.ports import PolicyDecision


def greedy_index(q: np.ndarray, mask: np.ndarray) -> int:
    """Index of the best valid action (``mask`` True = allowed; LK is always allowed)."""
    return int(np.argmax(np.where(mask, q, -np.inf)))


class DQNPolicy:
    """Greedy masked policy over a Q-network: the paper's RL high-level planner.

    ``shield`` (default: the checkpoint's, ``CheckpointConfig.shield``) masks the lane changes the
    gap rule rejects as well (``service.policy.shield``), as the network was trained with."""

    def __init__(self, net: NumpyQNetwork, version: str, config: CheckpointConfig | None = None,
                 shield: str | None = None) -> None:
        if net.n_actions != len(ACTION_ORDER):
            raise ValueError(f"network has {net.n_actions} outputs, expected {len(ACTION_ORDER)}")
        self.net = net
        self.version = version
        self.config = config
        self.shield = check_shield(shield if shield is not None else config.shield if config else "none")

    def q_values(self, obs: Observation) -> np.ndarray:
        """Raw Q-values in ``ACTION_ORDER``."""
        return self.net(encode(obs))

    def decide(self, obs: Observation) -> PolicyDecision:
        """The greedy action among those whose target lane exists (and the shield allows)."""
        q = self.net(encode(obs))
        mask = action_mask(obs)
        if self.shield != "none":
            mask &= shield_mask(obs, self.shield)
        best = ACTION_ORDER[greedy_index(q, mask)]
        return PolicyDecision(
            action=best,
            q_values={a: float(v) for a, v in zip(ACTION_ORDER, q)},
            masked=tuple(a for a, ok in zip(ACTION_ORDER, mask) if not ok),
        )


__all__ = ["Action", "DQNPolicy", "greedy_index"]
