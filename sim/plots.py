"""Matplotlib plots of an episode: lateral position and speed over time; planned vs driven path.

Uses ``matplotlib.figure.Figure`` directly (no pyplot state, no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from sim.episode import Episode


def plot_episode(episode: Episode, path: Path | str) -> Path:
    """Lateral position (with lane markings) and speed over time, beside the human's recorded drive."""
    from matplotlib.figure import Figure

    tr = episode.trace()
    human = episode.recorded_ego()
    keep = human["t_s"] <= episode.time_s + 1e-9  # the recorded drive over the simulated span
    human = {k: v[keep] for k, v in human.items()}
    fig = Figure(figsize=(9, 6), constrained_layout=True)
    ax_y, ax_v = fig.subplots(2, 1, sharex=True)
    for i, m in enumerate(episode.road.markings_y_m):
        outer = i in (0, episode.road.n_lanes)
        ax_y.axhline(m, color="0.3" if outer else "0.7", lw=1.5 if outer else 0.8, ls="-" if outer else "--")
    ax_y.plot(tr["t_s"], tr["y_m"], color="k", label="ego (simulated)")
    centres = np.asarray(episode.road.centres_y_m)[tr["target_lane"]]
    ax_y.plot(tr["t_s"], centres, color="tab:blue", lw=0.8, ls=":", label="target lane centre")
    ax_y.plot(human["t_s"], human["y_m"], color="tab:red", lw=1, alpha=0.7, label="recorded driver")
    for c in episode.metrics().collisions:
        ax_y.axvline(c.time_s, color="tab:orange", lw=1)
    ax_y.invert_yaxis()  # y points downwards in the road frame: left lanes on top
    ax_y.set_ylabel("lateral position y [m]")
    ax_y.legend(loc="best", fontsize=8)
    ax_v.plot(tr["t_s"], tr["vx_mps"] * 3.6, color="k", label="ego (simulated)")
    ax_v.plot(human["t_s"], human["vx_mps"] * 3.6, color="tab:red", lw=1, alpha=0.7, label="recorded driver")
    ax_v.set_xlabel(f"time t [s]  (dynamics at {round(1.0 / episode.dt_s, 3):g} Hz)")
    ax_v.set_ylabel("speed [km/h]")
    ax_v.legend(loc="best", fontsize=8)
    fig.suptitle(f"recording {episode.recording_id}, ego {episode.ego_id}: {episode.termination}")
    return _save(fig, path)


def plot_trajectory(episode: Episode, path: Path | str) -> Path:
    """Driven path (x, y) with every planned waypoint set (green), beside the recorded driver."""
    from matplotlib.figure import Figure

    tr = episode.trace()
    human = episode.recorded_ego()
    fig = Figure(figsize=(10, 4), constrained_layout=True)
    ax = fig.subplots()
    for m in episode.road.markings_y_m:
        ax.axhline(m, color="0.7", lw=0.8)
    ax.plot(tr["x_m"], tr["y_m"], color="k", label="driven")
    ax.plot(human["x_m"], human["y_m"], color="tab:red", lw=1.2, ls="--", label="recorded driver")
    for k, (_, plan) in enumerate(episode.plans):
        ax.plot([w.x_m for w in plan], [w.y_m for w in plan], "o-", color="tab:green", ms=3, lw=0.8,
                label="planned waypoints" if k == 0 else None)
    ax.invert_yaxis()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"planned vs driven, recording {episode.recording_id}, ego {episode.ego_id}")
    return _save(fig, path)


def _save(fig: Figure, path: Path | str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
