#!/usr/bin/env bash
# Set up everything from the package registries and run every test:
# the Rust core's physics tests, then the Python package's tests.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/pip install --upgrade --quiet pip
.venv/bin/pip install --quiet ".[test]"
cargo test --release -p gravlensx-core
.venv/bin/python -m pytest -q tests
