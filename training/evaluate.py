"""Closed-loop evaluation of the DQN beside the rule-based baselines, on the same episodes.

Every policy drives the same seeded list of (recording, ego) episodes of the held-out
recordings (``sample_episodes(recordings, n, seed, config)``); the simulator carries the
actions out (IDM longitudinal, PID lateral) and ``sim.metrics`` aggregates.

Collisions are split as the replay world requires: replayed cars do not
react, so ``rear_ended`` (a recorded car drives into the ego) and ``cut_in`` (a recorded
car changes lanes into the side of an ego keeping its lane) are reported apart from
the *ego-at-fault* kinds: ``ego_rear_end``, ``side_swipe`` and ``off_road``
(``sim.collisions``).  A side contact during the ego's own lane change stays the ego's.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm.auto import tqdm

from client.models import Action, Observation
from service.ports import DecisionPolicy
from sim.collisions import CollisionKind
from sim.data.highd import Recording
from sim.episode import Episode, EpisodeConfig
from sim.metrics import AggregateMetrics, EpisodeMetrics, PairedDifference, Stat, aggregate
from sim.parallel import Parallelism, run_resumable
from sim.sampling import sample_episodes

if TYPE_CHECKING:
    from service.planner.config import PlannerConfig
    from service.policy.network import QNetwork

log = logging.getLogger(__name__)

ActionFn = Callable[[Observation], Action]

#: The robustness target's reference policy (issue: at-fault collisions per 100 km at most its, at
#: least its mean speed): every other policy is compared with it, episode by episode.
REFERENCE = "IDM + MOBIL"


@dataclass(frozen=True)
class PolicyReport:
    """One policy's figures over the evaluation episodes."""

    name: str
    aggregate: AggregateMetrics
    episodes: tuple[EpisodeMetrics, ...]
    wall_time_s: float  # the sum of its episodes' wall times [s]

    @property
    def at_fault_per_episode(self) -> Stat:
        return self.aggregate.stats["at_fault_collisions"]


@dataclass(frozen=True)
class EvaluationReport:
    """All policies on the same episodes."""

    pairs: tuple[tuple[int, int], ...]  # (recording_id, ego_id) in order
    seed: int
    recordings: tuple[int, ...]
    policies: dict[str, PolicyReport] = field(default_factory=dict)
    model_version: str = ""
    episode_config: EpisodeConfig = field(default_factory=EpisodeConfig)


def run_episode(recording: Recording, ego_id: int, act: ActionFn, config: EpisodeConfig) -> EpisodeMetrics:
    """Drive one episode to its end with ``act`` choosing each decision's meta-action."""
    ep = Episode(recording, ego_id, config)
    while not ep.done:
        ep.apply(act(ep.observe()))
    return ep.metrics()


def run_policy(name: str, act: ActionFn, recordings: Mapping[int, Recording],
               pairs: Sequence[tuple[int, int]], config: EpisodeConfig, progress: bool = True) -> PolicyReport:
    """Run ``act`` on every episode of ``pairs``, in this process."""
    t0 = time.perf_counter()
    ms = [run_episode(recordings[r], e, act, config)
          for r, e in tqdm(pairs, desc=name, unit="ep", disable=not progress, leave=False)]
    return PolicyReport(name, aggregate(ms), tuple(ms), time.perf_counter() - t0)


def baselines() -> dict[str, ActionFn]:
    """The in-process rule-based baselines of ``sim.policies``."""
    from sim.policies import IDMKeepLane, MobilPolicy

    return {"IDM keep-lane": IDMKeepLane(), REFERENCE: MobilPolicy()}


def with_gap_rule(act: ActionFn, cfg: PlannerConfig | None = None) -> ActionFn:
    """``act`` behind the service's deterministic safety layer (``service.safety.safety_check``
    without an LLM, what ``/safety-check`` does with backend none): a lane change starts only when
    the gap rule passes, and one under way is aborted when its target lane fails it again."""
    from service.planner.config import PlannerConfig
    from service.safety import safety_check

    rule = cfg or PlannerConfig()

    def shielded(obs: Observation) -> Action:
        return safety_check(obs, act(obs), None, rule).executed_action

    return shielded


