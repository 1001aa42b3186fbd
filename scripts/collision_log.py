"""The at-fault collisions of "DQN + gap rule" on one traffic family, each with the decisions before it.

The episodes of ``highwayllm train evaluate`` (100 seeded episodes, seed 1234, 200 m of road
ahead, going on after a collision) are driven by the shipped DQN behind the service's
deterministic safety layer (``training.evaluate.with_gap_rule``), with the phantom follower and
without it; for every at-fault collision the decisions of the 4 s before it are listed (what the
DQN proposed, what ran, the layer's reason), so that one can see whether it followed a lane change,
an abort, or none.

    .venv/bin/python scripts/collision_log.py --family congested   # ~3 min; docs/results/collisions_congested.md
    .venv/bin/python scripts/collision_log.py --family congested --min-road-behind-m 200   # ..._rear.md
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.planner.config import PlannerConfig  # noqa: E402
from service.policy import load_policy  # noqa: E402
from service.safety import safety_check  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.episode import Episode, EpisodeConfig  # noqa: E402
from sim.sampling import sample_episodes  # noqa: E402

LOOKBACK_S = 4.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", default="congested", help="folder under out/families (scripts/families.sh)")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--min-road-behind-m", type=float, default=0.0,
                    help="start every episode this far into the section [m] (0: at its entry)")
    ap.add_argument("--out", type=Path, default=None,
                    help="default: docs/results/collisions_FAMILY[_rear].md (_rear with --min-road-behind-m)")
    args = ap.parse_args()
    folder = ROOT / "out/families" / args.family
    if not folder.is_dir():
        ap.error(f"--family {args.family}: no recordings in {folder} (run scripts/families.sh first)")
    recs = {r.recording_id: r for r in read_folder(folder)}
    config = EpisodeConfig(stop_on_collision=False, min_road_ahead_m=200.0, min_road_behind_m=args.min_road_behind_m)
    rear = f", starting {args.min_road_behind_m:g} m into the section" if args.min_road_behind_m else ""
    pairs = sample_episodes(list(recs.values()), args.episodes, 1234, config)
    policy = load_policy()
    default = PlannerConfig()
    rules = {"with the phantom follower (default)": default,
             "without it": replace(default, prediction=replace(default.prediction, phantom_follower=False))}
    lines = [f"# At-fault collisions of DQN + gap rule, family `{args.family}`, replayed traffic{rear}", "",
             f"{len(pairs)} episodes (seed 1234); for each collision the decisions of the {LOOKBACK_S:g} s "
             "before it that proposed or ran a lane change (time [s], DQN's proposal, what ran, the layer's reason).",
             ""]
    for name, rule in rules.items():
        events = []
        for r, e in pairs:
            ep = Episode(recs[int(r)], int(e), config)
            log: list[tuple[float, str, str, str]] = []
            where: dict[int, str] = {}  # collision index -> where the ego and the other were just after it
            while not ep.done:
                obs = ep.observe()
                proposed = policy.decide(obs).action
                out = safety_check(obs, proposed, None, rule)
                log.append((ep.time_s, proposed.value, out.executed_action.value, out.reason))
                ep.apply(out.executed_action)
                for k, c in enumerate(ep.metrics().collisions[len(where):], start=len(where)):
                    where[k] = _where(ep, c.other_id)
            for k, c in enumerate(ep.metrics().collisions):
                if c.kind.at_fault:
                    before = [d for d in log if c.time_s - LOOKBACK_S <= d[0] <= c.time_s
                              and (d[1] != "LK" or d[2] != "LK")]
                    events.append((int(r), int(e), c.kind.value, c.time_s, where.get(k, ""), before))
        lines += [f"## {name}: {len(events)} at-fault collisions", ""]
        for r, e, kind, t, at, before in events:
            lines.append(f"- recording {r}, ego {e}: {kind} at {t:.1f} s{at}")
            lines += [f"  - {d[0]:.0f} s: proposed {d[1]}, ran {d[2]}: {d[3]}" for d in before] or \
                     ["  - no lane change proposed or run in the 4 s before"]
        lines.append("")
    behind = f" --min-road-behind-m {args.min_road_behind_m:g}" if args.min_road_behind_m else ""
    lines.append(f"Command: `.venv/bin/python scripts/collision_log.py --family {args.family}{behind}`")
    text = "\n".join(lines) + "\n"
    path = args.out or ROOT / f"docs/results/collisions_{args.family}{'_rear' if args.min_road_behind_m else ''}.md"
    path.write_text(text)
    print(text)
    return 0


def _where(ep: Episode, other_id: int | None) -> str:
    """The ego's and the other vehicle's position in the section [m] and speed [m/s] at the end of the
    decision period in which they collided (the other by id; it may have left the replay), with the
    other's length and how far its centre is from the nearest lane marking [m]."""
    ego = ep.ego
    text = f" (ego {ego.x_m:.0f} m into the section at {ego.vx_mps:.1f} m/s"
    traffic = ep.traffic()
    hit = np.flatnonzero(traffic.ids == other_id)
    if hit.size:
        i = int(hit[0])
        off = min(abs(float(traffic.y_m[i]) - m) for m in ep.road.markings_y_m)
        text += (f"; vehicle {other_id} at {traffic.x_m[i]:.0f} m, {traffic.vx_mps[i]:.1f} m/s, "
                 f"{traffic.length_m[i]:.0f} m long, its centre {off:.1f} m from a marking")
    return text + ")"


if __name__ == "__main__":
    raise SystemExit(main())
