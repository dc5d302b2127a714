#!/usr/bin/env bash
# The linters of the test command: rustfmt (rustfmt.toml), clippy with
# warnings as errors on every crate (the neural ones against the libtorch of
# the venv's torch, as scripts/test.sh builds them), ruff and mypy (settings
# in pyproject.toml), and the layering checks: scripts/check_imports.py
# (Python) and scripts/check_rust_layers.py (the core, in the order of
# docs/architecture.md). $1 is the venv (default .venv) with torch==2.13.0,
# ruff and mypy installed; scripts/test.sh creates it.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${1:-.venv}"
"$venv/bin/pip" install --quiet "ruff==0.17.7" "mypy==2.4.1"
cargo fmt --all --check
# Default members (core, bindings): no libtorch needed.
cargo clippy --release --all-targets -- -D warnings
torch_lib=$("$venv/bin/python" -c "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))")
PATH="$PWD/$venv/bin:$PATH" LIBTORCH_USE_PYTORCH=1 LD_LIBRARY_PATH="$torch_lib" \
  cargo clippy --release --all-targets -p gravlensx-neural -p gravlensx-neural-py -- -D warnings
"$venv/bin/ruff" check python addon tests scripts
"$venv/bin/ruff" format --check python addon tests scripts rust/neural_py/gravlensx_neural.pyi
"$venv/bin/mypy"
# The layering: no import cycle and no unmarked import inside a function in
# addon/ and python/; no module of rust/core/src uses one below it.
"$venv/bin/python" scripts/check_imports.py
"$venv/bin/python" scripts/check_rust_layers.py