def policies(policy: DecisionPolicy, include_baselines: bool = True) -> dict[str, ActionFn]:
    """The evaluated policies by name: the DQN first, then the DQN behind the gap rule and the baselines."""
    def dqn(obs: Observation) -> Action:
        return policy.decide(obs).action

    acts: dict[str, ActionFn] = {"DQN": dqn}
    if include_baselines:
        acts["DQN + gap rule"] = with_gap_rule(dqn)
        acts.update(baselines())
    return acts


#: One evaluation episode: (policy name, recording id, ego id).
EvalTask = tuple[str, int, int]


@dataclass(frozen=True)
class EvaluationWorker:
    """Picklable factory of a worker that drives evaluation episodes (``sim.parallel``);
    a task's result is its metrics and its wall time [s]."""

    recordings: tuple[Recording, ...]
    config: EpisodeConfig
    policy: DecisionPolicy
    include_baselines: bool = True

    def __call__(self, index: int) -> Callable[[EvalTask], tuple[EpisodeMetrics, float]]:
        by_id = {r.recording_id: r for r in self.recordings}
        acts = policies(self.policy, self.include_baselines)

        def run(task: EvalTask) -> tuple[EpisodeMetrics, float]:
            name, rid, ego = task
            t0 = time.perf_counter()
            return run_episode(by_id[rid], ego, acts[name], self.config), time.perf_counter() - t0

        return run


def evaluate(policy: DecisionPolicy, recordings: Mapping[int, Recording], *, n_episodes: int = 100,
             seed: int = 1234, episode_config: EpisodeConfig | None = None,
             include_baselines: bool = True, progress: bool = True,
             parallel: Parallelism = Parallelism()) -> EvaluationReport:
    """The DQN (and the baselines) on ``n_episodes`` seeded episodes of ``recordings``.

    A policy's ``wall_time_s`` is the sum of its episodes' wall times (with parallel workers,
    more than the elapsed time)."""
    cfg = episode_config or EpisodeConfig()
    pairs = tuple((int(r), int(e)) for r, e in sample_episodes(list(recordings.values()), n_episodes, seed, cfg))
    if not pairs:
        raise ValueError("no candidate ego vehicles in the evaluation recordings")
    names = list(policies(policy, include_baselines))
    report = EvaluationReport(pairs=pairs, seed=seed, recordings=tuple(sorted(recordings)),
                              model_version=policy.version, episode_config=cfg)
    tasks: list[EvalTask] = [(name, r, e) for name in names for r, e in pairs]
    worker = EvaluationWorker(tuple(recordings.values()), cfg, policy, include_baselines)
    done = run_resumable(worker, tasks, parallel, desc="evaluation episodes", progress=progress)
    for k, name in enumerate(names):
        chunk = done[k * len(pairs):(k + 1) * len(pairs)]
        ms = [m for m, _ in chunk]
        report.policies[name] = PolicyReport(name, aggregate(ms), tuple(ms), sum(t for _, t in chunk))
        log.info("%s: %d episodes, %.1f s of episodes", name, len(pairs), report.policies[name].wall_time_s)
    return report


@dataclass(frozen=True)
class SelectionScore:
    """Model-selection score of a greedy evaluation: km/h minus weighted collisions per episode."""

    at_fault_weight_kmh: float = 300.0  # one at-fault collision in 100 episodes costs 3 km/h
    rear_ended_weight_kmh: float = 50.0

    def __call__(self, mean_speed_kmh: float, at_fault_per_ep: float, rear_ended_per_ep: float) -> float:
        return (mean_speed_kmh - self.at_fault_weight_kmh * at_fault_per_ep
                - self.rear_ended_weight_kmh * rear_ended_per_ep)


