"""The add-on's session: registering in a process that then exits, File ▸
Open while the preview runs, refusing a Blender it does not support."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import bpy
import pytest


@pytest.mark.parametrize("how", ["register", "enable_on_install"])
def test_a_process_that_registers_the_extension_exits(installed, tmp_path, how):
    """A render-farm job imports bpy, registers the extension (itself, or by
    enabling it on install), and must end: on bpy 4.5 such a process hung and
    on 4.2 it crashed at exit while the add-on's package imported its modules
    at import time."""
    script = textwrap.dedent(f"""
        import bpy
        bpy.ops.extensions.package_install_files(filepath={str(installed)!r}, repo="user_default",
                                                 enable_on_install={how == "enable_on_install"})
        if {how == "register"}:
            import bl_ext.user_default.gravlensx as addon
            addon.register()
        assert hasattr(bpy.types.Object, "gravlensx")
        print("registered")
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    try:
        run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("the process did not exit within 120 s of registering the extension")
    assert run.returncode == 0 and "registered" in run.stdout, (run.returncode, run.stderr[-2000:])
    assert "Traceback" not in run.stderr, run.stderr[-2000:]


def test_file_open_stops_the_preview_and_forgets_the_old_file(scene, tmp_path):
    import numpy as np
    from bl_ext.user_default.gravlensx import preview
    from bl_ext.user_default.gravlensx.state import SESSION

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "other.blend"))
    preview.begin()  # what Lensed Preview does in a window (start() refuses background mode)
    state = SESSION.preview
    state.pixels = np.zeros((4, 4, 4), np.float32)
    SESSION.last_key, SESSION.last_error = "an old frame", "an old error"
    assert preview.running() and bpy.app.timers.is_registered(preview._tick)
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "other.blend"))
    # The toggle shows off, nothing of the old file is drawn, and no timer is left.
    assert not preview.running()
    assert SESSION.preview.pixels is None and SESSION.preview.handle is None
    assert not bpy.app.timers.is_registered(preview._tick)
    assert SESSION.last_key is None and SESSION.last_error is None
    preview.begin()  # and it can be switched on again
    try:
        assert preview.running()
    finally:
        preview.stop()


def test_register_refuses_an_unsupported_blender_with_a_message(installed, monkeypatch):
    import bl_ext.user_default.gravlensx as addon
    from bl_ext.user_default.gravlensx import compat

    monkeypatch.setattr(compat, "MINIMUM", (99, 0, 0))
    with pytest.raises(RuntimeError, match=r"GravLensX needs Blender 99\.0 or later \(this is \d+\.\d+\)"):
        addon.register()
    assert hasattr(bpy.types.Object, "gravlensx")  # the registered extension is untouched


def test_manifest_minimum_is_the_one_register_checks(installed):
    import tomllib
    from pathlib import Path

    from bl_ext.user_default.gravlensx import compat

    manifest = tomllib.loads((Path(__file__).resolve().parents[2] / "addon" / "blender_manifest.toml").read_text())
    assert tuple(int(x) for x in manifest["blender_version_min"].split(".")) == compat.MINIMUM
    assert "website" not in manifest  # no published page to point at
