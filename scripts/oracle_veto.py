"""What a perfect safety judge would cost in speed: the shipped DQN with every lane change it starts
vetoed exactly when its counterfactual rollout label (``sim.labels.label_lane_change``, the ground
truth the judge is trained and scored on) says unsafe, beside the DQN alone (RL+IDM) and behind the
service's deterministic gap rule (what ``/safety-check`` runs by default, the judge's rows being
the rule's), on the same episodes as ``scripts/safety_loops.sh`` (100, seed 0, 200 m of road ahead,
going on after a collision).

The oracle is not a policy anyone could serve: it looks 5 s into the replay's future. It bounds
issue 14's closed-loop targets: no judge that vetoes only unsafe lane changes can make the safety
layer faster than this arm, so where the oracle is slower than RL+IDM the speed target is reachable
only by letting lane changes run that the ground truth labels unsafe.

    .venv/bin/python scripts/oracle_veto.py                                  # congested, blind start, ~3 min
    .venv/bin/python scripts/oracle_veto.py --min-road-behind-m 200          # the rear in view
    .venv/bin/python scripts/oracle_veto.py --reactive
    .venv/bin/python scripts/oracle_veto.py --recordings sim/data/sample --ids 5,6 --min-road-ahead-m 300
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ablation_rows import arm_row  # noqa: E402

from client.models import Action, Observation  # noqa: E402
from service.planner.config import PlannerConfig  # noqa: E402
from service.policy import load_policy  # noqa: E402
from service.safety import safety_check  # noqa: E402
from sim.cli_args import positive_int  # noqa: E402
from sim.data.highd import Recording, read_folder  # noqa: E402
from sim.episode import Episode, EpisodeConfig  # noqa: E402
from sim.labels import LabelRule, label_lane_change  # noqa: E402
from sim.metrics import EpisodeMetrics, aggregate  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402

#: An arm: (observation, the DQN's action now, whether the rollout labels that lane-change start
#: unsafe: None when it starts none) -> the action that runs.
Arm = Callable[[Observation, Action, "bool | None"], Action]


def _starts(ep: Episode, action: Action) -> bool:
    """Whether ``action`` would start a new lane change now (what the safety layer judges)."""
    return action is not Action.LK and not ep.lane_change_in_progress and action in ep.valid_actions()


def oracle_action(obs: Observation, proposed: Action, unsafe: bool | None) -> Action:
    """The perfect judge: LK instead of a lane change start that the rollout labels unsafe."""
    return Action.LK if unsafe else proposed


def run_arm(arm: Arm, recordings: dict[int, Recording], pairs: list[tuple[int, int]], cfg: EpisodeConfig,
            dqn: Callable[[Observation], Action]) -> tuple[list[EpisodeMetrics], dict[str, int]]:
    """Every episode driven by the DQN through ``arm``; with the counts of proposals, unsafe ones
    (by rollout label, rolled out once per proposal) and vetoes among the lane changes the DQN asked
    to start."""
    counts = {"proposed": 0, "unsafe": 0, "vetoed": 0, "unsafe_ran": 0, "safe_vetoed": 0}
    out = []
    for rid, ego in pairs:
        ep = Episode(recordings[rid], ego, cfg)
        while not ep.done:
            obs = ep.observe()
            proposed = dqn(obs)
            unsafe = label_lane_change(ep, proposed, LabelRule()).unsafe if _starts(ep, proposed) else None
            action = arm(obs, proposed, unsafe)
            if unsafe is not None:
                ran = action is proposed
                counts["proposed"] += 1
                counts["unsafe"] += unsafe
                counts["vetoed"] += not ran
                counts["unsafe_ran"] += unsafe and ran
                counts["safe_vetoed"] += (not unsafe) and not ran
            ep.apply(action)
        out.append(ep.metrics())
    return out, counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=Path, default=ROOT / "out/families/congested",
                    help="folder of highD-format recordings (default: the congested family's evaluation ones)")
    ap.add_argument("--ids", default="", help="comma-separated recording ids (default: every one in the folder)")
    ap.add_argument("--episodes", type=positive_int, default=100, help="episodes per arm (default: 100)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the episode draw (default: 0, the safety loops')")
    ap.add_argument("--min-road-ahead-m", type=float, default=200.0, help="road ahead at the start [m] (default: 200)")
    ap.add_argument("--min-road-behind-m", type=float, default=0.0,
                    help="start this far into the section, the rear in view [m] (default: 0, the entry)")
    ap.add_argument("--reactive", action="store_true", help="reactive traffic (sim/reactive.py)")
    ap.add_argument("--out", type=Path, default=None, help="write the arms' figures here as JSON")
    args = ap.parse_args(argv)
    if not args.recordings.is_dir():
        ap.error(f"--recordings: {args.recordings} is not a folder; scripts/safety_loops.sh's header "
                 "generates the congested one")
    try:
        ids = {int(v) for v in args.ids.split(",") if v}
    except ValueError:
        ap.error(f"--ids: {args.ids!r} is not a comma-separated list of integers")
    if min(args.min_road_ahead_m, args.min_road_behind_m) < 0:
        ap.error("--min-road-ahead-m and --min-road-behind-m must be >= 0")
    try:
        listed = read_folder(args.recordings)
    except FileNotFoundError as e:
        ap.error(f"--recordings: {e}")
    recs = {r.recording_id: r for r in listed if not ids or r.recording_id in ids}
    if not recs or (ids and set(ids) - set(recs)):
        ap.error(f"--ids: {sorted(set(ids) - set(recs)) or sorted(ids)} not in {args.recordings}")
    cfg = EpisodeConfig(record_trace=False, stop_on_collision=False, min_road_ahead_m=args.min_road_ahead_m,
                        min_road_behind_m=args.min_road_behind_m, reactive=args.reactive)
    try:
        pairs = [(int(r), int(e)) for r, e in sample_episodes(list(recs.values()), args.episodes, args.seed, cfg)]
    except ValueError:  # no candidate ego
        ap.error(f"no ego vehicle of {args.recordings} has {args.min_road_ahead_m:g} m of road ahead and "
                 f"{args.min_road_behind_m:g} m behind: lower --min-road-ahead-m or --min-road-behind-m")
    policy = load_policy()

    def dqn(obs: Observation) -> Action:
        return policy.decide(obs).action

    rule = PlannerConfig()

    def gap_rule(obs: Observation, proposed: Action, unsafe: bool | None) -> Action:
        # What /safety-check does without an LLM (training.evaluate.with_gap_rule): starts and aborts.
        return safety_check(obs, proposed, None, rule).executed_action

    arms: dict[str, Arm] = {"RL+IDM (the DQN alone)": lambda obs, a, unsafe: a,
                            "oracle: vetoes exactly the unsafe-labelled": oracle_action,
                            "gap rule (the default safety layer's rows)": gap_rule}
    rows = {}
    for name, arm in arms.items():
        ms, counts = run_arm(arm, recs, pairs, cfg, dqn)
        row = rows[name] = arm_row(aggregate(ms)) | counts
        print(f"{name:44s} {row['mean_speed_kmh']:6.2f} km/h, at-fault {row['at_fault_collisions']}, "
              f"lane changes {row['lane_changes_per_episode']:.2f}/ep; proposed {counts['proposed']} "
              f"({counts['unsafe']} unsafe): vetoed {counts['vetoed']}, unsafe ran {counts['unsafe_ran']}, "
              f"safe vetoed {counts['safe_vetoed']}", flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps({
            "policy": policy.version, "recordings": str(args.recordings.relative_to(ROOT)
                                                        if args.recordings.is_relative_to(ROOT) else args.recordings),
            "ids": sorted(recs), "episodes": len(pairs), "seed": args.seed, "min_road_ahead_m": args.min_road_ahead_m,
            "min_road_behind_m": args.min_road_behind_m, "reactive": args.reactive, "arms": rows}, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