def greedy_evaluator(recordings: Mapping[int, Recording], n_episodes: int, seed: int, config: EpisodeConfig,
                     score: SelectionScore = SelectionScore(), shield: str = "none"
                     ) -> Callable[[QNetwork], dict[str, float]]:
    """``evaluator(q_net)`` for ``train_dqn``: the greedy policy of a torch Q-network (behind ``shield``,
    ``service.policy.shield``) on a fixed, seeded list of episodes of ``recordings`` (give it TRAINING
    recordings only)."""
    from service.policy.network import NumpyQNetwork
    from service.policy.policy import DQNPolicy

    pairs = [(int(r), int(e)) for r, e in sample_episodes(list(recordings.values()), n_episodes, seed, config)]

    def run(q_net: QNetwork) -> dict[str, float]:
        policy = DQNPolicy(NumpyQNetwork(q_net.state_dict()), version="training", shield=shield)
        pr = run_policy("eval", lambda obs: policy.decide(obs).action, recordings, pairs, config, progress=False)
        a = pr.aggregate
        v = a.stats["mean_speed_kmh"].mean
        at_fault = pr.at_fault_per_episode.mean
        rear = a.collisions_by_kind[CollisionKind.REAR_ENDED].mean
        # Cut-ins by replayed cars weigh as at-fault contacts, as in training's reward (training.env).
        cut_in = a.collisions_by_kind[CollisionKind.CUT_IN].mean
        return {"score": score(v, at_fault + cut_in, rear), "mean_speed_kmh": v, "at_fault_per_episode": at_fault,
                "rear_ended_per_episode": rear, "lane_changes_per_episode": a.stats["lane_changes"].mean}

    return run


def versus(pr: PolicyReport, ref: PolicyReport) -> tuple[PairedDifference, tuple[float, float, float]]:
    """``pr`` against ``ref`` on the same episodes: the paired difference of the per-episode mean
    speeds [km/h] and the ratio of the at-fault rates per 100 km with its exact 95 % interval
    (``sim.metrics.Rate.ratio_to``)."""
    speed = PairedDifference.of([m.mean_speed_kmh for m in pr.episodes], [m.mean_speed_kmh for m in ref.episodes])
    key = "at_fault_collisions"
    return speed, pr.aggregate.per_100km[key].ratio_to(ref.aggregate.per_100km[key])


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None  # JSON has no NaN nor Infinity


def summary(report: EvaluationReport) -> dict[str, dict[str, object]]:
    """Per policy: mean (and std) of the table's figures, JSON-friendly; every policy but the
    reference also ``vs_reference``: :func:`versus` ``REFERENCE`` when it was driven."""
    out: dict[str, dict[str, object]] = {}
    ref = report.policies.get(REFERENCE)
    for name, pr in report.policies.items():
        a = pr.aggregate
        row: dict[str, object] = {
            "episodes": a.episodes,
            "at_fault_collisions_per_episode": _stat(pr.at_fault_per_episode),
            "collisions_per_episode": _stat(a.stats["n_collisions"]),
            "collisions_by_kind_per_episode": {k.value: _stat(s) for k, s in a.collisions_by_kind.items()},
            "episodes_with_collision": a.episodes_with_collision,
            "distance_km": a.distance_km, "hours": a.hours,
            "per_100km": {k: r.as_dict() for k, r in a.per_100km.items()},
            "per_hour": {k: r.as_dict() for k, r in a.per_hour.items()},
            "mean_speed_kmh": _stat(a.stats["mean_speed_kmh"]),
            "lane_changes_per_episode": _stat(a.stats["lane_changes"]),
            "min_ttc_s": _stat(a.stats["min_ttc_s"]),
            "duration_s": _stat(a.stats["duration_s"]),
            "invalid_actions_per_episode": _stat(a.stats["invalid_actions"]),
            "takeovers_per_episode": _stat(a.stats["takeovers"]),
            "terminations": dict(a.terminations),
            "wall_time_s": round(pr.wall_time_s, 1),
        }
        if ref is not None and name != REFERENCE:
            speed, (ratio, lo, hi) = versus(pr, ref)
            row["vs_reference"] = {"policy": REFERENCE, "mean_speed_kmh": speed.as_dict(),
                                   "at_fault_rate_ratio": {"ratio": _finite_or_none(ratio),
                                                           "ci95_low": _finite_or_none(lo),
                                                           "ci95_high": _finite_or_none(hi)}}
        out[name] = row
    return out


