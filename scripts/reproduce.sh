#!/usr/bin/env bash
# Sets up the environment (idempotent) and runs `hybrid-torchrl reproduce ARGS...`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
exec "$root/.venv/bin/hybrid-torchrl" reproduce "$@"
