"""Aggregate episode results into the paper's Table I (with spread and N) and rates.

Per mode, ``sim.metrics.aggregate`` gives the per-episode statistics and the rates per
100 km and per hour; this module adds the service's side (latencies, LLM shares) and
renders the table.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from client.models import PlanSource
from sim.collisions import CollisionKind
from sim.experiment.modes import PAPER_TABLE_I, Mode
from sim.experiment.paired import PairedSpeed, paired_speed
from sim.experiment.runner import EpisodeResult
from sim.metrics import AggregateMetrics, Stat, aggregate

#: Collision kinds counted as the ego's fault (``CollisionKind.at_fault``), by value.
EGO_AT_FAULT_KINDS: tuple[str, ...] = tuple(k.value for k in CollisionKind if k.at_fault)


@dataclass
class ModeSummary:
    mode: Mode
    metrics: AggregateMetrics  # per-episode statistics and rates of the mode's episodes
    decision_latency_s: Stat  # service time per decision (client-seen)
    endpoint_latency_ms: dict[str, Stat]
    shares: dict[str, float] = field(default_factory=dict)  # LLM validity, fallback, agreement, fast path
    paired_speed: PairedSpeed | None = None  # against the first mode run, episode by episode (sim.experiment.paired)

    @property
    def n_episodes(self) -> int:
        return self.metrics.episodes

    @property
    def collisions(self) -> dict[str, Stat]:
        """Per episode: each kind, ``ego_at_fault`` and ``total``."""
        m = self.metrics
        return {**{k.value: s for k, s in m.collisions_by_kind.items()},
                "ego_at_fault": m.stats["at_fault_collisions"], "total": m.stats["n_collisions"]}


def _shares(calls: list) -> dict[str, float]:
    shares: dict[str, float] = {}
    plans = [c for c in calls if c.endpoint == "plan"]
    if plans:
        shares["plan_calls"] = len(plans)
        shares["llm_valid_share"] = float(np.mean([c.source is PlanSource.LLM for c in plans]))
        shares["fallback_share"] = float(np.mean([c.source is PlanSource.FALLBACK for c in plans]))
    checks = [c for c in calls if c.endpoint == "safety-check"]
    if checks:
        # The LLM was consulted when it answered (source llm) or failed (fallback); the fast path and
        # the deterministic answers (a change under way, no backend) are source retrieval.
        asked = [c for c in checks if c.source in (PlanSource.LLM, PlanSource.FALLBACK)]
        shares["safety_calls"] = len(checks)
        shares["fast_path_share"] = float(np.mean([bool(c.fast_path) for c in checks]))
        # Lane changes under way that the safety layer aborted (it answered the opposite action).
        shares["aborts"] = sum(c.verdict == "abort" for c in checks)
        # The RL's own aborts the layer refused (the way back failed the gap rule): the change went on.
        shares["aborts_refused"] = sum(c.verdict == "abort refused" for c in checks)
        if asked:
            shares["llm_consulted"] = len(asked)
            shares["llm_answered_share"] = float(np.mean([c.llm_action is not None for c in asked]))
            # Of the lane changes the DQN proposed and the LLM was asked about: how many the LLM
            # agreed with, and how many ran (the LLM's agreement and, when it vetoes, the gap rule).
            shares["llm_agreed_share"] = float(np.mean([c.llm_action is c.action for c in asked]))
            shares["lane_changes_allowed_share"] = float(np.mean([c.executed is c.action for c in asked]))
    return shares


def _proposal_shares(results: list[EpisodeResult]) -> dict[str, float]:
    """The policy's proposed lane changes against their rollout labels (``ProposalLabel``): how many
    were unsafe, how many of those ran, and how many of the safe ones did not."""
    props = [p for r in results for p in r.proposals]
    if not props:
        return {}
    unsafe = [p for p in props if p.unsafe]
    return {"proposals_labelled": len(props), "proposals_unsafe": len(unsafe),
            "unsafe_ran": sum(p.ran for p in unsafe), "safe_vetoed": sum(not p.ran for p in props if not p.unsafe)}


def summarise(results: list[EpisodeResult]) -> list[ModeSummary]:
    """One summary per mode, in the order the modes were run."""
    out = []
    modes = list(dict.fromkeys(r.mode for r in results))
    for mode in modes:
        rs = [r for r in results if r.mode is mode]
        calls = [c for r in rs for c in r.calls]
        endpoints = {e: Stat.of([c.latency_ms for c in calls if c.endpoint == e])
                     for e in ("decide", "plan", "safety-check") if any(c.endpoint == e for c in calls)}
        out.append(ModeSummary(
            mode=mode, metrics=aggregate([r.metrics for r in rs]),
            decision_latency_s=Stat.of([ms / 1e3 for r in rs for ms in r.decision_latency_ms]),
            endpoint_latency_ms=endpoints, shares=_shares(calls) | _proposal_shares(rs),
            paired_speed=paired_speed(results, mode, modes[0]) if mode is not modes[0] else None))
    return out


def _ci(s: Stat) -> str:
    """The 95 % confidence interval of a per-episode mean (normal approximation; n >= 30 or so)."""
    if not s.n:
        return "n/a"
    lo, hi = s.ci95()
    return f"[{max(0.0, lo):.3f}, {hi:.3f}]"


def _pm(s: Stat, fmt: str = ".2f") -> str:
    return f"{s.mean:{fmt}} ± {s.std:{fmt}}" if s.n else "n/a"


def proposal_confusion(shares: dict[str, float]) -> str:
    """The proposals against their rollout labels as text: "unsafe that ran / unsafe; safe vetoed / safe"
    ("-" without labels); a mode's ``shares`` (``_proposal_shares``), or a summary.json's."""
    if "proposals_labelled" not in shares:
        return "-"
    unsafe, safe = int(shares["proposals_unsafe"]), int(shares["proposals_labelled"] - shares["proposals_unsafe"])
    return f"{int(shares['unsafe_ran'])} / {unsafe}; {int(shares['safe_vetoed'])} / {safe}"


def table_rows(summaries: list[ModeSummary]) -> tuple[list[str], list[list[str]]]:
    """Table I as header + rows of text (measured, then the paper's figure in brackets)."""
    header = ["metric", *(s.mode.paper_label for s in summaries)]

    def paper(s: ModeSummary, key: str, fmt: str) -> str:
        p = PAPER_TABLE_I.get(s.mode)
        return f" (paper {p[key]:{fmt}})" if p else ""

    rows = [
        ["episodes N", *(str(s.n_episodes) for s in summaries)],
        ["collisions / episode, ego at fault",
         *(_pm(s.collisions["ego_at_fault"]) + paper(s, "collisions", ".2f") for s in summaries)],
        ["  of which ego hits leader", *(_pm(s.collisions["ego_rear_end"]) for s in summaries)],
        ["  of which side-swipe", *(_pm(s.collisions["side_swipe"]) for s in summaries)],
        ["  of which off road", *(_pm(s.collisions["off_road"]) for s in summaries)],
        ["rear-ended by replayed car / episode", *(_pm(s.collisions["rear_ended"]) for s in summaries)],
        ["cut in on by replayed car (side contact, ego keeping its lane) / episode",
         *(_pm(s.collisions["cut_in"]) for s in summaries)],
        ["mean velocity [km/h]", *(_pm(s.metrics.stats["mean_speed_kmh"], ".1f")
                                    + paper(s, "velocity_kmh", ".1f") for s in summaries)],
        ["collisions / episode, ego at fault, 95% CI",
         *(_ci(s.collisions["ego_at_fault"]) for s in summaries)],
        ["distance driven [km] / time [h]",
         *(f"{s.metrics.distance_km:.1f} / {s.metrics.hours:.2f}" for s in summaries)],
        ["at-fault collisions / 100 km [95% CI]",
         *(str(s.metrics.per_100km["at_fault_collisions"]) for s in summaries)],
        ["at-fault collisions / h [95% CI]", *(str(s.metrics.per_hour["at_fault_collisions"]) for s in summaries)],
        ["rear-ended by replayed car / 100 km", *(str(s.metrics.per_100km["rear_ended_by_replay"])
                                                   for s in summaries)],
        ["cut in on by replayed car / 100 km", *(str(s.metrics.per_100km["cut_in_by_replay"]) for s in summaries)],
        ["near misses (TTC < 1.5 s) / 100 km", *(str(s.metrics.per_100km["near_misses"]) for s in summaries)],
        ["hard braking (< -3 m/s²) / 100 km", *(str(s.metrics.per_100km["hard_brakes"]) for s in summaries)],
        ["replayed vehicles that switched to IDM / episode (reactive traffic)",
         *(_pm(s.metrics.stats["takeovers"]) for s in summaries)],
        ["lane changes / episode", *(_pm(s.metrics.stats["lane_changes"], ".2f") for s in summaries)],
        ["proposed lane changes allowed (safety layer)",
         *(f"{s.shares['lane_changes_allowed_share']:.0%} of {s.shares['llm_consulted']:.0f}"
           if "lane_changes_allowed_share" in s.shares else "-" for s in summaries)],
        ["proposed lane changes (rollout-labelled): unsafe that ran / unsafe; safe vetoed / safe",
         *(proposal_confusion(s.shares) for s in summaries)],
        ["inference time / decision [s], p50",
         *((f"{s.decision_latency_s.median:.4f}" if s.mode.uses_service else "in-process")
           + paper(s, "inference_s", ".3f") for s in summaries)],
        ["inference time / decision [s], mean ± std",
         *(_pm(s.decision_latency_s, ".4f") if s.mode.uses_service else "-" for s in summaries)],
    ]
    return header, rows


def write_results(results: list[EpisodeResult], summaries: list[ModeSummary], out: Path) -> None:
    """episodes.csv (one row per episode), calls.csv (one row per service call), proposals.csv (one row
    per lane change a policy proposed, with its rollout label), summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["mode", "recording", "ego", "ego_at_fault", "rear_ended", "cut_in", "mean_velocity_kmh",
                    "distance_m", "duration_s", "near_misses", "hard_brakes", "lane_changes", "decisions",
                    "decision_latency_ms_mean"])
        for r in results:
            m = r.metrics
            w.writerow([r.mode.value, r.recording_id, r.ego_id, m.at_fault_collisions, m.rear_ended_collisions,
                        m.cut_in_collisions, f"{m.mean_speed_kmh:.2f}", f"{m.distance_m:.1f}", f"{m.duration_s:.2f}",
                        m.near_misses, m.hard_brakes, m.lane_changes, len(r.decision_latency_ms),
                        f"{np.mean(r.decision_latency_ms) if r.decision_latency_ms else 0.0:.3f}"])
    with (out / "calls.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["mode", "recording", "ego", "endpoint", "time_s", "latency_ms", "action", "source",
                    "llm_action", "executed", "fast_path", "failed_checks", "reason"])
        for r in results:
            for c in r.calls:
                w.writerow([r.mode.value, r.recording_id, r.ego_id, c.endpoint, f"{c.time_s:.2f}",
                            f"{c.latency_ms:.3f}", c.action.value, c.source.value if c.source else "",
                            c.llm_action.value if c.llm_action else "", c.executed.value if c.executed else "",
                            "" if c.fast_path is None else c.fast_path, ";".join(c.failed_checks), c.reason])
    with (out / "proposals.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["mode", "recording", "ego", "time_s", "action", "label", "ran"])
        for r in results:
            for p in r.proposals:
                w.writerow([r.mode.value, r.recording_id, r.ego_id, f"{p.time_s:.2f}", p.action.value,
                            "unsafe" if p.unsafe else "safe", p.ran])
    payload = {"modes": [summary_dict(s) for s in summaries]}
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=float))


def summary_dict(s: ModeSummary) -> dict[str, object]:
    """One mode's figures, JSON-friendly (``summary.json``; the README's tables are read from it)."""
    m = s.metrics
    return {"mode": s.mode.value, "n_episodes": s.n_episodes,
            "collisions": {k: v.as_dict() for k, v in s.collisions.items()},
            "velocity_kmh": m.stats["mean_speed_kmh"].as_dict(), "lane_changes": m.stats["lane_changes"].as_dict(),
            "distance_km": m.distance_km, "hours": m.hours,
            "per_100km": {k: r.as_dict() for k, r in m.per_100km.items()},
            "per_hour": {k: r.as_dict() for k, r in m.per_hour.items()},
            "decision_latency_s": s.decision_latency_s.as_dict(),
            "endpoint_latency_ms": {e: v.as_dict() for e, v in s.endpoint_latency_ms.items()},
            "shares": s.shares, "paper": PAPER_TABLE_I.get(s.mode),
            **({"paired_speed": s.paired_speed.as_dict()} if s.paired_speed is not None else {})}
