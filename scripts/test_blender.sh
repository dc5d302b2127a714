#!/usr/bin/env bash
# Run the Blender extension's tests (tests/blender) on one Blender version:
# that version's bpy module from PyPI in its own venv (build/venv-bpy-VERSION,
# created on first use, reused after), with the given gravlensx wheel and the
# extension zip, which the tests install into a fresh Blender user folder.
#
#   bash scripts/test_blender.sh VERSION WHEEL ZIP [pytest arguments, test paths]
#   bash scripts/test_blender.sh 4.5.17 build/wheel/gravlensx-*.whl dist/gravlensx-*.zip
#
# Each Blender runs its own Python 3.11 (bpy 4.2 to 5.0 are built for it).
set -euo pipefail
if [ $# -lt 3 ]; then
  sed -n '2,10p' "$0" >&2
  exit 2
fi
version=$1
wheel=$(realpath -- "$2")
zip=$(realpath -- "$3")
shift 3
cd "$(dirname "$0")/.."
venv=build/venv-bpy-$version
python=${PYTHON:-python3.11}
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
  "$venv/bin/pip" install --quiet --upgrade pip
fi
"$venv/bin/pip" install --quiet "bpy==$version" "$wheel[test]"
"$venv/bin/pip" install --quiet --force-reinstall --no-deps "$wheel"
echo "Blender tests on bpy $version ($venv)"
# Neural fields are required wherever this venv has torch; where it has none
# the neural tests skip, and pytest's summary (-rs) lists each skip's reason.
if "$venv/bin/python" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('torch') is None)"; then
  export GRAVLENSX_REQUIRE_NEURAL=1
fi
# The Blender tests, or the test files and ids given among the pytest arguments.
targets=(tests/blender)
for arg in "$@"; do
  case $arg in -*) ;; *) targets=() ;; esac
done
GRAVLENSX_REQUIRE_BLENDER=1 GRAVLENSX_EXTENSION_ZIP="$zip" "$venv/bin/python" -m pytest -q -rs "${targets[@]}" "$@"
