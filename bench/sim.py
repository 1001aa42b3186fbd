"""Simulation speed: world ticks per second, on one core, and how it grows with traffic.

A world tick is one dynamics step of ``sim.episode.Episode`` (act -> step ->
collisions): IDM + PID for the ego, the replayed traffic of that frame, collision
checks, the leader search and the metrics.  Measured by driving whole decision
periods with ``apply(LK)``; a second figure adds the per-decision observation and the
MOBIL policy.  The baseline, in the same run, is a straightforward implementation of
the same tick that loops over the vehicles in Python (per-vehicle track arrays, a
presence check, overlap and leader tests per vehicle).

    .venv/bin/python bench/sim.py            # sizes 10, 30, 100, 300; 5 repeats
    .venv/bin/python bench/sim.py --quick    # fewer repeats
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import datetime as dt  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _common import cpu_name as _cpu  # noqa: E402  (bench/ is sys.path[0] when run as a script)

from client.idm import idm_acceleration  # noqa: E402
from client.models import Action  # noqa: E402
from sim.control.pid import PID  # noqa: E402
from sim.data.highd import Recording, read_recording  # noqa: E402
from sim.episode import Episode, EpisodeConfig  # noqa: E402
from sim.policies import MobilPolicy  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402
from sim.scenes import dense_traffic_specs, write_scene  # noqa: E402
from sim.vehicle import VehicleState, step  # noqa: E402

#: The clock of every rate: CPU time of this (single-threaded) process, so that other
#: work on a shared machine does not count; ``--wall`` switches to wall-clock time.
CLOCK = time.process_time


def run_episode(rec: Recording, ego_id: int, cfg: EpisodeConfig, with_policy: bool) -> tuple[int, float]:
    """(ticks, seconds) of one episode driven to its end."""
    policy = MobilPolicy()
    t0 = CLOCK()
    ep = Episode(rec, ego_id, cfg)
    while not ep.done:
        ep.apply(policy(ep.observe()) if with_policy else Action.LK)
    return ep.tick, CLOCK() - t0


def naive_ticks_per_s(rec: Recording, ego_id: int, cfg: EpisodeConfig, n_ticks: int) -> float:
    """The baseline: the same tick (IDM + PID + step + overlap + leader) with a Python loop over vehicles."""
    t = rec.tracks
    d = int(rec.vehicles.loc[ego_id, "drivingDirection"])
    tracks = {}
    for vid, g in t[t["direction"] == d].groupby("id"):
        if vid == ego_id:
            continue
        tracks[int(vid)] = (int(g["frame"].iloc[0]), g["x_m"].to_numpy().tolist(), g["y_m"].to_numpy().tolist(),
                            g["vx_mps"].to_numpy().tolist(), float(g["length_m"].iloc[0]),
                            float(g["width_m"].iloc[0]))
    first = rec.track(ego_id).iloc[0]
    ego = VehicleState(float(first["x_m"]), float(first["y_m"]), float(first["vx_mps"]), 0.0,
                       length_m=float(first["length_m"]), width_m=float(first["width_m"]))
    f0, dt_s, pid = int(first["frame"]), rec.dt_s, PID(cfg.pid)
    target_y = ego.y_m
    t0 = CLOCK()
    for k in range(n_ticks):
        frame = f0 + k
        gap, v_lead = None, None
        for f_first, xs, ys, vxs, length, width in tracks.values():  # leader search
            i = frame - f_first
            if 0 <= i < len(xs) and xs[i] > ego.x_m and abs(ys[i] - ego.y_m) < (width + ego.width_m) / 2 + 1.0:
                g = xs[i] - ego.x_m - (length + ego.length_m) / 2
                if gap is None or g < gap:
                    gap, v_lead = g, vxs[i]
        ax = idm_acceleration(ego.vx_mps, gap, v_lead, cfg.idm)
        ay = pid.update(target_y - ego.y_m, -ego.vy_mps, dt_s)
        step(ego, ax, ay, dt_s, cfg.limits)
        for f_first, xs, ys, _vxs, length, width in tracks.values():  # collisions
            i = frame + 1 - f_first
            if 0 <= i < len(xs) and abs(xs[i] - ego.x_m) < (length + ego.length_m) / 2 and \
                    abs(ys[i] - ego.y_m) < (width + ego.width_m) / 2:
                pass  # counted, like the real tick, but not acted on here
    return n_ticks / (CLOCK() - t0)


def vehicles_per_frame(rec: Recording, direction: int) -> float:
    t = rec.tracks
    return float(t[t["direction"] == direction].groupby("frame").size().mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and episodes")
    ap.add_argument("--sizes", default="10,30,100,300", help="vehicles on the road")
    ap.add_argument("--sample", type=Path, default=None, help="recording folder for the full-traffic figure "
                    "(default: the shipped sample, recording 5 or the first one)")
    ap.add_argument("--wall", action="store_true", help="time with the wall clock instead of CPU time")
    args = ap.parse_args()
    global CLOCK
    if args.wall:
        CLOCK = time.perf_counter
    repeats = 3 if args.quick else 5
    sizes = [int(s) for s in args.sizes.split(",")]
    try:  # one core, as the issue asks
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        pinned = f"pinned to CPU {min(os.sched_getaffinity(0))}"
    except (AttributeError, OSError):
        pinned = "not pinned"
    print(f"# bench/sim.py  {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M UTC}")
    print(f"machine: {_cpu()}, {os.cpu_count()} cores ({pinned}), {platform.system()} {platform.release()}; "
          f"Python {platform.python_version()}, numpy {np.__version__}; OMP_NUM_THREADS="
          f"{os.environ.get('OMP_NUM_THREADS')}; dynamics at 25 Hz, decisions every 1 s; "
          f"median of {repeats} runs; clock: {'wall' if args.wall else 'process CPU time'}; "
          f"load average {os.getloadavg()[0]:.1f}")
    cfg = EpisodeConfig(min_road_ahead_m=0.0, max_time_s=60.0)

    print("\n## Growth with the number of vehicles on the ego's carriageway (synthetic, all present every frame)")
    print(f"{'vehicles':>8} {'ticks':>6} {'vectorised ticks/s':>19} {'+ MOBIL+obs ticks/s':>20} "
          f"{'Python-loop baseline':>21} {'speed-up':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            folder = write_scene(Path(tmp) / f"n{n}", dense_traffic_specs(n), n_frames=1501, recording_id=1)
            rec = read_recording(folder, recording_id=1)
            present = vehicles_per_frame(rec, 2) - 1  # minus the ego's recorded vehicle
            lk = [run_episode(rec, 1, cfg, False) for _ in range(repeats)]
            mob = [run_episode(rec, 1, cfg, True) for _ in range(repeats)]
            ticks = lk[0][0]
            v = statistics.median(k / s for k, s in lk)
            vm = statistics.median(k / s for k, s in mob)
            base = statistics.median(naive_ticks_per_s(rec, 1, cfg, 300 if n <= 100 else 150) for _ in range(repeats))
            print(f"{present:8.0f} {ticks:6d} {v:19,.0f} {vm:20,.0f} {base:21,.0f} {v / base:8.1f}x")

    print("\n## A full recording's traffic")
    from sim.data import sample

    folder = args.sample or sample.SAMPLE_DIR
    from sim.data.highd import find_recordings

    files = find_recordings(folder)
    pick = next((f for f in files if f.recording_id in sample.HELDOUT_IDS), files[0])
    rec = read_recording(pick)
    n_eps = 10 if args.quick else 30
    pairs = sample_episodes([rec], n_eps, seed=0, config=EpisodeConfig())
    lk = [run_episode(rec, e, EpisodeConfig(), False) for _, e in pairs]
    mob = [run_episode(rec, e, EpisodeConfig(), True) for _, e in pairs]
    per_frame = {d: vehicles_per_frame(rec, d) for d in (1, 2)}
    print(f"recording {rec.recording_id} of {folder}: {len(rec.vehicles)} vehicles, "
          f"{rec.tracks['frame'].nunique()} frames, mean vehicles per frame per carriageway "
          f"{per_frame[1]:.1f} / {per_frame[2]:.1f}, road {rec.carriageways[2].x_extent_m:.0f} m")
    for name, runs in (("IDM keep-lane", lk), ("IDM + MOBIL, observation each decision", mob)):
        rates = [k / s for k, s in runs]
        total = sum(k for k, _ in runs) / sum(s for _, s in runs)
        print(f"{name}: {len(runs)} episodes, {sum(k for k, _ in runs)} ticks, median {statistics.median(rates):,.0f}"
              f" ticks/s per episode, overall {total:,.0f} ticks/s (incl. episode set-up)")
    base = statistics.median(naive_ticks_per_s(rec, e, EpisodeConfig(), 300) for _, e in pairs[:repeats])
    print(f"Python-loop baseline on the same recording: {base:,.0f} ticks/s "
          f"(vectorised / baseline = {statistics.median(k / s for k, s in lk) / base:.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
