"""An episode as data a browser can replay: the scene every few ticks, and every decision.

``ReplayRecorder`` is an ``on_tick`` hook of ``Episode.apply`` that keeps, every
``every`` ticks, the ego's position and the traffic within ``radius_m`` of it; the
experiment runner adds each decision (the DQN's action, what ran, the safety verdict,
the LLM's waypoints and reason). ``EpisodeReplay.to_json`` is what the HTML viewer
(``sim.experiment.viewer``) embeds: positions in the road frame [m], rounded to 1 cm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sim.episode import Episode


@dataclass
class ReplayDecision:
    """One decision of the episode."""

    time_s: float
    action: str  # the DQN's meta-action
    executed: str  # what ran (after the safety check)
    verdict: str = ""  # "agree" | "veto" | "fast path" | "" (no safety check)
    source: str = ""  # who answered /plan or /safety-check (llm, fallback, rule ...)
    reason: str = ""
    waypoints: list[tuple[float, float]] = field(default_factory=list)  # (x, y) [m]


@dataclass
class EpisodeReplay:
    """Scene samples and decisions of one episode."""

    mode: str
    recording_id: int
    ego_id: int
    markings_y_m: list[float]
    ego_size_m: tuple[float, float]  # (length, width)
    road_end_m: float
    dt_s: float  # between two samples [s]
    times_s: list[float] = field(default_factory=list)
    ego_xy_m: list[tuple[float, float]] = field(default_factory=list)
    traffic: list[list[tuple[int, float, float]]] = field(default_factory=list)  # per sample: (id, x, y)
    sizes_m: dict[int, tuple[float, float]] = field(default_factory=dict)  # vehicle id -> (length, width)
    decisions: list[ReplayDecision] = field(default_factory=list)
    termination: str = ""

    def to_json(self) -> dict[str, Any]:
        r = lambda v: round(float(v), 2)  # noqa: E731 - cm are plenty on screen
        return {
            "mode": self.mode, "recording_id": self.recording_id, "ego_id": self.ego_id,
            "markings_y_m": [r(m) for m in self.markings_y_m], "ego_size_m": [r(v) for v in self.ego_size_m],
            "road_end_m": r(self.road_end_m), "dt_s": self.dt_s, "termination": self.termination,
            "t": [r(t) for t in self.times_s], "ego": [[r(x), r(y)] for x, y in self.ego_xy_m],
            "traffic": [[[i, r(x), r(y)] for i, x, y in sample] for sample in self.traffic],
            "sizes": {str(i): [r(a), r(b)] for i, (a, b) in self.sizes_m.items()},
            "decisions": [{"t": r(d.time_s), "action": d.action, "executed": d.executed, "verdict": d.verdict,
                           "source": d.source, "reason": d.reason,
                           "waypoints": [[r(x), r(y)] for x, y in d.waypoints]} for d in self.decisions],
        }


class ReplayRecorder:
    """``on_tick`` hook: samples the scene every ``every`` ticks (5 at 25 Hz: 5 per second)."""

    def __init__(self, episode: Episode, mode: str, every: int = 5, radius_m: float = 150.0) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.radius_m = radius_m
        ego = episode.ego
        self.replay = EpisodeReplay(mode=mode, recording_id=int(episode.recording_id), ego_id=int(episode.ego_id),
                                    markings_y_m=list(episode.road.markings_y_m),
                                    ego_size_m=(float(ego.length_m), float(ego.width_m)),
                                    road_end_m=float(episode.road_end_m), dt_s=every * float(episode.dt_s))
        self(episode, force=True)  # the first scene, before any tick

    def __call__(self, episode: Episode, force: bool = False) -> None:
        if not force and episode.tick % self.every:
            return
        ego = episode.ego
        tr = episode.traffic()
        near = np.flatnonzero(np.abs(tr.x_m - ego.x_m) < self.radius_m)
        rp = self.replay
        rp.times_s.append(float(episode.time_s))
        rp.ego_xy_m.append((float(ego.x_m), float(ego.y_m)))
        sample = []
        for j in near:
            vid = int(tr.ids[j])
            sample.append((vid, float(tr.x_m[j]), float(tr.y_m[j])))
            if vid not in rp.sizes_m:
                rp.sizes_m[vid] = (float(tr.length_m[j]), float(tr.width_m[j]))
        rp.traffic.append(sample)
