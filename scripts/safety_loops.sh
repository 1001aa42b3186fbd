#!/usr/bin/env bash
# The safety layer in closed loop: RL+IDM against RL+IDM+LLM_safety (the service with the judge),
# 100 episodes per mode, on the held-out recordings and the congested family, with the episode
# starting at the recorded section's entry (blind behind) and 200 m into it (rear in view), the
# layer's ablations, and the congested runs again in reactive traffic. Copies each report and summary
# to docs/results/safety_loop_NAME{.md,_summary.json}, which scripts/render_results.py turns into the
# README's table. ~1.5 min per run on 2 cores with AVX-512 VNNI, ~2.5 min with AVX2 only.
#
#   bash scripts/safety_loops.sh                 # every run
#   RUNS="heldout congested" bash scripts/safety_loops.sh
#   HIGHWAYLLM_POLICY_CHECKPOINT=service/policy/checkpoints/dqn_shield_reactive.pt RESULTS=out/loops-shield \
#       LOOPS=out/loops-shield/runs RUNS="heldout congested" bash scripts/safety_loops.sh   # another DQN, elsewhere
#
# The congested recordings come from scripts/families.sh, or:
#   .venv/bin/highwayllm data generate --out out/families/congested --family congested --recordings 2 \
#       --seed 100 --duration-s 120
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
CONGESTED=${CONGESTED:-out/families/congested}
RESULTS=${RESULTS:-docs/results}  # where the reports and summaries go (the README's table reads docs/results)
LOOPS=${LOOPS:-out/loops}         # each run's own output folder
ALL="heldout heldout_no_phantom heldout_no_gap_rule heldout_no_llm heldout_rear heldout_rear_no_gap_rule heldout_rear_no_llm
congested congested_no_phantom congested_no_abort congested_no_gap_rule congested_no_llm congested_rear
congested_rear_no_gap_rule congested_rear_no_llm congested_reactive congested_rear_reactive"
RUNS=${RUNS:-$ALL}
# The simulation is lockstep, so what the layer decides must not depend on machine speed: a judge call
# past the service's 2.5 s deadline fails closed (a veto), which happens on a CPU without AVX-512 VNNI
# (the judge 0.7 s p50, 2.9 s max there). The runs give the judge 10 s; its latency is reported as seen.
export HIGHWAYLLM_LLM_TIMEOUT_S=${HIGHWAYLLM_LLM_TIMEOUT_S:-10}
M=(--episodes 100 --modes rl-idm,rl-idm-llm-safety --no-figures)
C=(--recordings "$CONGESTED" --min-road-ahead-m 200 --continue-after-collision)
for run in $RUNS; do
  case $run in
    heldout) env=(); args=() ;;
    heldout_rear) env=(); args=(--min-road-behind-m 200) ;;
    heldout_no_phantom) env=(HIGHWAYLLM_SAFETY_PHANTOM=false); args=() ;;
    heldout_no_gap_rule) env=(HIGHWAYLLM_SAFETY_GAP_RULE=false); args=() ;;
    heldout_rear_no_gap_rule) env=(HIGHWAYLLM_SAFETY_GAP_RULE=false); args=(--min-road-behind-m 200) ;;
    heldout_no_llm) env=(HIGHWAYLLM_LLM_BACKEND=none); args=() ;;
    heldout_rear_no_llm) env=(HIGHWAYLLM_LLM_BACKEND=none); args=(--min-road-behind-m 200) ;;
    congested) env=(); args=("${C[@]}") ;;
    congested_rear) env=(); args=("${C[@]}" --min-road-behind-m 200) ;;
    congested_no_phantom) env=(HIGHWAYLLM_SAFETY_PHANTOM=false); args=("${C[@]}") ;;
    congested_no_abort) env=(HIGHWAYLLM_SAFETY_ABORT=false); args=("${C[@]}") ;;
    congested_no_gap_rule) env=(HIGHWAYLLM_SAFETY_GAP_RULE=false); args=("${C[@]}") ;;
    congested_rear_no_gap_rule) env=(HIGHWAYLLM_SAFETY_GAP_RULE=false); args=("${C[@]}" --min-road-behind-m 200) ;;
    congested_no_llm) env=(HIGHWAYLLM_LLM_BACKEND=none); args=("${C[@]}") ;;
    congested_rear_no_llm) env=(HIGHWAYLLM_LLM_BACKEND=none); args=("${C[@]}" --min-road-behind-m 200) ;;
    # Replayed cars near the ego switch to IDM once their replay would drive into it (sim.reactive).
    congested_reactive) env=(); args=("${C[@]}" --reactive) ;;
    congested_rear_reactive) env=(); args=("${C[@]}" --min-road-behind-m 200 --reactive) ;;
    *) echo "unknown run $run; known:" $ALL >&2; exit 2 ;;
  esac
  if [[ $run == congested* && ! -d $CONGESTED ]]; then
    echo "no congested recordings in $CONGESTED: run scripts/families.sh (or the command in this script's header)" >&2
    exit 2
  fi
  echo "== $run"
  env ${env[@]+"${env[@]}"} HIGHWAYLLM_OUT="$LOOPS/$run" bash scripts/main-job.sh "${M[@]}" ${args[@]+"${args[@]}"}
  mkdir -p "$RESULTS"
  cp "$LOOPS/$run/report.md" "$RESULTS/safety_loop_$run.md"
  cp "$LOOPS/$run/summary.json" "$RESULTS/safety_loop_${run}_summary.json"
done
[ "$RESULTS" != docs/results ] || .venv/bin/python scripts/render_results.py
