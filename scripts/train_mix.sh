#!/usr/bin/env bash
# The shipped DQN: trained on a mix of traffic families (domain randomisation), as its card
# (service/policy/checkpoints/README.md) records: the shipped sample's training recordings 1-4
# (free flow) plus two generated recordings of 180 s of each family in TRAIN_FAMILIES, with seeds
# (200+) that the evaluation recordings of scripts/families.sh (seed 100) and the model-choice
# recordings (seed 300) never use; the families not listed (assertive, short) are kept out of
# training entirely. A lane change the service's gap rule rejects costs the policy
# --rule-veto-penalty (training/env.py); extra arguments go to `highwayllm train dqn` and win.
#
#   bash scripts/train_mix.sh                 # data into out/mix-train, the run into runs/mix
#   bash scripts/train_mix.sh --seed 1 --rule-veto-penalty 50   # one of the candidates of the card
set -euo pipefail
cd "$(dirname "$0")/.."
HL=.venv/bin/highwayllm
DATA=${DATA:-out/mix-train}
OUT=${OUT:-runs/mix}
TRAIN_FAMILIES=${TRAIN_FAMILIES:-"dense trucks two-lane five-lane congested on-ramp"}
mkdir -p "$DATA"
cp -n sim/data/sample/0[1-4]_*.csv.gz "$DATA"/
id=11 seed=200
for f in $TRAIN_FAMILIES; do
  if [ ! -f "$DATA/$(printf %02d $((id + 1)))_tracks.csv.gz" ]; then
    echo "[mix] generating $f: recordings $id-$((id + 1)), seed $seed"
    $HL data generate --out "$DATA" --family "$f" --recordings 2 --first-id $id --seed $seed >/dev/null
  fi
  id=$((id + 10)) seed=$((seed + 10))
done
echo "[mix] training on $(ls "$DATA"/*_tracks.csv.gz | wc -l) recordings -> $OUT"
OMP_NUM_THREADS=1 $HL train dqn --recordings "$DATA" --out "$OUT" \
  --rule-veto-penalty 20 --min-road-ahead-m 200 --total-steps 100000 "$@"
