"""The build scripts that make what Blender installs, run against a stand-in
venv (its pip records what it is asked and which python the build would find)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

FAKE_PIP = """#!/bin/sh
echo "$@" >> "$FAKE_LOG"
if [ "$1" = wheel ]; then
  command -v python > "$FAKE_LOG.python"
  while [ $# -gt 0 ]; do
    if [ "$1" = -w ]; then mkdir -p "$2" && touch "$2/gravlensx_neural-0.1.0-cp311-abi3-linux_x86_64.whl"; fi
    shift
  done
fi
"""


def fake_venv(path: Path) -> Path:
    (path / "bin").mkdir(parents=True)
    pip = path / "bin" / "pip"
    pip.write_text(FAKE_PIP)
    pip.chmod(0o755)
    (path / "bin" / "python").symlink_to(sys.executable)
    return path


@pytest.mark.parametrize("how", ["absolute", "relative"])
def test_build_neural_uses_the_given_venvs_python(tmp_path, how):
    venv = fake_venv(tmp_path / "venvs" / "blender-python")
    log = tmp_path / "pip.log"
    arg = str(venv) if how == "absolute" else os.path.join("venvs", "blender-python")
    env = dict(os.environ, FAKE_LOG=str(log), GRAVLENSX_WHEEL_DIR=str(tmp_path / "wheels"))
    run = subprocess.run(
        ["bash", str(ROOT / "scripts" / "build_neural.sh"), arg],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr
    # The wheel is built where torch is: the venv's own python comes first on PATH.
    assert Path(log.with_name("pip.log.python").read_text().strip()) == venv / "bin" / "python"
    calls = log.read_text().splitlines()
    assert calls[0].startswith("install --quiet torch==2.13.0")
    assert calls[1].startswith("wheel") and calls[2].startswith("install --quiet --force-reinstall")
    assert run.stdout.strip().endswith(".whl")


def test_build_neural_refuses_a_folder_that_is_not_a_venv(tmp_path):
    run = subprocess.run(
        ["bash", str(ROOT / "scripts" / "build_neural.sh"), str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "not a venv" in run.stderr
