#!/usr/bin/env bash
# The README's main job, end to end and offline on the embedded defaults:
#   set up .venv -> build the knowledge base from the shipped sample when missing ->
#   start Redis when it is installed (else run with the cache off, and say so) ->
#   start the service with uvicorn on loopback -> run the closed-loop experiment with
#   the local LLM -> stop what it started -> print where the report is.
# Extra arguments go to `highwayllm experiment` (e.g. --episodes 50 for the full size).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
PORT=${HIGHWAYLLM_PORT:-8765}
OUT=${HIGHWAYLLM_OUT:-$ROOT/out/experiment}
KB=${HIGHWAYLLM_KB_DIR:-$ROOT/artifacts/kb}
step() { printf '\n\033[1m==> %s\033[0m\n' "$*"; }

step "1/5 set-up (.venv, packages; llama-cpp-python builds once, ~4 min)"
bash scripts/setup.sh
HW=.venv/bin/highwayllm
export OMP_NUM_THREADS=1 HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1 SDL_VIDEODRIVER=dummy

step "2/5 knowledge base and the fine-tuned LLM"
if [ -f "$KB/manifest.json" ]; then echo "using $KB"; else $HW kb build --out "$KB"; fi
if [ "${HIGHWAYLLM_LLM_BACKEND:-local}" = local ] && [ "${HIGHWAYLLM_LLM_ADAPTER:-true}" != false ]; then
  # The shipped LoRA adapter merged into the base and requantised (once; cached): the model /plan uses.
  echo "fine-tuned models (planner, judge): $($HW llm merge | tr "\n" " ")"
fi

step "3/5 Redis"
STARTED_REDIS=0
CACHE=true
if bash scripts/redis.sh 2>/dev/null; then
  :
elif HIGHWAYLLM_NO_INSTALL=1 bash scripts/redis.sh; then
  :
else
  echo "Redis is not available: running with the retrieval cache OFF"
  CACHE=false
fi

step "4/5 service on 127.0.0.1:$PORT (uvicorn, local LLM)"
mkdir -p "$OUT"
if (exec 3<>/dev/tcp/127.0.0.1/$PORT) 2>/dev/null; then
  echo "port $PORT is already in use: stop what listens there or set HIGHWAYLLM_PORT" >&2; exit 1
fi
HIGHWAYLLM_KB_DIR="$KB" HIGHWAYLLM_CACHE_ENABLED=$CACHE HIGHWAYLLM_LLM_BACKEND=${HIGHWAYLLM_LLM_BACKEND:-local} \
  $HW serve --host 127.0.0.1 --port "$PORT" > "$OUT/service.log" 2>&1 &
SERVICE_PID=$!
cleanup() { kill "$SERVICE_PID" 2>/dev/null || true; wait "$SERVICE_PID" 2>/dev/null || true; }
trap cleanup EXIT
for i in $(seq 120); do
  if .venv/bin/python -c "import httpx,sys; sys.exit(httpx.get('http://127.0.0.1:$PORT/readyz', timeout=1).status_code not in (200, 503))" 2>/dev/null; then
    echo "service up after ${i}s: $(.venv/bin/python -c "import httpx; print(httpx.get('http://127.0.0.1:$PORT/readyz').text)")"
    break
  fi
  kill -0 "$SERVICE_PID" 2>/dev/null || { echo "service died; see $OUT/service.log" >&2; tail -20 "$OUT/service.log" >&2; exit 1; }
  sleep 1
done

step "5/5 experiment"
# One episode at a time: the one service (and its one LLM) then answers one client, so the
# latencies in the report are a lone client's (pass --workers 2 after it to run in parallel).
# A fresh measurement every time (--no-resume): the report's latencies are of this run.
$HW experiment --service-url "http://127.0.0.1:$PORT" --out "$OUT" --workers 1 --no-resume "$@"
echo
echo "report: $OUT/report.md"
