"""The safety layer's abort, measured: the DQN behind the deterministic safety layer with and
without ``PlannerConfig.safety_abort``, with the abort run only when the way back passes the rule
(``safety_abort_way_back``), with an abort's return aborted again only then or never
(``safety_abort_return``), and with the RL's own abort unchecked (``safety_check_return`` off), on
each traffic family's evaluation recordings.

Same episodes as ``scripts/families.sh`` (100 per family, seed 1234, replayed traffic, episodes
go on after a collision, 200 m of road ahead at the start); writes
``docs/results/abort_ablation.json`` (at-fault collisions, per 100 km, rear-endings and cut-ins by replayed
cars, mean speed, lane changes).

    .venv/bin/python scripts/abort_ablation.py [--families dense,congested] [--out FILE]
    .venv/bin/python scripts/abort_ablation.py --reactive --out docs/results/abort_ablation_reactive.json
    .venv/bin/python scripts/abort_ablation.py --min-road-behind-m 200 --out docs/results/abort_ablation_rear.json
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

from client.models import Action, Observation  # noqa: E402
from service.planner.config import PlannerConfig  # noqa: E402
from service.policy import load_policy  # noqa: E402
from sim.data.families import FAMILIES  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.episode import EpisodeConfig  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402
from training.evaluate import run_policy, with_gap_rule  # noqa: E402

# Every arm spelled out in full, so that a change of PlannerConfig's defaults does not move them.
_ON = PlannerConfig(safety_abort=True, safety_abort_way_back=False, safety_abort_return="always",
                    safety_check_return=True)
ARMS: dict[str, PlannerConfig] = {
    "abort on": _ON,
    "abort off": replace(_ON, safety_abort=False),
    "abort if the way back is safe": replace(_ON, safety_abort_way_back=True),
    "a return aborted if the way back is safe": replace(_ON, safety_abort_return="way-back"),
    "a return never aborted": replace(_ON, safety_abort_return="never"),
    "RL's abort unchecked": replace(_ON, safety_check_return=False),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", default=",".join(FAMILIES), help="comma-separated families (default: all)")
    ap.add_argument("--data", type=Path, default=ROOT / "out/families", help="folder of FAMILY/ recordings")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/results/abort_ablation.json")
    ap.add_argument("--reactive", action="store_true", help="reactive traffic (sim/reactive.py)")
    ap.add_argument("--min-road-behind-m", type=float, default=0.0,
                    help="start every episode this far into the section [m] (0: at its entry)")
    args = ap.parse_args(argv)
    names = family_names(ap, args.families, args.data)
    cfg = EpisodeConfig(record_trace=False, stop_on_collision=False, min_road_ahead_m=200,
                        min_road_behind_m=args.min_road_behind_m, reactive=args.reactive)
    policy = load_policy()

    def dqn(obs: Observation) -> Action:
        return policy.decide(obs).action

    out: dict[str, dict[str, dict[str, float]]] = {}
    for name in names:
        recs = {r.recording_id: r for r in read_folder(args.data / name)}
        pairs = sample_episodes(list(recs.values()), 100, 1234, cfg)
        out[name] = {}
        for label, rule in ARMS.items():
            agg = run_policy(label, with_gap_rule(dqn, rule), recs, pairs, cfg, progress=False).aggregate
            row = out[name][label] = arm_row(agg)
            print(f"{name:10s} {label:40s} at-fault {row['at_fault_collisions']:2d} "
                  f"({row['at_fault_per_100km']:5.2f} / 100 km), "
                  f"rear-ended {row['rear_ended_by_replay']:2d}  {row['mean_speed_kmh']:6.1f} km/h  "
                  f"{row['lane_changes_per_episode']:.2f} lane changes / episode", flush=True)
    # A run of some families keeps the others' rows when they are of the same policy, seed and episodes.
    head = {"policy": policy.version, "seed": 1234, "reactive": args.reactive,
            "min_road_behind_m": args.min_road_behind_m}
    old = json.loads(args.out.read_text()) if args.out.exists() else {}
    if all(old.get(k) == v for k, v in head.items()):
        out = {f: out.get(f, old["families"].get(f)) for f in FAMILIES if f in out or f in old["families"]}
    args.out.write_text(json.dumps({**head, "families": out}, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
