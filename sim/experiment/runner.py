"""Closed-loop experiment: every mode on the same seeded set of held-out episodes.

Lockstep: at each decision tick the episode waits for the driver's answer, so the
results do not depend on machine speed; the latency the client saw is recorded per
call.  The episode set is drawn once (``sim.sampling.sample_episodes``) and reused by every mode.
Episodes are independent tasks (``sim.parallel``): they run here, on a local process pool
or on Ray, each worker with its own client, and give the same results in the same order.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from client.http import HighwayClient
from client.models import Action
from sim.data.highd import Recording
from sim.episode import Episode, EpisodeConfig
from sim.experiment.modes import CallRecord, Decision, Driver, Mode, baseline_driver, service_driver
from sim.journal import Journal
from sim.labels import LabelRule, label_lane_change
from sim.metrics import EpisodeMetrics
from sim.parallel import Parallelism, Spread, run_resumable
from sim.replay import EpisodeReplay, ReplayDecision, ReplayRecorder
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
    replay_episodes: int = 10  # per mode, the first this many episodes get a replay in report.html
    # Label every lane change a mode's policy proposes by counterfactual rollout (sim.labels, 5 s), so
    # that the report can say how many of the lane changes that ran were unsafe and how many of the
    # vetoed ones were safe: the safety layer's confusion matrix in closed loop.
    label_proposals: bool = True


@dataclass
class PlanFrame:
    """A rendered frame at a /plan decision, with the LLM's reason (the paper's Fig. 5)."""

    time_s: float
    image: np.ndarray
    reason: str
    source: str


@dataclass(frozen=True)
class ProposalLabel:
    """A lane change the policy proposed (the DQN's /decide, or a baseline's own choice), its
    rollout label (``sim.labels.label_lane_change``) and whether it ran."""

    time_s: float
    action: Action
    unsafe: bool
    ran: bool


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
    replay: EpisodeReplay | None = None  # the browser replay (sim.replay), for the first episodes
    proposals: list[ProposalLabel] = field(default_factory=list)  # with ExperimentConfig.label_proposals


def changing_direction(episode: Episode) -> Action | None:
    """Direction of the lane change under way, or None."""
    if not episode.lane_change_in_progress:
        return None
    return Action.LLC if episode.target_lane < episode.lane else Action.RLC


def _replay_decision(obs_time_s: float, decision: Decision) -> ReplayDecision:
    """What the viewer shows of one decision: the DQN's action, what ran and why."""
    proposed = decision.proposed
    d = ReplayDecision(obs_time_s, proposed.value, decision.action.value)
    for c in decision.calls:
        if c.endpoint == "plan":
            d.source, d.reason = (c.source.value if c.source else ""), c.reason
            d.waypoints = [(w.x_m, w.y_m) for w in c.waypoints]
        elif c.endpoint == "safety-check":
            d.source, d.reason = (c.source.value if c.source else ""), c.reason
            d.verdict = c.verdict
    return d


def _label_proposal(episode: Episode, obs_time_s: float, decision: Decision) -> ProposalLabel | None:
    """The rollout label of the lane change the policy proposed now (a new one, not a change under
    way, towards a lane that exists); None when it proposed none."""
    proposed = decision.proposed
    if proposed is Action.LK or episode.lane_change_in_progress or proposed not in episode.valid_actions():
        return None
    label = label_lane_change(episode, proposed, LabelRule())
    return ProposalLabel(obs_time_s, proposed, label.unsafe, decision.action is proposed)


def run_episode(episode: Episode, driver: Driver, mode: Mode, renderer: Renderer | None = None,
                gif_every_ticks: int = 0, replay: bool = False, label_proposals: bool = False) -> EpisodeResult:
    """Drive one episode to its end, one decision period at a time.

    With a ``renderer`` (``sim.render.Renderer``) a frame is kept at every decision that
    called /plan, and, when ``gif_every_ticks`` > 0, every that many ticks for a GIF;
    with ``replay``, the scene and the decisions for the browser viewer (``sim.replay``);
    with ``label_proposals``, the rollout label of every lane change the policy proposes.
    """
    result = EpisodeResult(mode, episode.recording_id, episode.ego_id, episode.metrics())
    hooks: list[Callable[[Episode], None]] = []
    recorder = None
    if renderer is not None and gif_every_ticks > 0:
        from sim.render import FrameRecorder

        recorder = FrameRecorder(renderer, every=gif_every_ticks)
        hooks.append(recorder)
    replayer = ReplayRecorder(episode, mode.value) if replay else None
    if replayer is not None:
        hooks.append(replayer)

    def every_hook(ep: Episode) -> None:
        for hook in hooks:
            hook(ep)

    on_tick = every_hook if hooks else None  # None costs nothing per tick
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
        if replayer is not None:
            replayer.replay.decisions.append(_replay_decision(obs.time_s, decision))
        if label_proposals and (lab := _label_proposal(episode, obs.time_s, decision)) is not None:
            result.proposals.append(lab)
        episode.apply(decision.action, decision.waypoints, on_tick=on_tick)
    if recorder is not None:
        result.gif_frames = recorder.frames
    if replayer is not None:
        replayer.replay.termination = episode.termination or ""
        result.replay = replayer.replay
    result.metrics = episode.metrics()  # final
    return result


