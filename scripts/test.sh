#!/usr/bin/env bash
# Set up everything from the package registries and run every test: the Rust
# core's physics tests, the neural fields' tests (torch from PyPI), the Python
# package's tests, and the Blender extension's tests on the bpy module
# (headless Blender 5.0.1, 4.5 LTS and 4.2 LTS), with the extension zip built here.
set -euo pipefail
cd "$(dirname "$0")/.."
# A first run in a clone needs about 10 GB (torch, three bpy builds, two cargo
# targets); stop at once with that said rather than fail mid-install.
need_gb=10
[ -d .venv ] && need_gb=2
free_gb=$(($(df -Pk . | awk 'NR == 2 {print $4}') / 1000000))
if [ "$free_gb" -lt "$need_gb" ]; then
  echo "scripts/test.sh: $free_gb GB free in $PWD; the tests need about $need_gb GB" >&2
  exit 1
fi
python3 -m venv .venv
.venv/bin/pip install --upgrade --quiet pip
# One release build of the wheel serves the Python tests and the extension.
rm -rf build/wheel
.venv/bin/pip wheel --quiet --no-deps -w build/wheel .
wheel=$(ls build/wheel/gravlensx-*.whl)
.venv/bin/pip install --quiet --force-reinstall --no-deps "$wheel"
.venv/bin/pip install --quiet "$wheel[test]" "bpy==5.0.1"
# Neural fields: torch==2.13.0 and the gravlensx_neural module built against it.
neural_wheel=$(bash scripts/build_neural.sh .venv | tail -n 1)
# The extension zip as it ships: both wheels (torch is installed from its Preferences).
zip=$(.venv/bin/python scripts/build_extension.py --wheel "$wheel" --neural-wheel "$neural_wheel" | tail -n 1)
# Linters: rustfmt, clippy -D warnings (all crates), ruff, mypy.
bash scripts/lint.sh .venv
cargo test --release -p gravlensx-core
torch_lib=$(.venv/bin/python -c "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))")
PATH="$PWD/.venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 LD_LIBRARY_PATH="$torch_lib" cargo test --release -p gravlensx-neural
GRAVLENSX_REQUIRE_NEURAL=1 GRAVLENSX_REQUIRE_BLENDER=1 GRAVLENSX_EXTENSION_ZIP="$zip" .venv/bin/python -m pytest -q tests
# The LTS releases the manifest claims: the Blender tests on each one's bpy.
bash scripts/test_blender.sh 4.5.17 "$wheel" "$zip"
bash scripts/test_blender.sh 4.2.23 "$wheel" "$zip"
