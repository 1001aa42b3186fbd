"""Lane keeping's clearance, measured: every evaluated policy (DQN, DQN + gap rule, IDM keep-lane,
IDM + MOBIL) with the ego's lane keeping steering to the lane's centre
(``EpisodeConfig.lane_keep_clearance_m`` 0) and moving over within its lane to keep clear of a
vehicle alongside (the default and other clearances), on traffic families' evaluation recordings.

Same episodes as ``scripts/families.sh`` (100 per family, seed 1234, replayed traffic, episodes go
on after a collision, 200 m of road ahead); both starts: at the section's entry (blind) and with
200 m of recorded road behind (rear in view).  Writes ``docs/results/lane_keep_clearance.json``.

    .venv/bin/python scripts/lane_keep_clearance.py                       # congested, ~6 min
    .venv/bin/python scripts/lane_keep_clearance.py --families congested,trucks --clearances-m 0,0.5,1
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ablation_rows import arm_row, family_names  # noqa: E402

from service.policy import load_policy  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.episode import EpisodeConfig  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402
from training.evaluate import policies, run_policy  # noqa: E402

STARTS = {"blind start": 0.0, "rear in view": 200.0}  # EpisodeConfig.min_road_behind_m [m]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", default="congested", help="comma-separated families (default: congested)")
    ap.add_argument("--data", type=Path, default=ROOT / "out/families", help="folder of FAMILY/ recordings")
    ap.add_argument("--clearances-m", default=f"0,{EpisodeConfig().lane_keep_clearance_m:g}",
                    help="comma-separated lane_keep_clearance_m values [m] (0: always the lane's centre)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/results/lane_keep_clearance.json")
    args = ap.parse_args(argv)
    names = family_names(ap, args.families, args.data)
    try:
        clearances = [float(v) for v in args.clearances_m.split(",") if v]
    except ValueError:
        ap.error(f"--clearances-m: {args.clearances_m!r} is not a comma-separated list of numbers")
    if not clearances or min(clearances) < 0:
        ap.error(f"--clearances-m: {args.clearances_m!r}: give one or more values >= 0")
    policy = load_policy()
    acts = policies(policy)
    out: dict[str, dict[str, dict[str, dict[str, dict[str, float]]]]] = {}
    for name in names:
        recs = {r.recording_id: r for r in read_folder(args.data / name)}
        for start, behind in STARTS.items():
            base = EpisodeConfig(record_trace=False, stop_on_collision=False, min_road_ahead_m=200,
                                 min_road_behind_m=behind)
            pairs = sample_episodes(list(recs.values()), 100, 1234, base)  # the same episodes in every arm
            for c in clearances:
                cfg = replace(base, lane_keep_clearance_m=c)
                for label, act in acts.items():
                    agg = run_policy(label, act, recs, pairs, cfg, progress=False).aggregate
                    row = out.setdefault(name, {}).setdefault(start, {}).setdefault(f"{c:g} m", {})[label] = \
                        arm_row(agg)
                    print(f"{name:10s} {start:12s} clearance {c:4g} m  {label:15s} at-fault "
                          f"{row['at_fault_collisions']:2d} ({row['at_fault_per_100km']:5.2f} / 100 km), rear-ended "
                          f"{row['rear_ended_by_replay']:3d}, cut in on {row['cut_ins_by_replay']:2d}, "
                          f"{row['mean_speed_kmh']:5.1f} km/h, {row['lane_changes_per_episode']:.2f} lane changes "
                          f"/ episode", flush=True)
    args.out.write_text(json.dumps({"policy": policy.version, "seed": 1234, "episodes": 100,
                                    "families": out}, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
