"""Closed-loop experiment: every mode on the same seeded set of held-out episodes.

Lockstep: at each decision tick the episode waits for the driver's answer, so the
results do not depend on machine speed; the latency the client saw is recorded per
call.  The episode set is drawn once (``sim.sampling.sample_episodes``) and reused by every mode.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from client.http import HighwayClient
from client.models import Action
from sim.data.highd import Recording
from sim.episode import Episode, EpisodeConfig
from sim.experiment.modes import CallRecord, Driver, Mode, baseline_driver, service_driver
from sim.metrics import EpisodeMetrics
from sim.sampling import sample_episodes

if TYPE_CHECKING:
    from sim.render import Renderer

log = logging.getLogger(__name__)

#: Episodes of the LLM-trajectory mode kept whole (with their plans) for the figures.
KEEP_PLANNED_EPISODES = 3


@dataclass(frozen=True)
class ExperimentConfig:
    """What to run."""

    modes: tuple[Mode, ...] = (Mode.RL_IDM, Mode.RL_LLM_TRAJECTORY, Mode.RL_IDM_LLM_SAFETY,
                               Mode.IDM, Mode.MOBIL)
    episodes: int = 10  # per mode, the same episodes for every mode
    seed: int = 0
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    figures: bool = True  # keep frames and episodes for the report's figures
    gif_every_ticks: int = 5  # one GIF frame every this many ticks (5 at 25 Hz = 5 fps real time)


@dataclass
class PlanFrame:
    """A rendered frame at a /plan decision, with the LLM's reason (the paper's Fig. 5)."""

    time_s: float
    image: np.ndarray
    reason: str
    source: str


@dataclass
class EpisodeResult:
    """One episode of one mode."""

    mode: Mode
    recording_id: int
    ego_id: int
    metrics: EpisodeMetrics
    decision_latency_ms: list[float] = field(default_factory=list)
    calls: list[CallRecord] = field(default_factory=list)
    plan_frames: list[PlanFrame] = field(default_factory=list)
    gif_frames: list[np.ndarray] = field(default_factory=list)
    episode: Episode | None = None  # kept only for figure episodes


def changing_direction(episode: Episode) -> Action | None:
    """Direction of the lane change under way, or None."""
    if not episode.lane_change_in_progress:
        return None
    return Action.LLC if episode.target_lane < episode.lane else Action.RLC


def run_episode(episode: Episode, driver: Driver, mode: Mode, renderer: Renderer | None = None,
                gif_every_ticks: int = 0) -> EpisodeResult:
    """Drive one episode to its end, one decision period at a time.

    With a ``renderer`` (``sim.render.Renderer``) a frame is kept at every decision that
    called /plan, and, when ``gif_every_ticks`` > 0, every that many ticks for a GIF.
    """
    result = EpisodeResult(mode, episode.recording_id, episode.ego_id, episode.metrics())
    recorder = None
    if renderer is not None and gif_every_ticks > 0:
        from sim.render import FrameRecorder

        recorder = FrameRecorder(renderer, every=gif_every_ticks)
    while not episode.done:
        obs = episode.observe()
        decision = driver(obs, changing_direction(episode))
        result.calls.extend(decision.calls)
        result.decision_latency_ms.append(decision.latency_ms)
        if renderer is not None:
            for c in decision.calls:
                if c.endpoint == "plan":
                    image = renderer.frame(episode, c.waypoints)
                    result.plan_frames.append(PlanFrame(obs.time_s, image, c.reason,
                                                        c.source.value if c.source else ""))
        episode.apply(decision.action, decision.waypoints, on_tick=recorder)
    if recorder is not None:
        result.gif_frames = recorder.frames
    result.metrics = episode.metrics()  # final
    return result


def run_experiment(recordings: Sequence[Recording], config: ExperimentConfig,
                   client: HighwayClient | None) -> list[EpisodeResult]:
    """Run every mode of ``config`` on the same seeded episodes.

    ``client`` is required when a service-backed mode is asked for.
    """
    if config.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {config.episodes}")
    if any(m.uses_service for m in config.modes) and client is None:
        raise ValueError("service-backed modes need a client (--service-url)")
    by_id = {r.recording_id: r for r in recordings}
    picks = sample_episodes(list(recordings), config.episodes, config.seed, config.episode)
    renderer = None
    if config.figures:
        from sim.render import Renderer

        renderer = Renderer()
    # The GIF shows the first episode of the LLM-trajectory mode (else of the first mode).
    gif_mode = Mode.RL_LLM_TRAJECTORY if Mode.RL_LLM_TRAJECTORY in config.modes else config.modes[0]
    results: list[EpisodeResult] = []
    kept = 0
    with tqdm(total=len(picks) * len(config.modes), desc="episodes", unit="ep") as bar:
        for mode in config.modes:
            if mode.uses_service:
                assert client is not None  # refused above
                driver = service_driver(mode, client)
            else:
                driver = baseline_driver(mode)
            for i, (rid, ego_id) in enumerate(picks):
                bar.set_postfix_str(f"{mode.value} rec {rid} ego {ego_id}")
                episode = Episode(by_id[rid], ego_id, config.episode)
                gif = config.gif_every_ticks if (mode is gif_mode and i == 0) else 0
                res = run_episode(episode, driver, mode, renderer if config.figures else None, gif)
                if config.figures and res.plan_frames and kept < KEEP_PLANNED_EPISODES:
                    res.episode = episode
                    kept += 1
                results.append(res)
                bar.update()
    return results
