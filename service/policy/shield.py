"""The gap-rule shield: lane changes the service's gap rule rejects are taken out of the DQN's choice.

Shielding (Alshiekh et al., "Safe Reinforcement Learning via Shielding", AAAI 2018) puts a safety
rule between a learning agent and the world: the agent picks among the actions the rule allows,
while it learns and while it serves. A network trained so (``highwayllm train dqn --shield
gap-rule``) never has to learn the rule's veto from a penalty; its Q-values rank only the actions
the rule leaves, so it changes lanes as soon as the rule allows a change it values. The checkpoint
records its shield (``CheckpointConfig.shield``) and ``DQNPolicy`` applies it, so ``/decide``, ``train
evaluate`` and training all choose from the same actions.

The rule is ``service.safety.gap_acceptance`` with the default ``PlannerConfig`` (gaps, a car
alongside, the 5 s prediction, the phantom follower where the road behind is not in view): the rule
the network was trained under, whatever a deployment configures for ``/safety-check``.
"""

from __future__ import annotations

import numpy as np

from client.models import ACTION_ORDER, Action, Observation
from service.planner.config import PlannerConfig
from service.safety import gap_acceptance, lane_change_under_way

#: The shields a checkpoint may carry: ``none`` (the network alone) or ``gap-rule``.
SHIELDS = ("none", "gap-rule")

_RULE = PlannerConfig()  # the rule /safety-check applies with the service's defaults


def rule_vetoes(obs: Observation, action: Action) -> bool:
    """Whether the service's gap rule rejects starting ``action`` from ``obs`` (False for LK and
    for a change already under way, which the rule checks as an abort, not a start)."""
    if action is Action.LK or lane_change_under_way(obs) is not None:
        return False
    return not gap_acceptance(obs, action, _RULE).ok


def check_shield(name: str) -> str:
    """``name`` if it is one of :data:`SHIELDS`, else ``ValueError`` naming the choices."""
    if name not in SHIELDS:
        raise ValueError(f"unknown shield {name!r}; choose from {', '.join(SHIELDS)}")
    return name


def shield_mask(obs: Observation, shield: str) -> np.ndarray:
    """Boolean mask over ``ACTION_ORDER``: False for the lane changes ``shield`` forbids in ``obs``
    (all True for ``none``; LK is always allowed)."""
    if check_shield(shield) == "none":
        return np.ones(len(ACTION_ORDER), bool)
    return np.array([not rule_vetoes(obs, a) for a in ACTION_ORDER], bool)


__all__ = ["SHIELDS", "check_shield", "rule_vetoes", "shield_mask"]
