"""``highwayllm sim run``: drive a baseline policy through seeded episodes and print the metrics table
(``sim live``, the service in a live SUMO run: ``sim.live_cli``)."""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sim.cli_args import (
    add_episode_options,
    add_recording_options,
    check_candidates,
    episode_config,
    positive_int,
    read_recordings,
    resolve_recordings,
)

if TYPE_CHECKING:  # imported where they are used: `highwayllm --help` loads none of them
    from rich.table import Table

    from sim.episode import Episode, EpisodeConfig
    from sim.metrics import AggregateMetrics, Stat
    from sim.render import FrameRecorder

log = logging.getLogger(__name__)

POLICIES = ("idm", "mobil")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("sim", help="simulator: replay recordings around a controlled ego")
    ssub = p.add_subparsers(dest="sim_command", metavar="ACTION", required=True)
    run = ssub.add_parser("run", help="run a baseline policy on seeded episodes and print the metrics table")
    add_recording_options(run, "heldout")
    run.add_argument("--policy", choices=POLICIES, default="mobil", help="idm: keep lane; mobil: IDM + MOBIL")
    run.add_argument("--episodes", type=positive_int, default=20, help="number of episodes")
    run.add_argument("--seed", type=int, default=0, help="seed of the episode draw")
    add_episode_options(run, max_time_s=60.0)
    run.add_argument("--render", type=Path, default=None, metavar="DIR",
                     help="write a GIF, PNG frames and plots of the first episode into DIR")
    run.add_argument("--render-episode", type=int, default=0, metavar="INDEX",
                     help="which episode of the draw to render (0 = the first)")
    run.add_argument("--render-every", type=positive_int, default=5,
                     help="keep one frame every N dynamics ticks (25 Hz recordings: 5 gives 5 fps)")
    run.add_argument("--json", type=Path, default=None, help="also write per-episode and aggregate metrics here")
    run.set_defaults(handler=_run)
    from sim.live_cli import add_live_parser

    add_live_parser(ssub)


def _run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from tqdm import tqdm

    from sim.episode import Episode
    from sim.metrics import aggregate
    from sim.policies import IDMKeepLane, MobilPolicy
    from sim.sampling import sample_episodes

    recordings = read_recordings(args, "heldout")
    by_id = {r.recording_id: r for r in recordings}
    config = episode_config(args)
    check_candidates(recordings, config)
    policy = IDMKeepLane() if args.policy == "idm" else MobilPolicy()
    pairs = sample_episodes(recordings, args.episodes, args.seed, config)
    if args.render is not None and not 0 <= args.render_episode < len(pairs):
        raise ValueError(f"--render-episode must be in 0..{len(pairs) - 1}, got {args.render_episode}")

    recorder: FrameRecorder | None = None
    if args.render is not None:
        from sim.render import FrameRecorder, Renderer

        renderer = Renderer()
        recorder = FrameRecorder(renderer, every=args.render_every)
    results = []
    sim_s = 0.0  # wall time of the episodes that were not rendered
    ticks = 0
    for i, (rid, ego_id) in enumerate(tqdm(pairs, desc=f"sim {args.policy}", unit="ep")):
        t0 = time.perf_counter()
        ep = Episode(by_id[rid], ego_id, config)
        rendered = args.render is not None and i == args.render_episode
        hook = recorder if rendered else None
        if hook is not None:
            hook(ep)  # the initial scene
        while not ep.done:
            ep.apply(policy(ep.observe()), on_tick=hook)
        results.append(ep.metrics())
        if hook is None:
            sim_s += time.perf_counter() - t0
            ticks += ep.tick
        else:  # the rendered episode
            _write_render(ep, hook, args.render, args.render_every)
    agg = aggregate(results)
    console = Console()
    console.print(_table(agg, args.policy, sorted(by_id), args.seed, config))
    if ticks:
        console.print(f"simulation speed: {ticks} ticks in {sim_s:.2f} s = {ticks / sim_s:,.0f} ticks/s "
                      f"(episodes without rendering, incl. episode set-up, observation and policy; one process, "
                      f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})")
    if args.render is not None:
        rid, ego_id = pairs[args.render_episode]
        console.print(f"render of episode {args.render_episode} (recording {rid}, ego {ego_id}) in {args.render}/")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "policy": args.policy, "seed": args.seed, "recordings": sorted(by_id),
            "folder": str(resolve_recordings(args.recordings, args.ids, "heldout")[0]),
            "episodes": [m.as_dict() for m in results],
            "aggregate": {k: _stat_json(s) for k, s in agg.stats.items()},
            "collisions_by_kind": {k.value: _stat_json(s) for k, s in agg.collisions_by_kind.items()},
            "terminations": agg.terminations}, indent=2, default=str))
    return 0


