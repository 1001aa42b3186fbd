"""Knowledge-base windows: their cutting rule and the arrays the knowledge base keeps.

A window is a vehicle's state at one frame of a recording, the maneuver it took over
the horizon and its future positions; ``training.windows`` cuts them from highD-format
recordings (the rule is in its docstring), ``service.retrieval.kb`` indexes and stores them.

* ``WindowConfig``: spacing and number of the future positions, stride between windows;
* ``Windows``: a set of windows as parallel arrays (raw features, maneuver code, futures
  relative to the current position [m], source recording / vehicle / frame);
* ``MANEUVER_CODES``: the integer code of each maneuver in those arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from client.models import ACTION_ORDER, Action

MANEUVER_CODES: dict[Action, int] = {a: i for i, a in enumerate(ACTION_ORDER)}
"""Integer code of each maneuver in the metadata arrays (index in ``ACTION_ORDER``)."""


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut from recordings."""

    plan_step_s: float = 1.0  # spacing of the future positions [s]
    horizon_steps: int = 3  # number of future positions (the paper's three waypoints)
    stride_frames: int = 10  # one window per vehicle every this many frames (25 Hz: 0.4 s)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.plan_step_s) and self.plan_step_s > 0):
            raise ValueError(f"plan_step_s must be > 0 s, got {self.plan_step_s}")
        if self.horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {self.horizon_steps}")
        if self.stride_frames < 1:
            raise ValueError(f"stride_frames must be >= 1, got {self.stride_frames}")

    def step_frames(self, frame_rate_hz: float) -> int:
        """Plan step in frames; refuses a step that is not a whole number of frames."""
        n = self.plan_step_s * frame_rate_hz
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"plan_step_s={self.plan_step_s} s is not a whole number of frames at "
                             f"{frame_rate_hz:g} Hz; choose a multiple of {1.0 / frame_rate_hz:g} s")
        return int(round(n))


@dataclass(frozen=True)
class Windows:
    """A set of windows as parallel arrays (length n)."""

    raw: np.ndarray  # (n, FEATURE_DIM) float32, un-normalised features
    maneuver: np.ndarray  # (n,) int8, index into ACTION_ORDER
    future_dx_m: np.ndarray  # (n, H) float32
    future_dy_m: np.ndarray  # (n, H) float32
    recording_id: np.ndarray  # (n,) int32
    vehicle_id: np.ndarray  # (n,) int32
    frame: np.ndarray  # (n,) int32

    def __len__(self) -> int:
        return len(self.maneuver)

    def subset(self, idx: np.ndarray) -> Windows:
        return Windows(**{k: v[idx] for k, v in self.__dict__.items()})

    def source(self, i: int) -> str:
        return f"{int(self.recording_id[i])}/{int(self.vehicle_id[i])}/{int(self.frame[i])}"

    def counts(self) -> dict[Action, int]:
        return {a: int(np.sum(self.maneuver == MANEUVER_CODES[a])) for a in ACTION_ORDER}

    @staticmethod
    def concat(parts: Sequence[Windows]) -> Windows:
        if not parts:
            raise ValueError("no windows to concatenate")
        return Windows(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in parts[0].__dict__})
