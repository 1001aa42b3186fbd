#!/usr/bin/env bash
# The README's test command: set up, make sure Redis answers, run the whole suite.
# Fails when a test fails or when no test ran (pytest exit code 5).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/redis.sh
bash scripts/ensure-docker-compose.sh  # tests validate docker-compose.yml with it
export SDL_VIDEODRIVER=dummy HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ $rc -eq 5 ]; then echo "no test ran: failing" >&2; exit 1; fi
exit $rc
