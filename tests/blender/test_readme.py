"""The README's Blender section, tried as a new user would: a fresh Blender
user profile, the extension installed from the zip, Blender's default
startup scene, then the README's script as it stands."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def readme_blender_script() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Blender") :]
    section = section[: section.index("\n## ", 1)]
    (script,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return script


def test_the_readmes_blender_script_runs_on_a_fresh_profile(installed, tmp_path):
    script = readme_blender_script()
    assert "bpy.ops.render.render(write_still=True)" in script
    # Headless and small: the only changes to Blender's default scene, made
    # before the README's lines run (a window would render with EEVEE at full size).
    setup = textwrap.dedent(f"""
        import bpy
        bpy.ops.extensions.package_install_files(filepath={str(installed)!r}, repo="user_default",
                                                 enable_on_install=True)
        bpy.ops.wm.read_homefile(use_factory_startup=True)
        scene = bpy.context.scene
        scene.render.engine = "CYCLES"
        scene.cycles.samples = 1
        scene.cycles.device = "CPU"
        scene.render.resolution_percentage = 4
        scene.render.filepath = {str(tmp_path / "readme.png")!r}
    """)
    check = textwrap.dedent("""
        from bl_ext.user_default.gravlensx.render import last_error
        assert last_error() is None, last_error()
        print("README OK", hole.name, len(bpy.data.images["GravLensX Background"].pixels))
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "profile"))
    run = subprocess.run(
        [sys.executable, "-c", setup + script + check],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0 and "README OK" in run.stdout, (run.stdout[-2000:], run.stderr[-2000:])
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    assert (tmp_path / "readme.png").is_file()
