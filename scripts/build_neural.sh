#!/usr/bin/env bash
# Build and install the neural-fields module (gravlensx_neural) into the venv
# given as $1 (default .venv): it links the libtorch of that venv's torch, so
# torch==2.13.0 is installed there first. Prints the wheel's path.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-.venv}"
"$venv/bin/pip" install --quiet "torch==2.13.0" "maturin>=1.7,<2"
rm -f build/wheel/gravlensx_neural-*.whl
# tch finds libtorch through the venv's python (LIBTORCH_USE_PYTORCH); no
# build isolation, so that python is the one with torch.
PATH="$PWD/$venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 \
  "$venv/bin/pip" wheel --quiet --no-build-isolation --no-deps -w build/wheel rust/neural_py
wheel=$(ls build/wheel/gravlensx_neural-*.whl)
"$venv/bin/pip" install --quiet --force-reinstall --no-deps "$wheel"
echo "$wheel"
