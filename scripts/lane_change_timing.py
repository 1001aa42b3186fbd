"""When the shipped DQN changes lanes against IDM + MOBIL, episode by episode, on one family's
evaluation recordings: each policy's per-episode mean speed, lane changes and the time of the first
lane change it asked for, how much of the DQN's speed difference comes from the episodes where
MOBIL asked earlier, and how many of MOBIL's lane-change starts the service's gap rule (which the
DQN's training charges: ``service.policy.shield.rule_vetoes``) would veto in the first 3 s and later; and
MOBIL behind that rule (``training.evaluate.with_gap_rule``; its "asked" are the lane changes the
rule let start), to tell what the rule's caution costs from what the DQN waits beyond it.

Same episodes as ``scripts/families.sh`` (100, seed 1234, 200 m of road ahead, going on after a
collision, replayed traffic); ``--min-road-behind-m 200`` for the rear in view. Writes
``docs/results/lane_change_timing_FAMILY[_rear].json`` (``--out``: elsewhere).

    .venv/bin/python scripts/lane_change_timing.py --family short      # ~1 min
    .venv/bin/python scripts/lane_change_timing.py --checkpoint runs/mix/dqn.pt --out out/timing.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ablation_rows import family_names  # noqa: E402

from client.models import Action, Observation  # noqa: E402
from service.policy import DEFAULT_CHECKPOINT, load_policy  # noqa: E402
from service.policy.shield import rule_vetoes  # noqa: E402
from sim.data.highd import Recording, read_folder  # noqa: E402
from sim.episode import Episode, EpisodeConfig  # noqa: E402
from sim.policies import MobilPolicy  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402
from training.evaluate import with_gap_rule  # noqa: E402

#: "Early": a lane-change start before this time into the episode [s].
EARLY_S = 3.0


def drive(rec: Recording, ego: int, act: Callable[[Observation], Action],
          cfg: EpisodeConfig) -> dict[str, float | None]:
    """One episode: mean speed [km/h], lane changes, the first lane change asked for [s] (None: none),
    and the lane-change starts asked for before and after ``EARLY_S`` with how many of each the gap
    rule vetoes."""
    ep = Episode(rec, ego, cfg)
    first = None
    starts = {"early": 0, "early_rule_vetoes": 0, "later": 0, "later_rule_vetoes": 0}
    while not ep.done:
        obs = ep.observe()
        action = act(obs)
        if action is not Action.LK and not ep.lane_change_in_progress:
            first = obs.time_s if first is None else first
            when = "early" if obs.time_s < EARLY_S else "later"
            starts[when] += 1
            starts[f"{when}_rule_vetoes"] += rule_vetoes(obs, action)
        ep.apply(action)
    m = ep.metrics()
    return {"mean_speed_kmh": m.mean_speed_kmh, "lane_changes": m.lane_changes, "first_lane_change_s": first,
            "duration_s": m.duration_s, **starts}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="short", help="folder under --data (default: short)")
    ap.add_argument("--data", type=Path, default=ROOT / "out/families", help="folder of FAMILY/ recordings")
    ap.add_argument("--min-road-behind-m", type=float, default=0.0, help="start this far into the section [m]")
    ap.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT,
                    help="the DQN (default: the shipped checkpoint)")
    ap.add_argument("--out", type=Path, default=None,
                    help="the JSON to write (default: docs/results/lane_change_timing_FAMILY[_rear].json)")
    args = ap.parse_args(argv)
    families = family_names(ap, args.family, args.data)
    if len(families) != 1:
        ap.error(f"--family: one family, got {args.family!r}")
    family = families[0]
    if args.min_road_behind_m < 0:
        ap.error("--min-road-behind-m must be >= 0")
    if not args.checkpoint.is_file():
        ap.error(f"--checkpoint: no file {args.checkpoint}")
    cfg = EpisodeConfig(record_trace=False, stop_on_collision=False, min_road_ahead_m=200,
                        min_road_behind_m=args.min_road_behind_m)
    recs = {r.recording_id: r for r in read_folder(args.data / family)}
    pairs = [(int(r), int(e)) for r, e in sample_episodes(list(recs.values()), 100, 1234, cfg)]
    policy = load_policy(args.checkpoint)
    mobil = MobilPolicy()
    mobil_rule = with_gap_rule(mobil)
    episodes = []
    for rid, ego in pairs:
        dqn = drive(recs[rid], ego, lambda obs: policy.decide(obs).action, cfg)
        ref = drive(recs[rid], ego, mobil, cfg)
        ruled = drive(recs[rid], ego, mobil_rule, cfg)
        episodes.append({"recording": rid, "ego": ego, "dqn": dqn, "mobil": ref, "mobil_gap_rule": ruled})
    n = len(episodes)

    def diff(e: dict) -> float:
        return e["dqn"]["mean_speed_kmh"] - e["mobil"]["mean_speed_kmh"]

    def earlier(e: dict) -> bool:  # MOBIL asked for a lane change before the DQN did (or the DQN never)
        m, d = e["mobil"]["first_lane_change_s"], e["dqn"]["first_lane_change_s"]
        return m is not None and (d is None or m < d)

    arms = ("dqn", "mobil", "mobil_gap_rule")
    firsts = {k: [e[k]["first_lane_change_s"] for e in episodes if e[k]["first_lane_change_s"] is not None]
              for k in arms}
    out = {"policy": policy.version, "family": family, "seed": 1234, "episodes": n,
           "min_road_behind_m": args.min_road_behind_m,
           "mean_speed_kmh": {k: sum(e[k]["mean_speed_kmh"] for e in episodes) / n for k in arms},
           "mean_speed_difference_kmh": sum(map(diff, episodes)) / n,
           "of_it_where_mobil_asked_earlier_kmh": sum(diff(e) for e in episodes if earlier(e)) / n,
           "episodes_where_mobil_asked_earlier": sum(map(earlier, episodes)),
           "first_lane_change_s_median": {k: statistics.median(v) if v else None for k, v in firsts.items()},
           "episodes_with_a_lane_change": {k: len(v) for k, v in firsts.items()},
           "lane_change_starts": {k: {f: sum(e[k][f] for e in episodes) for f in
                                      ("early", "early_rule_vetoes", "later", "later_rule_vetoes")}
                                  for k in arms},
           "per_episode": episodes}
    print(f"{family}: DQN - MOBIL {out['mean_speed_difference_kmh']:+.2f} km/h over {n} episodes, "
          f"{out['of_it_where_mobil_asked_earlier_kmh']:+.2f} of it from the "
          f"{out['episodes_where_mobil_asked_earlier']} where MOBIL asked for a lane change first; first lane "
          f"change asked, median: DQN {out['first_lane_change_s_median']['dqn']} s "
          f"({len(firsts['dqn'])} episodes), MOBIL {out['first_lane_change_s_median']['mobil']} s "
          f"({len(firsts['mobil'])})")
    for k, c in out["lane_change_starts"].items():
        print(f"  {k}: {out['mean_speed_kmh'][k]:.2f} km/h, first lane change asked after a median "
              f"{out['first_lane_change_s_median'][k]} s; lane-change starts before {EARLY_S:g} s "
              f"{c['early']} (the gap rule vetoes "
              f"{c['early_rule_vetoes']}), later {c['later']} (vetoes {c['later_rule_vetoes']})")
    suffix = "_rear" if args.min_road_behind_m > 0 else ""
    path = args.out or ROOT / f"docs/results/lane_change_timing_{family}{suffix}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
