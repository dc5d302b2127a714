"""Headless Blender (the bpy module) with the built GravLensX extension installed.

The extension zip comes from GRAVLENSX_EXTENSION_ZIP (scripts/test.sh builds
it) or is built here. Without bpy these tests are skipped, unless
GRAVLENSX_REQUIRE_BLENDER=1 (set by scripts/test.sh), which makes that an error.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# A fresh Blender user folder (preferences, extensions and their wheels) for
# every test session, so an extension installed earlier can never shadow the
# one under test. Must be set before bpy is imported.
os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="gravlensx-blender-")

try:
    import bpy  # noqa: F401
except ImportError:  # pragma: no cover - depends on the environment
    if os.environ.get("GRAVLENSX_REQUIRE_BLENDER") == "1":
        raise
    pytest.skip("bpy is not installed", allow_module_level=True)


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    given = os.environ.get("GRAVLENSX_EXTENSION_ZIP")
    if given:
        return Path(given).resolve()  # subprocesses run elsewhere
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "build_extension.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    return Path(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def installed(extension_zip):
    import bpy

    bpy.ops.extensions.package_install_files(filepath=str(extension_zip), repo="user_default", enable_on_install=True)
    assert hasattr(bpy.types.Object, "gravlensx"), "the extension did not register"
    return extension_zip


@pytest.fixture
def scene(installed):
    """An empty scene with a camera, rendering with Cycles at a small size."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.samples = 2
    sc.cycles.device = "CPU"
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 64, 48, 100
    cam_data = bpy.data.cameras.new("Camera")
    cam = bpy.data.objects.new("Camera", cam_data)
    sc.collection.objects.link(cam)
    sc.camera = cam
    return sc
