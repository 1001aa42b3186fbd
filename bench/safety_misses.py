"""Where the gap rule's misses come from: the unsafe held-out lane changes it lets run, by the
place of the hazard's vehicle at the decision.

The same windows as ``bench/safety.py`` builds (100 DQN + driver episodes of the held-out
recordings, seed 1234), labelled by rollout (``sim.labels``).  For each unsafe window the
service's gap rule (``service.safety.gap_acceptance``, the default configuration) lets run, the
new follower of the rollout (the vehicle that had to brake, or closed on the ego) is looked up
in the traffic at the decision: not there yet (it entered the recorded section afterwards), in
the target lane, two lanes over, in the ego's lane, or no follower at all (a TTC to the leader);
for the default rule and for the rule without its phantom follower (``PredictionConfig``).

    .venv/bin/python bench/safety_misses.py     # ~1 min
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from client.models import Action  # noqa: E402
from service.planner import PlannerConfig  # noqa: E402
from service.safety import gap_acceptance  # noqa: E402
from sim.data.highd import read_folder  # noqa: E402
from sim.data.sample import HELDOUT_IDS, SAMPLE_DIR  # noqa: E402
from sim.episode import Episode, EpisodeConfig  # noqa: E402
from sim.labels import LabelRule, label_episode, recorded_driver  # noqa: E402
from training.finetune.judge_data import dqn_proposer, label_tasks  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def where(ep: Episode, action: Action, follower_id: int | None) -> str:
    """The place of the rollout's new follower in the traffic now, relative to the target lane."""
    if follower_id is None:
        return "no new follower (a TTC to the leader)"
    tr = ep.traffic()
    hit = np.flatnonzero(tr.ids == follower_id)
    if len(hit) == 0:
        return "not in the recording yet (entered behind the ego after the decision)"
    step = -1 if action is Action.LLC else 1
    offset = (int(tr.lane[hit[0]]) - ep.lane) * step
    return {0: "the ego's lane (changing with the ego)", 1: "the target lane",
            2: "two lanes over (cutting in)"}.get(offset, f"{offset} lanes over")


def main() -> int:
    t0 = time.perf_counter()
    recs = {r.recording_id: r for r in read_folder(SAMPLE_DIR, list(HELDOUT_IDS))}
    config, episodes, seed = EpisodeConfig(), 100, 1234
    default = PlannerConfig()
    rules = {"default": default,
             "no phantom follower": replace(default, prediction=replace(default.prediction, phantom_follower=False))}
    # The episodes of training.finetune.judge_data.build_windows, labelled in-process to keep the episode at hand.
    tasks = label_tasks(list(recs.values()), episodes, seed, config)
    proposers = {"dqn": dqn_proposer(), "driver": recorded_driver()}
    counts: dict[str, Counter[str]] = {name: Counter() for name in rules}
    windows = unsafe = 0
    for origin, rid, ego in tasks:
        ep = Episode(recs[rid], ego, config)
        for w in label_episode(ep, proposers[origin], origin, LabelRule()):
            windows += 1
            unsafe += w.label.unsafe
            if not w.label.unsafe:
                continue
            for name, cfg in rules.items():
                if gap_acceptance(w.observation, w.label.action, cfg).ok:
                    counts[name][where(ep, w.label.action, w.label.lane_change.follower_id)] += 1
    places = sorted({k for c in counts.values() for k in c}, key=lambda k: (-counts["no phantom follower"][k], k))
    lines = [f"# The gap rule's misses on the held-out rollout labels ({time.strftime('%Y-%m-%d')})", "",
             f"{windows} windows, {unsafe} unsafe; the unsafe ones the rule lets run, by where the rollout's new "
             "follower was at the decision:", "",
             "| the hazard's vehicle at the decision | " + " | ".join(f"misses, {n}" for n in rules) + " |",
             "|---|" + "---|" * len(rules),
             *(f"| {k} | " + " | ".join(str(counts[n][k]) for n in rules) + " |" for k in places),
             "| all | " + " | ".join(str(sum(counts[n].values())) for n in rules) + " |", "",
             f"Command: `.venv/bin/python bench/safety_misses.py`; {time.perf_counter() - t0:.0f} s.", ""]
    text = "\n".join(lines)
    print(text)
    out = ROOT / "bench/results/safety_misses.md"
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps(
        {"windows": windows, "unsafe": unsafe, "missed": {n: dict(c) for n, c in counts.items()}}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
