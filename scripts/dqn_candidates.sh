#!/usr/bin/env bash
# How the shipped DQN was chosen among candidate checkpoints, on recordings that neither training
# (seeds 200+) nor the README's robustness tables (seed 100) use: two recordings of 120 s of every
# traffic family with seed 300 (out/families-val/NAME), 100 episodes per family, replayed traffic,
# starting at the section's entry and 200 m into it, the DQN alone (`train evaluate --no-baselines`).
# Writes out/dqn-candidates/NAME/family_FAMILY[_rear].json and the table $TABLE (docs/results/dqn_candidates.md);
# REACTIVE=1: in reactive traffic instead (`--reactive`), into out/dqn-candidates-reactive/NAME.
#
#   bash scripts/dqn_candidates.sh shipped=service/policy/checkpoints/dqn.pt p50=runs/mix/dqn.pt
#   REACTIVE=1 TABLE=out/candidates_reactive.md bash scripts/dqn_candidates.sh shipped=service/policy/checkpoints/dqn.pt
set -euo pipefail
cd "$(dirname "$0")/.."
HL=.venv/bin/highwayllm
export TABLE=${TABLE:-docs/results/dqn_candidates.md}
TRAFFIC_FLAGS=() CAND_DIR=out/dqn-candidates
[ -n "${REACTIVE:-}" ] && { TRAFFIC_FLAGS=(--reactive); CAND_DIR=out/dqn-candidates-reactive; }
export CAND_DIR TRAFFIC=${REACTIVE:+reactive}
[ $# -gt 0 ] || { echo "usage: $0 NAME=CHECKPOINT [NAME=CHECKPOINT ...]" >&2; exit 2; }
FAMILIES=$(.venv/bin/python -c "from sim.data.families import FAMILIES; print(' '.join(FAMILIES))")
for f in $FAMILIES; do
  data=out/families-val/$f
  [ -f "$data/02_tracks.csv.gz" ] || { echo "[candidates] generating $f (seed 300) into $data"
    $HL data generate --out "$data" --family "$f" --recordings 2 --seed 300 --duration-s 120 >/dev/null; }
done
for spec in "$@"; do
  name=${spec%%=*} ckpt=${spec#*=}
  [ -f "$ckpt" ] || { echo "no checkpoint $ckpt (for $name)" >&2; exit 2; }
  mkdir -p "$CAND_DIR/$name"
  for f in $FAMILIES; do
    for behind in 0 200; do
      suffix=""; [ $behind = 200 ] && suffix=_rear
      json=$CAND_DIR/$name/family_$f$suffix.json
      [ -f "$json" ] && continue  # resumable: delete the folder to measure again
      echo "[candidates] $name, $f, $behind m behind"
      OMP_NUM_THREADS=1 $HL train evaluate --recordings "out/families-val/$f" --episodes 100 --continue-after-collision \
        --min-road-ahead-m 200 --min-road-behind-m $behind --no-baselines --checkpoint "$ckpt" "${TRAFFIC_FLAGS[@]}" --json "$json" >/dev/null
    done
  done
done
.venv/bin/python - "$@" <<'PY'
import json, os, sys
from pathlib import Path
from sim.data.families import FAMILIES
from training.evaluate import SelectionScore

names = [s.split("=", 1)[0] for s in sys.argv[1:]]
SUFFIXES = ("", "_rear")
# runs[name][(family, suffix)]: the DQN's aggregate of one evaluation, read once.
runs = {n: {(f, s): json.loads(Path(os.environ["CAND_DIR"], n, f"family_{f}{s}.json").read_text())["policies"]["DQN"]
            for f in FAMILIES for s in SUFFIXES} for n in names}
lines = ["# DQN candidates on the model-choice recordings (seed 300)", "",
         "At-fault collisions (events) and mean speed [km/h] of the DQN alone, 100 episodes per family, "
         f"{os.environ['TRAFFIC'] or 'replayed'} traffic, episodes of at most 60 s that go on after a collision, 200 m of road ahead; "
         "'entry': episodes start where the ego enters the section, 'rear in view': 200 m into it. "
         "Command: `" + ("REACTIVE=1 " if os.environ["TRAFFIC"] else "") + "bash scripts/dqn_candidates.sh "
         + " ".join(sys.argv[1:]) + "`.", ""]
for suffix, title in zip(SUFFIXES, ("entry", "rear in view")):
    lines += [f"## {title}", "", "| family | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    total = {n: [0, 0.0] for n in names}
    for f in FAMILIES:
        cells = []
        for n in names:
            d = runs[n][f, suffix]
            ev = d["per_100km"]["at_fault_collisions"]["events"]
            total[n][0] += ev
            total[n][1] += d["distance_km"]
            cells.append(f"{ev} ({d['mean_speed_kmh']['mean']:.1f})")
        lines.append(f"| {f} | " + " | ".join(cells) + " |")
    lines.append("| **all** | " + " | ".join(f"**{e}** in {km:.0f} km" for e, km in total.values()) + " |")
    lines.append("")
# The choice: the training's own model-selection score (training.evaluate.SelectionScore), over
# every family and both starts pooled: mean speed - 300 x at-fault/episode - 50 x rear-ended/episode.
score = SelectionScore()
lines += ["## score", "", "`training.evaluate.SelectionScore` over all families and both starts (the score "
          "`train dqn` selects its network with): mean of the runs' mean speeds [km/h] - 300 x at-fault "
          "collisions and cut-ins by replayed cars per episode - 50 x rear-endings by a replayed car per episode.", "",
          "| candidate | at-fault and cut in on | rear-ended by a replayed car | episodes | mean speed [km/h] | score |",
          "|---|---|---|---|---|---|"]
scores = {}
for n in names:
    every = list(runs[n].values())
    eps = sum(r["episodes"] for r in every)
    # Cut-ins by replayed cars weigh as at-fault contacts, as in train dqn's selection (training.evaluate).
    at_fault = sum(r["per_100km"]["at_fault_collisions"]["events"] + r["per_100km"]["cut_in_by_replay"]["events"]
                   for r in every)
    rear = sum(r["per_100km"]["rear_ended_by_replay"]["events"] for r in every)
    speed = sum(r["mean_speed_kmh"]["mean"] for r in every) / len(every)
    scores[n] = score(speed, at_fault / eps, rear / eps)
    lines.append(f"| {n} | {at_fault} | {rear} | {eps} | {speed:.2f} | {scores[n]:.2f} |")
lines += ["", f"Highest score: **{max(scores, key=scores.__getitem__)}**.", ""]
Path(os.environ["TABLE"]).write_text("\n".join(lines))
print("\n".join(lines))
PY
