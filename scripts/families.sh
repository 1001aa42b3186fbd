#!/usr/bin/env bash
# The robustness table's data: every traffic family's held-out recordings (seed 100, two of
# 120 s each, generated with SUMO into out/families/NAME), evaluated with DQN, DQN + gap rule, IDM
# keep-lane and IDM + MOBIL in replayed and in reactive traffic, written to docs/results/family_NAME[_reactive].json
# (which scripts/render_results.py turns into the README's table), and every family's traffic
# statistics beside highD's to docs/results/family_stats.json (python -m sim.data.sample FOLDER).
#
#   bash scripts/families.sh                               # the shipped checkpoint, into docs/results
#   CHECKPOINT=runs/mix/dqn.pt RESULTS=out/mix-eval bash scripts/families.sh   # a candidate, elsewhere
#   NO_BASELINES=1 CHECKPOINT=runs/previous/dqn.pt RESULTS=docs/results/dqn_previous bash scripts/families.sh
#                                                          # the previous checkpoint alone (its comparison)
#   MIN_ROAD_BEHIND=200 TRAFFIC=replayed RESULTS=docs/results/families_rear bash scripts/families.sh
#                                                          # episodes that start with the rear in view
set -euo pipefail
cd "$(dirname "$0")/.."
HL=.venv/bin/highwayllm
RESULTS=${RESULTS:-docs/results}
EPISODES=${EPISODES:-100}
WORKERS=${WORKERS:-1}  # evaluation worker processes (the figures do not depend on it)
TRAFFIC=${TRAFFIC:-"replayed reactive"}
MIN_ROAD_BEHIND=${MIN_ROAD_BEHIND:-0}  # [m] 0: episodes start at the section's entry
FAMILIES=${FAMILIES:-$(.venv/bin/python -c "from sim.data.families import FAMILIES; print(' '.join(FAMILIES))")}
CKPT_ARGS=()
[ -n "${CHECKPOINT:-}" ] && CKPT_ARGS=(--checkpoint "$CHECKPOINT")
[ -n "${NO_BASELINES:-}" ] && CKPT_ARGS+=(--no-baselines)  # the DQN alone (a candidate, the previous one)
mkdir -p "$RESULTS"
for f in $FAMILIES; do
  data=out/families/$f
  if [ ! -f "$data/02_tracks.csv.gz" ]; then
    echo "[families] generating $f (2 recordings of 120 s, seed 100) into $data"
    $HL data generate --out "$data" --family "$f" --recordings 2 --seed 100 --duration-s 120 >/dev/null
  fi
  for mode in $TRAFFIC; do
    suffix=""; flags=()
    [ "$mode" = reactive ] && { suffix=_reactive; flags=(--reactive); }
    echo "[families] $f, $mode traffic -> $RESULTS/family_$f$suffix.json"
    OMP_NUM_THREADS=1 $HL train evaluate --recordings "$data" --episodes "$EPISODES" --continue-after-collision \
      --min-road-ahead-m 200 --min-road-behind-m "$MIN_ROAD_BEHIND" --workers "$WORKERS" "${flags[@]}" "${CKPT_ARGS[@]}" --json "$RESULTS/family_$f$suffix.json"
  done
done
if [ "$RESULTS" = docs/results ]; then
  .venv/bin/python - <<'PY'
import json
from pathlib import Path
from sim.data.families import FAMILIES
from sim.data.highd import find_recordings
from sim.data.sample import pooled_statistics
# Merged into what is there: a run of some FAMILIES updates their rows and keeps the others'.
path = Path("docs/results/family_stats.json")
old = json.loads(path.read_text()) if path.exists() else {}
new = {f: {k: round(v, 3) for k, v in pooled_statistics(find_recordings(Path("out/families") / f)).items()}
       for f in FAMILIES if (Path("out/families") / f).is_dir()}
path.write_text(json.dumps({f: new.get(f, old.get(f)) for f in FAMILIES if f in new or f in old}, indent=1) + "\n")
print("[families] statistics -> docs/results/family_stats.json")
PY
fi
