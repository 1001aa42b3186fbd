#!/usr/bin/env bash
# Make sure `docker-compose` is on PATH (Debian's docker-compose package), so that
# tests/test_compose.py can validate docker-compose.yml. No Docker engine is needed:
# `docker-compose config` only reads and interpolates the file.
# Set HIGHWAYLLM_NO_INSTALL=1 to only check. Prints the version or exits non-zero.
set -euo pipefail
if ! command -v docker-compose >/dev/null; then
  if [ "${HIGHWAYLLM_NO_INSTALL:-0}" = 1 ]; then echo "docker-compose: not installed" >&2; exit 1; fi
  if ! command -v apt-get >/dev/null; then
    echo "docker-compose: not installed and no apt-get here; install docker-compose by hand" >&2; exit 1
  fi
  echo "docker-compose: installing Debian's docker-compose"
  SUDO=""
  if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi
  ($SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq docker-compose) >/dev/null
fi
echo "docker-compose: $(docker-compose version --short 2>/dev/null || docker-compose --version)"
