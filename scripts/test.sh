#!/usr/bin/env bash
# Sets up the environment (idempotent) and runs lint plus the whole test suite.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh dev
export PATH="$root/.venv/bin:$PATH"
# System packages the tests need (Chromium for the blind-test page); a no-op once installed.
bash scripts/install-test-deps.sh
# TORCS tests need the simulator; its installer is a no-op once installed.
if [ "${HYBRID_SKIP_TORCS_INSTALL:-0}" != 1 ] && [ -f hybrid_torchrl/apps/torcs/install.py ]; then
  hybrid-torchrl torcs install
fi
ruff check .
ruff format --check .
lint-imports
# One worker per core (pytest-xdist); tests that share a session fixture run on one worker
# (tests/conftest.py). Arguments after the script's name go to pytest and win over these.
python -m pytest -n auto --dist loadgroup "$@"
