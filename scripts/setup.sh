#!/usr/bin/env bash
# Create .venv and install the project with every extra, offline-capable afterwards.
# Idempotent: re-running only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $PY"
  "$PY" -m venv .venv
fi
PIP=".venv/bin/python -m pip"
$PIP install -q --upgrade pip
# torch first and exactly: an unpinned torch pulls a multi-GB CUDA build.
if ! .venv/bin/python -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null; then
  echo "[setup] installing torch==2.13.0 (CPU)"
  $PIP install -q torch==2.13.0
fi
# llama-cpp-python builds from source here (~3.5 min on 2 cores; pip caches the wheel).
echo "[setup] installing highwayllm[all] (llama-cpp-python may build from source)"
CMAKE_ARGS="${CMAKE_ARGS:--DLLAVA_BUILD=OFF}" $PIP install -q -e ".[all]"
# Debian's chromium for the browser test of /docs (tests/reliability/test_docs_browser.py, Playwright).
if ! command -v chromium >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  echo "[setup] installing Debian's chromium (the browser test of /docs)"
  if ! { $SUDO apt-get install -y -q chromium >/dev/null 2>&1 || { $SUDO apt-get update -q >/dev/null 2>&1 && \
         $SUDO apt-get install -y -q chromium >/dev/null 2>&1; }; }; then
    echo "[setup] could not install chromium with apt-get: the browser test will fail until it is installed" >&2
  fi
fi
echo "[setup] done: $(.venv/bin/python --version), torch $(.venv/bin/python -c 'import torch; print(torch.__version__)')"
