#!/usr/bin/env bash
# Installs torch into a venv without pulling PyPI's multi-GB CUDA build onto a machine with no
# GPU. Used by setup.sh and setup-imitation.sh.
#   scripts/install-torch.sh VENV_PYTHON [SPEC]     (SPEC: torch==2.13.0 unless given)
# - TORCH_INDEX_URL set: torch from that index (a PyTorch CPU wheel index, or a mirror of one);
# - a GPU (nvidia-smi), or macOS (whose wheels are CPU builds): the wheel pip picks;
# - otherwise the wheel pip picks only if it is a CPU build (a local wheelhouse's +cpu wheel);
#   else this stops and says how to point pip at a CPU index.
set -euo pipefail
python="$1"
spec="${2:-torch==2.13.0}"
pip=("$python" -m pip --disable-pip-version-check -q)
if [ -n "${TORCH_INDEX_URL:-}" ]; then
  "${pip[@]}" install "$spec" --index-url "$TORCH_INDEX_URL"
elif command -v nvidia-smi >/dev/null 2>&1 || [ "$(uname -s)" = Darwin ]; then
  "${pip[@]}" install "$spec"
else
  picked=$("$python" -m pip install --dry-run --no-deps --quiet --report - "$spec" 2>/dev/null |
    "$python" -c "import json,sys; r=json.load(sys.stdin); print(r['install'][0]['download_info']['url'] if r['install'] else '')" 2>/dev/null || true)
  case "$picked" in
    *cpu*) "${pip[@]}" install "$spec" ;;
    *)
      echo "[setup] no GPU here, and pip would install $spec as ${picked:-nothing (no wheel found)}," >&2
      echo "[setup] not a CPU build. Set TORCH_INDEX_URL to a PyTorch CPU wheel index (the CPU" >&2
      echo "[setup] choice on PyTorch's install page, e.g. https://example.org/whl/cpu) and re-run." >&2
      exit 1
      ;;
  esac
fi
