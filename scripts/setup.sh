#!/usr/bin/env bash
# Creates .venv (if missing) and installs hybrid-torchrl with the extras given as arguments.
# Safe to re-run: a finished install is detected and skipped.
#   scripts/setup.sh            -> core + atari
#   scripts/setup.sh dev        -> core + every extra the tests need (atari, ray, mujoco) + dev tools
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
extras="atari${1:+,$1}"
venv="$root/.venv"
stamp="$venv/.installed-$extras-$(cat pyproject.toml scripts/setup.sh scripts/install-torch.sh | cksum | cut -d' ' -f1)"
[ -f "$stamp" ] && exit 0

if [ ! -x "$venv/bin/python" ]; then
  # A torch that the user already has stays: the venv sees the system site-packages then.
  if "$python" -c "import torch" >/dev/null 2>&1; then
    echo "[setup] keeping the torch already installed for $python"
    "$python" -m venv --system-site-packages "$venv"
  else
    "$python" -m venv "$venv"
  fi
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)
"${pip[@]}" install --upgrade pip >/dev/null

if ! "$venv/bin/python" -c "import torch" >/dev/null 2>&1; then
  # PyPI's default Linux torch wheel is a multi-GB CUDA build: without a GPU, a CPU build.
  bash "$root/scripts/install-torch.sh" "$venv/bin/python" "${TORCH_SPEC:-torch==2.13.0}"
fi
"${pip[@]}" install -e ".[$extras]"
rm -f "$venv"/.installed-*
touch "$stamp"