def _stat(s: Stat) -> dict[str, float]:
    return s.as_dict()


def write_json(report: EvaluationReport, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = report.episode_config
    path.write_text(json.dumps({"seed": report.seed, "recordings": list(report.recordings),
                                "episodes": len(report.pairs), "model_version": report.model_version,
                                "episode": {"max_time_s": cfg.max_time_s, "reactive": cfg.reactive,
                                            "stop_on_collision": cfg.stop_on_collision,
                                            "min_road_ahead_m": cfg.min_road_ahead_m,
                                            "min_road_behind_m": cfg.min_road_behind_m},
                                "policies": summary(report)}, indent=2))
    return path


def print_table(report: EvaluationReport) -> None:
    """The comparison as a rich table on stdout (CLI only)."""
    from rich.console import Console
    from rich.table import Table

    kinds = list(CollisionKind)
    t = Table(title=f"{len(report.pairs)} episodes on recordings {list(report.recordings)}, seed {report.seed}: "
                    "per episode, mean (± std); per 100 km, rate [exact 95 % Poisson interval]")
    t.add_column("policy", no_wrap=True)
    t.add_column("at-fault coll./ep", justify="right")
    for k in kinds:
        t.add_column(k.value, justify="right")
    t.add_column("eps with coll.", justify="right")
    t.add_column("mean v [km/h]", justify="right")
    t.add_column("lane changes/ep", justify="right")
    t.add_column("km", justify="right")
    t.add_column("at-fault /100 km", justify="right")
    t.add_column("rear-ended /100 km", justify="right")
    t.add_column("cut in on /100 km", justify="right")
    t.add_column("near misses /100 km", justify="right")
    for name, pr in report.policies.items():
        a = pr.aggregate
        v, lc = a.stats["mean_speed_kmh"], a.stats["lane_changes"]
        t.add_row(name, f"{pr.at_fault_per_episode.mean:.3f}",
                  *(f"{a.collisions_by_kind[k].mean:.3f}" for k in kinds),
                  f"{a.episodes_with_collision}/{a.episodes}", f"{v.mean:.1f} ± {v.std:.1f}",
                  f"{lc.mean:.2f} ± {lc.std:.2f}", f"{a.distance_km:.0f}", str(a.per_100km["at_fault_collisions"]),
                  str(a.per_100km["rear_ended_by_replay"]), str(a.per_100km["cut_in_by_replay"]),
                  str(a.per_100km["near_misses"]))
    console = Console(width=250)  # the table must not wrap into unreadable cells
    console.print(t)
    ref = report.policies.get(REFERENCE)
    for name, pr in report.policies.items():
        if ref is None or name == REFERENCE:
            continue
        speed, (ratio, lo, hi) = versus(pr, ref)
        ratio_s = "no at-fault collision in either" if math.isnan(ratio) else f"{ratio:.2f} [{lo:.2f}, {hi:.2f}]"
        console.print(f"{name} vs {REFERENCE}, the same episodes: mean speed {speed.mean:+.2f} km/h "
                      f"[{speed.ci95[0]:+.2f}, {speed.ci95[1]:+.2f}] ({speed.differ} of {speed.n} episodes "
                      f"differ); at-fault rate ratio {ratio_s}")
    console.print(f"DQN checkpoint: {report.model_version}; ego-at-fault = "
                  f"{', '.join(k.value for k in CollisionKind if k.at_fault)} (rear_ended, cut_in: a replayed car, "
                  "which cannot react, ran into the ego); near miss = TTC to the leader < 1.5 s (onsets)")
