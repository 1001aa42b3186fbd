#!/usr/bin/env bash
# The README's test command: set up, lint and type-check, make sure Redis answers, run the whole suite.
# Fails on a ruff or mypy error (before any test runs), when a test fails or when no test ran
# (pytest exit code 5).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# Both read their configuration from pyproject.toml ([tool.ruff], [tool.mypy]: the packages to check).
echo "[test] ruff check ."
if ! .venv/bin/ruff check .; then
  echo "lint failed: ruff found the problems above (.venv/bin/ruff check --fix . mends the fixable ones)" >&2
  exit 1
fi
echo "[test] mypy"
if ! .venv/bin/mypy; then
  echo "type check failed: mypy found the errors above (client/ and service/ are strict: pyproject.toml)" >&2
  exit 1
fi
bash scripts/redis.sh
bash scripts/ensure-docker-compose.sh  # tests validate docker-compose.yml with it
export SDL_VIDEODRIVER=dummy HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
set +e
.venv/bin/python -m pytest "$@"
rc=$?
set -e
if [ $rc -eq 5 ]; then echo "no test ran: failing" >&2; exit 1; fi
exit $rc