def _stat_json(s: Stat) -> dict[str, float | int | None]:
    def num(v: float) -> float | None:
        return v if v == v and abs(v) != float("inf") else None

    return {"mean": num(s.mean), "std": num(s.std), "median": num(s.median), "n": s.n}


def _write_render(ep: Episode, recorder: FrameRecorder, out: Path, every: int) -> None:
    from sim.plots import plot_episode, plot_trajectory
    from sim.render import write_gif, write_png

    frames = recorder.frames
    frame_dir = out / "frames"
    for k, f in enumerate(frames):
        write_png(f, frame_dir / f"frame_{k:04d}.png")
    fps = 1.0 / (ep.dt_s * every)
    write_gif(frames, out / "episode.gif", fps=fps)
    plot_episode(ep, out / "episode.png")
    plot_trajectory(ep, out / "trajectory.png")
    log.info("wrote %d frames, episode.gif, episode.png and trajectory.png to %s", len(frames), out)


def _table(a: AggregateMetrics, policy: str, ids: list[int], seed: int, config: EpisodeConfig) -> Table:
    from rich.markup import escape
    from rich.table import Table

    from sim.collisions import CollisionKind

    traffic = "reactive" if config.reactive else "replayed"
    t = Table(title=f"policy {policy}: {a.episodes} episodes of recordings {ids}, seed {seed}, "
                    f"decisions every {config.decision_period_s:g} s, limit {config.max_time_s:g} s, "
                    f"{traffic} traffic")
    t.add_column("metric (per episode)")
    t.add_column("mean", justify="right")
    t.add_column("std", justify="right")
    t.add_column("median", justify="right")
    t.add_column("N", justify="right")
    labels = {"n_collisions": "collisions", "mean_speed_kmh": "mean velocity [km/h]", "distance_m": "distance [m]",
              "duration_s": "duration [s]", "lane_changes": "lane changes", "min_ttc_s": "min TTC [s]",
              "min_thw_s": "min time headway [s]", "peak_abs_ay_mps2": "peak |ay| [m/s²]",
              "peak_abs_ax_mps2": "peak |ax| [m/s²]", "peak_jerk_mps3": "peak jerk [m/s³]",
              "decisions": "decisions", "invalid_actions": "invalid actions"}
    for key, label in labels.items():
        s = a.stats[key]
        t.add_row(escape(label), _f(s.mean), _f(s.std), _f(s.median), str(s.n))
        if key == "n_collisions":
            for kind in CollisionKind:
                k = a.collisions_by_kind[kind]
                t.add_row(f"  {kind.value}", _f(k.mean), _f(k.std), _f(k.median), str(k.n))
    t.add_row("episodes with a collision", str(a.episodes_with_collision), "", "", str(a.episodes))
    t.add_row("terminations", ", ".join(f"{k} {v}" for k, v in sorted(a.terminations.items())), "", "", "")
    t.add_row("distance [km] / time [h], all episodes", f"{a.distance_km:.1f} / {a.hours:.2f}", "", "", "")
    names = {"at_fault_collisions": "at-fault collisions", "rear_ended_by_replay": "rear-ended by a replayed car",
             "cut_in_by_replay": "cut in on by a replayed car",
             "near_misses": "near misses (TTC < 1.5 s)", "hard_brakes": "hard braking (< -3 m/s²)"}
    for key, label in names.items():
        t.add_row(escape(f"{label} / 100 km [95% CI]"), str(a.per_100km[key]), "", "", "")
    if config.reactive:
        s = a.stats["takeovers"]
        t.add_row("replayed vehicles that switched to IDM", _f(s.mean), _f(s.std), _f(s.median), str(s.n))
    return t


def _f(v: float) -> str:
    return "n/a" if v != v else f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
