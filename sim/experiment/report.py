"""The experiment's report: Markdown with Table I, per-mode charts, the planned-vs-driven
trajectory (the paper's Fig. 4), a strip of frames of one lane change with the LLM's
reason under each (the paper's Fig. 5), an animated GIF of one episode, and the LLM
validity / fallback rates."""

from __future__ import annotations

import datetime as dt
import platform
import textwrap
from pathlib import Path

import numpy as np

from sim.data.highd import Recording
from sim.experiment.modes import Mode
from sim.experiment.paired import CAUSES
from sim.experiment.runner import EpisodeResult, PlanFrame
from sim.experiment.table import ModeSummary, table_rows
from sim.metrics import Rate

#: Frames in the lane-change strip (the paper shows six).
STRIP_FRAMES = 6


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def plot_mode_charts(summaries: list[ModeSummary], path: Path) -> Path:
    """Bars per mode: ego-at-fault collisions and rear-endings per 100 km (95 % intervals), mean
    velocity (± std) and service time per decision."""
    from matplotlib.figure import Figure

    labels = [s.mode.paper_label for s in summaries]
    x = np.arange(len(summaries))
    fig = Figure(figsize=(12, 3.8), constrained_layout=True)
    a1, a2, a3 = fig.subplots(1, 3)
    w = 0.38

    def err(rates: list[Rate]) -> list[list[float]]:
        cis = [r.ci() for r in rates]
        return [[r.value - lo for r, (lo, _) in zip(rates, cis)], [hi - r.value for r, (_, hi) in zip(rates, cis)]]

    fault = [s.metrics.per_100km["at_fault_collisions"] for s in summaries]
    rear = [s.metrics.per_100km["rear_ended_by_replay"] for s in summaries]
    a1.bar(x - w / 2, [r.value for r in fault], w, yerr=err(fault), label="ego at fault", color="tab:red")
    a1.bar(x + w / 2, [r.value for r in rear], w, yerr=err(rear), label="rear-ended", color="tab:gray")
    a1.set_ylabel("collisions / 100 km (95% CI)")
    a1.legend(fontsize=8)
    speed = [s.metrics.stats["mean_speed_kmh"] for s in summaries]
    a2.bar(x, [v.mean for v in speed], yerr=[v.std for v in speed], color="tab:blue")
    a2.set_ylim(0, None)
    a2.set_ylabel("mean velocity [km/h]")
    lat = [s.decision_latency_s.median * 1e3 if s.mode.uses_service else 0.0 for s in summaries]
    a3.bar(x, lat, color="tab:green")
    a3.set_yscale("symlog", linthresh=1.0)
    a3.set_ylabel("service time / decision, p50 [ms]")
    for a in (a1, a2, a3):
        a.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
    fig.suptitle(f"per mode, N = {summaries[0].n_episodes} episodes each (collisions: rate with its exact "
                 "Poisson interval; velocity: mean ± std over episodes)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_strip(frames: list[PlanFrame], path: Path) -> Path:
    """Frames of one lane change, each with the plan's reason under it (the paper's Fig. 5)."""
    from matplotlib.figure import Figure

    n = len(frames)
    h, w = frames[0].image.shape[:2]
    fig = Figure(figsize=(10, n * (10 * h / w + 1.1)), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(n, 1))
    for k, (ax, f) in enumerate(zip(axes, frames)):
        ax.imshow(f.image)
        ax.set_xticks([])
        ax.set_yticks([])
        reason = textwrap.fill(f.reason.strip() or "(no reason given)", 140)
        ax.set_xlabel(f"#{k + 1}  t = {f.time_s:.1f} s  [{f.source}]  {reason}", fontsize=7, loc="left")
    fig.suptitle("one lane change: planned waypoints (green) and the plan's reason")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def _pick_lane_change(results: list[EpisodeResult]) -> EpisodeResult | None:
    """The LLM-trajectory episode with the most /plan frames (ties: the first)."""
    cands = [r for r in results if r.mode is Mode.RL_LLM_TRAJECTORY and r.plan_frames]
    return max(cands, key=lambda r: len(r.plan_frames)) if cands else None


def _paired_section(summaries: list[ModeSummary]) -> list[str]:
    """The modes' mean speeds against the first mode's, paired by episode (``sim.experiment.paired``)."""
    rows = []
    for s in summaries:
        p = s.paired_speed
        if p is None:
            continue
        lo, hi = p.ci95_kmh
        rows.append([s.mode.paper_label, f"{p.differ} of {p.pairs}", f"{p.mean_kmh:+.2f} [{lo:+.2f}, {hi:+.2f}]",
                     *(f"{p.by_cause_kmh[c]:+.2f} ({p.by_cause_episodes[c]})" for c in CAUSES)])
    if not rows:
        return []
    base = summaries[0].mode.paper_label
    return [f"## Mean speed against {base}, paired by episode\n",
            f"Both modes drive the same episodes, identical until their first different decision: the difference "
            f"of the per-episode mean speeds (mode minus {base}) with its 95 % interval, and the part of it from "
            "the episodes whose first vetoed proposal was unsafe by its rollout label, safe, or that had no "
            "vetoed proposal (episodes in brackets; differences under 0.05 km/h left out).\n",
            _markdown_table(["mode", "episodes that differ", "mean speed difference [km/h] [95% CI]",
                             *(f"of it: {c} [km/h] (episodes)" for c in CAUSES)], rows) + "\n"]


def write_report(results: list[EpisodeResult], summaries: list[ModeSummary], recordings: list[Recording],
                 out: Path, figures: bool = True, meta: dict[str, object] | None = None) -> Path:
    """Write ``out/report.md`` (and its figures under ``out/figures``); returns its path."""
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    header, rows = table_rows(summaries)
    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    md = [
        "# HighwayLLM closed-loop experiment\n",
        f"Run {now} on {platform.node()} ({platform.processor() or platform.machine()}), "
        f"recordings {[r.recording_id for r in recordings]}, "
        + ", ".join(f"{k} {v}" for k, v in (meta or {}).items()) + ".\n",
        "Lockstep simulation: simulated time waits for every answer, so the driving results do not "
        "depend on machine speed; inference time is the wall-clock latency the client saw per decision "
        "(sum of its service calls). Collisions are split: *ego at fault* (the ego hits the vehicle "
        "ahead, side-swipes, or leaves the road), *rear-ended* (a replayed vehicle, which cannot react, "
        "runs into the ego from behind) and *cut in on* (a replayed vehicle changes lanes into the side "
        "of the ego, which keeps its lane). Values are mean ± standard deviation over episodes; the "
        "paper's figures in brackets. "
        "Rates are events per 100 km (or per hour) driven, summed over the mode's episodes, with Garwood's exact "
        "95 % Poisson interval: unlike per-episode counts they do not depend on episode length, and an "
        "episode that stops at its first collision still contributes the distance it drove.\n",
        "## Table I\n",
        _markdown_table(header, rows) + "\n",
    ]
    md += _paired_section(summaries)
    rate_rows = [[s.mode.paper_label, ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                                                  for k, v in s.shares.items())]
                 for s in summaries if s.shares]
    if rate_rows:
        md += ["## LLM validity and fallback\n",
               "`llm_valid_share`: share of /plan answers that came from the LLM and passed validation; "
               "`fallback_share`: share replaced by the deterministic planner. `fast_path_share`: "
               "/safety-check calls answered without the LLM (LK proposed); of the lane changes the LLM was "
               "asked about (`llm_consulted`), `llm_agreed_share`: those the LLM agreed with, "
               "`lane_changes_allowed_share`: those that ran (the LLM agreed and, where it is on, the gap "
               "rule passed); `aborts`: lane changes under way that the safety layer aborted because their "
               "target lane failed the gap rule again (without the LLM); `aborts_refused`: the RL's own aborts "
               "it did not run, the way back into the ego's lane failing the rule (the change went on). "
               "Every mode: `proposals_labelled`: the "
               "new lane changes its policy proposed at a decision (the DQN's, or the baseline's own), each labelled "
               "safe or unsafe by counterfactual rollout from that state (sim.labels, 5 s; the same ground truth "
               "as bench/safety.py); `proposals_unsafe` of them unsafe, `unsafe_ran`: unsafe ones that ran, "
               "`safe_vetoed`: safe ones the safety layer did not let run (a re-proposal counts again).\n",
               _markdown_table(["mode", "rates"], rate_rows) + "\n"]
    endpoint_rows = [[s.mode.paper_label, e, f"{v.median:.2f}", f"{v.p95:.2f}", str(v.n)]
                     for s in summaries for e, v in s.endpoint_latency_ms.items()]
    if endpoint_rows:
        md += ["## Per-call latency [ms] (client-seen)\n",
               _markdown_table(["mode", "endpoint", "p50", "p95", "calls"], endpoint_rows) + "\n"]
    if figures:
        md.append("## Figures\n")
        md.append(f"![per-mode charts]({plot_mode_charts(summaries, fig_dir / 'modes.png').relative_to(out)})\n")
        lc = _pick_lane_change(results)
        kept = [r.episode for r in results if r.episode is not None]
        if kept:
            from sim.plots import plot_trajectory

            best = lc.episode if lc is not None and lc.episode is not None else kept[0]
            p = plot_trajectory(best, fig_dir / "planned_vs_driven.png")
            md.append("Planned waypoints (green) vs the driven path (black) and the recorded human "
                      f"(red), the paper's Fig. 4:\n\n![planned vs driven]({p.relative_to(out)})\n")
        if lc is not None:
            p = plot_strip(lc.plan_frames[:STRIP_FRAMES], fig_dir / "lane_change_strip.png")
            md.append(f"One lane change with the reason under each frame, the paper's Fig. 5:\n\n"
                      f"![lane change]({p.relative_to(out)})\n")
            md.append("Sample reasons:\n")
            md += [f"- t = {f.time_s:.1f} s [{f.source}]: {f.reason.strip()}" for f in lc.plan_frames[:STRIP_FRAMES]]
            md.append("")
        gif = next((r for r in results if r.gif_frames), None)
        if gif is not None:
            from sim.render import write_gif

            p = write_gif(gif.gif_frames, fig_dir / "episode.gif", fps=5.0)
            md.append(f"One episode ({gif.mode.value}, recording {gif.recording_id}, ego {gif.ego_id}), "
                      f"5 frames per simulated second:\n\n![episode]({p.relative_to(out)})\n")
    from sim.experiment.viewer import write_viewer

    viewer = write_viewer(results, summaries, out, sorted(fig_dir.glob("*.png")) if figures else ())
    md.append(f"Interactive replay of the episodes (play, pause, scrub; the DQN's action, the safety verdict and "
              f"the LLM's reason at each decision), self-contained, opens from disk: [{viewer.name}]({viewer.name})\n")
    md.append("Raw data: `episodes.csv` (one row per episode), `calls.csv` (one row per service call, "
              "with reasons), `proposals.csv` (one row per proposed lane change, with its rollout label), "
              "`summary.json`.\n")
    path = out / "report.md"
    path.write_text("\n".join(md))
    return path
