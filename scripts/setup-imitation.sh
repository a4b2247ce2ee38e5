#!/usr/bin/env bash
# Creates .venv-imitation: the `imitation` library 1.0.1 (GAIL, with stable-baselines3's PPO) in
# a virtual environment of its own, for benchmarks/bench_halfcheetah_gail.py.
#
# imitation 1.0.1 pins gymnasium~=0.29 and stable-baselines3~=2.2, which cannot live beside
# hybrid-torchrl's gymnasium 1.x. gymnasium 0.29's HalfCheetah-v4 needs the `mujoco` bindings;
# 2.3.7 is the last release of the 2.x line that gymnasium 0.29 was released against. gymnasium
# 0.29 still calls np.bool8, which numpy 2 removed, hence numpy<2.
# Safe to re-run: a finished install is detected and skipped.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
venv="${IMITATION_VENV:-$root/.venv-imitation}"
stamp="$venv/.installed-$(cat scripts/setup-imitation.sh scripts/install-torch.sh | cksum | cut -d' ' -f1)"
[ -f "$stamp" ] && exit 0

[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)
"${pip[@]}" install --upgrade pip >/dev/null
# torch first, at the main venv's version: pip then takes a local CPU wheel where one is offered
# instead of resolving imitation's bare "torch" to PyPI's multi-GB CUDA build.
torch_version="${TORCH_VERSION:-2.13.0}"
if ! "$venv/bin/python" -c "import torch" >/dev/null 2>&1; then
  echo "[setup-imitation] installing torch==$torch_version"
  bash "$root/scripts/install-torch.sh" "$venv/bin/python" "torch==$torch_version"
fi
echo "[setup-imitation] installing imitation 1.0.1, gymnasium 0.29.1, mujoco 2.3.7"
"${pip[@]}" install "torch==$("$venv/bin/python" -c 'import torch; print(torch.__version__)')" \
  "imitation==1.0.1" "gymnasium[mujoco]==0.29.1" "mujoco==2.3.7" "numpy<2"
"$venv/bin/python" - <<'PY'
import gymnasium as gym
import imitation
import stable_baselines3

env = gym.make("HalfCheetah-v4")
env.reset(seed=0)
env.step(env.action_space.sample())
print(
    f"[setup-imitation] ok: imitation {imitation.__version__}, stable-baselines3 "
    f"{stable_baselines3.__version__}, gymnasium {gym.__version__}, HalfCheetah-v4 steps"
)
PY
touch "$stamp"
