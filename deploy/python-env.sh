#!/usr/bin/env bash
# The one Python environment of the tests that need Python packages (the exported policy's
# module python/acr_actor/acr_policy.py: numpy and safetensors; the TensorBoard check:
# tensorboard; the videos of `learner eval --video`: pillow and mujoco; the Python actors of
# python/acr_actor: iceoryx2 0.10.0 and gymnasium with its
# MuJoCo environments). Made once per machine (or CI run) and shared: parallel callers wait on
# a lock, later ones find it ready. Prints its folder. The tests put python/acr_actor on
# PYTHONPATH rather than installing it, so the checkout's code is what runs.
#
#   deploy/python-env.sh            # ${ACR_PY_VENV:-$target/acr-py-venv}
#
# $target is $CARGO_TARGET_DIR, else target/ of this checkout, so a fresh clone makes its own.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
target=${CARGO_TARGET_DIR:-$PWD/target}
venv=${ACR_PY_VENV:-$target/acr-py-venv}
packages=(numpy safetensors tensorboard pillow iceoryx2==0.10.0 'gymnasium[mujoco]')
check() { "$venv/bin/python" -c 'import numpy, safetensors, tensorboard, PIL, iceoryx2, gymnasium, mujoco' 2>/dev/null; }
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
if [ -x "$venv/bin/python" ] && check; then
  echo "$venv"; exit 0
fi
rm -rf "$venv"
python3 -m venv "$venv" >&2
"$venv/bin/pip" install -q --disable-pip-version-check "${packages[@]}" >&2
check || { echo "python-env: $venv cannot import ${packages[*]} after installing them" >&2; exit 1; }
echo "$venv"
