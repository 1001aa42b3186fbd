"""Aggregate episode results into the paper's Table I (with spread and N) and rates."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from client.models import PlanSource
from sim.experiment.modes import PAPER_TABLE_I, Mode
from sim.experiment.runner import EpisodeResult

#: Collision kinds counted as the ego's fault (replayed vehicles never react, so a
#: replayed car running into the ego from behind is counted apart, as "rear_ended").
EGO_AT_FAULT_KINDS = ("ego_rear_end", "side_swipe", "off_road")


def _ms(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "p50": float("nan"), "p95": float("nan"), "n": 0}
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "p50": float(np.median(a)), "p95": float(np.percentile(a, 95)), "n": int(a.size)}


def collisions_by_kind(metrics: dict[str, object]) -> dict[str, int]:
    """Collision counts by kind from an episode's metrics."""
    raw = metrics["collisions_by_kind"]
    if not isinstance(raw, dict):
        raise ValueError(f"unexpected collisions_by_kind in metrics: {raw!r}")
    return {str(k): int(v) for k, v in raw.items()}


@dataclass
class ModeSummary:
    mode: Mode
    n_episodes: int
    collisions: dict[str, dict[str, float]]  # kind (and "ego_at_fault", "total") -> stats per episode
    velocity_kmh: dict[str, float]
    lane_changes: dict[str, float]
    decision_latency_s: dict[str, float]  # service time per decision (client-seen)
    endpoint_latency_ms: dict[str, dict[str, float]]
    rates: dict[str, float] = field(default_factory=dict)  # LLM validity, fallback, agreement, fast path


def summarise(results: list[EpisodeResult]) -> list[ModeSummary]:
    """One summary per mode, in the order the modes were run."""
    out = []
    for mode in dict.fromkeys(r.mode for r in results):
        rs = [r for r in results if r.mode is mode]
        kinds: dict[str, list[float]] = {k: [] for k in (*EGO_AT_FAULT_KINDS, "rear_ended")}
        at_fault, total = [], []
        for r in rs:
            c = collisions_by_kind(r.metrics)
            for k in kinds:
                kinds[k].append(float(c.get(k, 0)))
            at_fault.append(float(sum(c.get(k, 0) for k in EGO_AT_FAULT_KINDS)))
            total.append(float(sum(c.values())))
        coll = {k: _ms(v) for k, v in kinds.items()}
        coll["ego_at_fault"], coll["total"] = _ms(at_fault), _ms(total)
        calls = [c for r in rs for c in r.calls]
        endpoints = {e: _ms([c.latency_ms for c in calls if c.endpoint == e])
                     for e in ("decide", "plan", "safety-check") if any(c.endpoint == e for c in calls)}
        rates: dict[str, float] = {}
        plans = [c for c in calls if c.endpoint == "plan"]
        if plans:
            rates["plan_calls"] = len(plans)
            rates["llm_valid_share"] = float(np.mean([c.source is PlanSource.LLM for c in plans]))
            rates["fallback_share"] = float(np.mean([c.source is PlanSource.FALLBACK for c in plans]))
        checks = [c for c in calls if c.endpoint == "safety-check"]
        if checks:
            asked = [c for c in checks if not c.fast_path]
            rates["safety_calls"] = len(checks)
            rates["fast_path_share"] = float(np.mean([bool(c.fast_path) for c in checks]))
            if asked:
                rates["llm_consulted"] = len(asked)
                rates["llm_answered_share"] = float(np.mean([c.llm_action is not None for c in asked]))
                # Of the lane changes the DQN proposed and the LLM was asked about: how many the LLM
                # agreed with, and how many ran (the LLM's agreement and, when it vetoes, the gap rule).
                rates["llm_agreed_share"] = float(np.mean([c.llm_action is c.action for c in asked]))
                rates["lane_changes_allowed_share"] = float(np.mean([c.executed is c.action for c in asked]))
        out.append(ModeSummary(
            mode=mode, n_episodes=len(rs), collisions=coll,
            velocity_kmh=_ms([float(r.metrics["mean_speed_kmh"]) for r in rs]),  # type: ignore[arg-type]
            lane_changes=_ms([float(r.metrics["lane_changes"]) for r in rs]),  # type: ignore[arg-type]
            decision_latency_s=_ms([ms / 1e3 for r in rs for ms in r.decision_latency_ms]),
            endpoint_latency_ms=endpoints, rates=rates))
    return out


def _ci(s: dict[str, float]) -> str:
    """The 95 % confidence interval of a per-episode mean (normal approximation; n >= 30 or so)."""
    if not s["n"]:
        return "n/a"
    half = 1.96 * s["std"] / math.sqrt(s["n"])
    return f"[{max(0.0, s['mean'] - half):.3f}, {s['mean'] + half:.3f}]"


def _pm(s: dict[str, float], fmt: str = ".2f") -> str:
    return f"{s['mean']:{fmt}} ± {s['std']:{fmt}}" if s["n"] else "n/a"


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
        ["mean velocity [km/h]", *(_pm(s.velocity_kmh, ".1f") + paper(s, "velocity_kmh", ".1f")
                                    for s in summaries)],
        ["collisions / episode, ego at fault, 95% CI",
         *(_ci(s.collisions["ego_at_fault"]) for s in summaries)],
        ["lane changes / episode", *(_pm(s.lane_changes, ".2f") for s in summaries)],
        ["proposed lane changes allowed (safety layer)",
         *(f"{s.rates['lane_changes_allowed_share']:.0%} of {s.rates['llm_consulted']:.0f}"
           if "lane_changes_allowed_share" in s.rates else "-" for s in summaries)],
        ["inference time / decision [s], p50",
         *((f"{s.decision_latency_s['p50']:.4f}" if s.mode.uses_service else "in-process")
           + paper(s, "inference_s", ".3f") for s in summaries)],
        ["inference time / decision [s], mean ± std",
         *(_pm(s.decision_latency_s, ".4f") if s.mode.uses_service else "-" for s in summaries)],
    ]
    return header, rows


def write_results(results: list[EpisodeResult], summaries: list[ModeSummary], out: Path) -> None:
    """episodes.csv (one row per episode), calls.csv (one row per service call), summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["mode", "recording", "ego", "ego_at_fault", "rear_ended", "mean_velocity_kmh",
                    "lane_changes", "decisions", "decision_latency_ms_mean"])
        for r in results:
            c = collisions_by_kind(r.metrics)
            w.writerow([r.mode.value, r.recording_id, r.ego_id, sum(c.get(k, 0) for k in EGO_AT_FAULT_KINDS),
                        c.get("rear_ended", 0), f"{float(r.metrics['mean_speed_kmh']):.2f}",  # type: ignore[arg-type]
                        r.metrics["lane_changes"], len(r.decision_latency_ms),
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
    payload = {
        "modes": [{"mode": s.mode.value, "n_episodes": s.n_episodes, "collisions": s.collisions,
                   "velocity_kmh": s.velocity_kmh, "lane_changes": s.lane_changes,
                   "decision_latency_s": s.decision_latency_s, "endpoint_latency_ms": s.endpoint_latency_ms,
                   "rates": s.rates, "paper": PAPER_TABLE_I.get(s.mode)} for s in summaries]}
    (out / "summary.json").write_text(json.dumps(payload, indent=2, default=float))
