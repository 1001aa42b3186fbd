#!/usr/bin/env bash
# The robustness table's data: every traffic family's held-out recordings (seed 100, two of
# 120 s each, generated with SUMO into out/families/NAME), evaluated with DQN, IDM keep-lane and
# IDM + MOBIL in replayed and in reactive traffic, written to docs/results/family_NAME[_reactive].json
# (which scripts/render_results.py turns into the README's table).
#
#   bash scripts/families.sh                               # the shipped checkpoint, into docs/results
#   CHECKPOINT=runs/mix/dqn.pt RESULTS=out/mix-eval bash scripts/families.sh   # a candidate, elsewhere
set -euo pipefail
cd "$(dirname "$0")/.."
HL=.venv/bin/highwayllm
RESULTS=${RESULTS:-docs/results}
EPISODES=${EPISODES:-100}
FAMILIES=${FAMILIES:-"free dense trucks assertive two-lane five-lane"}
CKPT_ARGS=()
[ -n "${CHECKPOINT:-}" ] && CKPT_ARGS=(--checkpoint "$CHECKPOINT")
mkdir -p "$RESULTS"
for f in $FAMILIES; do
  data=out/families/$f
  if [ ! -f "$data/02_tracks.csv.gz" ]; then
    echo "[families] generating $f (2 recordings of 120 s, seed 100) into $data"
    $HL data generate --out "$data" --family "$f" --recordings 2 --seed 100 --duration-s 120 >/dev/null
  fi
  for mode in replayed reactive; do
    suffix=""; flags=()
    [ "$mode" = reactive ] && { suffix=_reactive; flags=(--reactive); }
    echo "[families] $f, $mode traffic -> $RESULTS/family_$f$suffix.json"
    OMP_NUM_THREADS=1 $HL train evaluate --recordings "$data" --episodes "$EPISODES" --continue-after-collision \
      --min-road-ahead-m 200 "${flags[@]}" "${CKPT_ARGS[@]}" --json "$RESULTS/family_$f$suffix.json"
  done
done
