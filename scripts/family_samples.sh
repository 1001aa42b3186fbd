#!/usr/bin/env bash
# The shipped family samples (sim/data/family_samples/NAME): one recording of 30 s per traffic
# family, seed 100, so that every family can be read, driven and evaluated without SUMO.
# The evaluation sets of scripts/families.sh are longer (two of 120 s) and are not shipped.
set -euo pipefail
cd "$(dirname "$0")/.."
for f in $(.venv/bin/python -c "from sim.data.families import FAMILIES; print(' '.join(FAMILIES))"); do
  out=sim/data/family_samples/$f
  rm -rf "$out"
  echo "[samples] $f -> $out"
  .venv/bin/highwayllm data generate --out "$out" --family "$f" --recordings 1 --seed 100 --duration-s 30 \
    2>&1 | tr '\r' '\n' | grep "^recording" || true
done
du -sh sim/data/family_samples