@dataclass(frozen=True)
class ServiceTarget:
    """The planning service(s) the episodes call; worker ``i`` calls ``urls[i % len(urls)]``."""

    urls: tuple[str, ...]
    api_key: str | None = None
    timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if not self.urls:
            raise ValueError("at least one service URL is needed")

    def client(self, worker: int = 0) -> HighwayClient:
        return HighwayClient(Spread(self.urls)(worker), api_key=self.api_key, timeout=self.timeout_s)


@dataclass(frozen=True)
class EpisodeTask:
    """One episode of one mode; ``gif``: keep its GIF frames; ``replay``: record it for the viewer."""

    mode: Mode
    recording_id: int
    ego_id: int
    gif: bool = False
    replay: bool = False


class _EpisodeRunner:
    """One worker's state: its client, renderer and drivers, reused across its episodes."""

    def __init__(self, recordings: Sequence[Recording], config: ExperimentConfig,
                 service: ServiceTarget | None, index: int) -> None:
        self.by_id = {r.recording_id: r for r in recordings}
        self.config = config
        uses_service = any(m.uses_service for m in config.modes)
        self.client = service.client(index) if service is not None and uses_service else None
        self.renderer: Renderer | None = None
        if config.figures:
            from sim.render import Renderer

            self.renderer = Renderer()
        self.drivers: dict[Mode, Driver] = {}

    def driver(self, mode: Mode) -> Driver:
        if mode not in self.drivers:
            if mode.uses_service:
                assert self.client is not None  # run_experiment refuses service modes without a service
                self.drivers[mode] = service_driver(mode, self.client)
            else:
                self.drivers[mode] = baseline_driver(mode)
        return self.drivers[mode]

    def __call__(self, task: EpisodeTask) -> EpisodeResult:
        episode = Episode(self.by_id[task.recording_id], task.ego_id, self.config.episode)
        res = run_episode(episode, self.driver(task.mode), task.mode, self.renderer,
                          self.config.gif_every_ticks if task.gif else 0, replay=task.replay,
                          label_proposals=self.config.label_proposals)
        if self.config.figures and res.plan_frames:
            res.episode = episode  # a candidate for the report's figures (run_experiment keeps a few)
        return res

    def close(self) -> None:
        if self.client is not None:
            self.client.close()


@dataclass(frozen=True)
class ExperimentWorker:
    """Picklable factory of a worker's episode runner (``sim.parallel.WorkerFactory``)."""

    recordings: tuple[Recording, ...]
    config: ExperimentConfig
    service: ServiceTarget | None

    def __call__(self, index: int) -> _EpisodeRunner:
        return _EpisodeRunner(self.recordings, self.config, self.service, index)


def experiment_tasks(recordings: Sequence[Recording], config: ExperimentConfig) -> list[EpisodeTask]:
    """Every mode on the same seeded episodes, mode by mode; the GIF is of the first episode of
    the LLM-trajectory mode (else of the first mode)."""
    picks = sample_episodes(list(recordings), config.episodes, config.seed, config.episode)
    gif_mode = Mode.RL_LLM_TRAJECTORY if Mode.RL_LLM_TRAJECTORY in config.modes else config.modes[0]
    return [EpisodeTask(mode, rid, ego, gif=config.figures and mode is gif_mode and i == 0,
                        replay=config.figures and i < config.replay_episodes)
            for mode in config.modes for i, (rid, ego) in enumerate(picks)]


def run_experiment(recordings: Sequence[Recording], config: ExperimentConfig,
                   service: ServiceTarget | None, parallel: Parallelism = Parallelism(),
                   journal: Journal[EpisodeResult] | None = None) -> list[EpisodeResult]:
    """Run every mode of ``config`` on the same seeded episodes, in task order.

    ``service`` is required when a service-backed mode is asked for; with a ``journal``,
    finished episodes are saved as they arrive and the ones already there are not re-run.
    """
    if config.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {config.episodes}")
    if any(m.uses_service for m in config.modes) and service is None:
        raise ValueError("service-backed modes need a client (--service-url)")
    tasks = experiment_tasks(recordings, config)
    results = run_resumable(ExperimentWorker(tuple(recordings), config, service), tasks, parallel,
                            journal, desc="episodes")
    kept = 0
    for res in results:  # the first few LLM-trajectory episodes with plans, as the sequential run kept
        if res.episode is not None:
            if kept < KEEP_PLANNED_EPISODES:
                kept += 1
            else:
                res.episode = None
    return results
