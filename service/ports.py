"""The seams between the service's parts: what the app needs from each of them.

The HTTP layer (``service.app`` and its routes) depends only on these protocols and
value types; ``service.policy`` (the DQN), ``service.retrieval`` (features, FAISS,
cache) and ``service.llm`` / ``service.planner`` / ``service.safety`` implement them.
Tests swap implementations through ``app.dependency_overrides``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from client.models import Action, Observation


@dataclass(frozen=True)
class PolicyDecision:
    """A decision of the meta-action policy."""

    action: Action
    q_values: dict[Action, float]
    masked: tuple[Action, ...] = ()  # actions ruled out (target lane does not exist, or the policy's shield)


@runtime_checkable
class DecisionPolicy(Protocol):
    """Chooses LLC / RLC / LK from an observation (the paper's RL high-level planner)."""

    version: str

    def decide(self, obs: Observation) -> PolicyDecision: ...


@dataclass(frozen=True)
class Neighbour:
    """One retrieved knowledge-base window: what a human did from a similar state."""

    distance: float  # squared L2 in normalised feature space
    maneuver: Action  # what the driver did over the horizon
    future_dx_m: tuple[float, ...]  # x offsets [m] at t = k * plan_step_s, k = 1..3
    future_dy_m: tuple[float, ...]  # y offsets [m] at the same times
    source: str  # "recording/vehicle/frame"
    # The window's own state, for prompts: ego (vx, vy, ax, ay) [m/s, m/s2] and gaps.
    state: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Retriever(Protocol):
    """Vectorises a state and finds the most similar past windows (FAISS, L2)."""

    version: str  # knowledge-base version (config hash); part of every cache key
    plan_step_s: float  # spacing of the stored future positions [s]
    horizon_steps: int  # future positions per neighbour

    def features(self, obs: Observation) -> np.ndarray:
        """Normalised float32 feature vector of shape (dim,)."""
        ...

    def search(self, features: np.ndarray, k: int = 3, maneuver: Action | None = None) -> list[Neighbour]:
        """The k nearest windows, optionally only windows of one maneuver."""
        ...
