"""The phantom follower's speed, measured: the shipped DQN behind the deterministic safety layer with
the assumed follower just out of view at the lane's speed (the faster of the ego's and the target
lane leader's, the default), at the ego's speed (``PredictionConfig.phantom_at_lane_speed`` off, the
assumption before 2026-12-23 23:30 UTC) and at fixed speeds (``phantom_speed_mps``), on one family's
evaluation recordings.

The phantom stands in for a vehicle the sensors cannot see yet (``Observation.visible_behind_m``,
the replay's section entry for the simulator). In congestion the vehicles that enter behind a slow
ego come at the upstream speed, not the ego's: this measures what assuming that costs and gains.
Same episodes as ``scripts/families.sh`` (100, seed 1234, 200 m of road ahead, going on after a
collision, blind start); writes ``docs/results/phantom_speed[_reactive].json``. Every arm but the
default spelled out, so that a change of the default does not move them.

    .venv/bin/python scripts/phantom_speed.py                      # congested, replayed, ~1 min
    .venv/bin/python scripts/phantom_speed.py --reactive           # reactive traffic, ~8 min
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ablation_rows import arm_row  # noqa: E402

from client.models import Action, Observation  # noqa: E402
from service.planner.config import PlannerConfig  # noqa: E402
from service.policy import load_policy  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.episode import EpisodeConfig  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402
from training.evaluate import run_policy, with_gap_rule  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="congested", help="folder under --data")
    ap.add_argument("--data", type=Path, default=ROOT / "out/families", help="folder of FAMILY/ recordings")
    ap.add_argument("--speeds-mps", default="25,36", help="comma-separated phantom speeds [m/s] besides the ego's")
    ap.add_argument("--reactive", action="store_true", help="reactive traffic (sim/reactive.py)")
    ap.add_argument("--out", type=Path, default=None, help="default: docs/results/phantom_speed[_reactive].json")
    args = ap.parse_args(argv)
    if not (args.data / args.family).is_dir():
        ap.error(f"--family {args.family}: no recordings in {args.data / args.family}; "
                 "bash scripts/families.sh generates them")
    try:
        speeds = [float(v) for v in args.speeds_mps.split(",") if v]
    except ValueError:
        ap.error(f"--speeds-mps: {args.speeds_mps!r} is not a comma-separated list of numbers")
    cfg = EpisodeConfig(record_trace=False, stop_on_collision=False, min_road_ahead_m=200, reactive=args.reactive)
    base = PlannerConfig()
    lane = replace(base.prediction, phantom_speed_mps=None, phantom_at_lane_speed=True)
    arms = {"the lane's speed (default)": base,
            "the ego's speed": replace(base, prediction=replace(lane, phantom_at_lane_speed=False))} | {
        f"{v:g} m/s": replace(base, prediction=replace(lane, phantom_speed_mps=v)) for v in speeds}
    policy = load_policy()

    def dqn(obs: Observation) -> Action:
        return policy.decide(obs).action

    recs = {r.recording_id: r for r in read_folder(args.data / args.family)}
    pairs = sample_episodes(list(recs.values()), 100, 1234, cfg)
    rows = {}
    for label, rule in arms.items():
        agg = run_policy(label, with_gap_rule(dqn, rule), recs, pairs, cfg, progress=False).aggregate
        row = rows[label] = arm_row(agg)
        print(f"{args.family} phantom at {label:26s} at-fault {row['at_fault_collisions']:2d}, rear-ended "
              f"{row['rear_ended_by_replay']:3d}, cut in on {row['cut_ins_by_replay']}, "
              f"{row['mean_speed_kmh']:5.1f} km/h, "
              f"{row['lane_changes_per_episode']:.2f} lane changes / episode, {row['km']} km", flush=True)
    out = args.out or ROOT / f"docs/results/phantom_speed{'_reactive' if args.reactive else ''}.json"
    out.write_text(json.dumps({"policy": policy.version, "family": args.family, "seed": 1234,
                               "reactive": args.reactive, "arms": rows}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
