#!/usr/bin/env bash
# Build and install the neural-fields module (gravlensx_neural) into a venv:
# it links the libtorch of that venv's torch, so torch==2.13.0 is installed
# there first. Prints the wheel's path.
#
#   bash scripts/build_neural.sh [VENV]
#
# VENV is a path, absolute or relative to the current folder (default: the
# repository's .venv). The wheel goes to build/wheel, or $GRAVLENSX_WHEEL_DIR.
set -euo pipefail
if [ $# -ge 1 ]; then
  venv=$(realpath -m -- "$1")
else
  venv=$(realpath -m -- "$(dirname "$0")/../.venv")
fi
cd "$(dirname "$0")/.."
if [ ! -x "$venv/bin/pip" ]; then
  echo "error: $venv is not a venv (no bin/pip); create it with python3 -m venv $venv" >&2
  exit 2
fi
out=${GRAVLENSX_WHEEL_DIR:-build/wheel}
"$venv/bin/pip" install --quiet "torch==2.13.0" "maturin>=1.7,<2"
rm -f "$out"/gravlensx_neural-*.whl
# tch finds libtorch through the venv's python (LIBTORCH_USE_PYTORCH); no
# build isolation, so that python is the one with torch.
PATH="$venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 \
  "$venv/bin/pip" wheel --quiet --no-build-isolation --no-deps -w "$out" rust/neural_py
wheel=$(ls "$out"/gravlensx_neural-*.whl)
"$venv/bin/pip" install --quiet --force-reinstall --no-deps "$wheel"
echo "$wheel"
