"""The Blender page's script (docs/blender.md, *From a script*) and the
README's short Blender example, each tried as a new user would: a fresh
Blender user profile, the extension installed from the zip, Blender's default
startup scene, then the page's script as it stands."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# (file, the heading of the section that holds the one Python block)
PAGES = [("docs/blender.md", "## From a script"), ("README.md", "## Blender")]


def documented_blender_script(page: str, heading: str) -> str:
    text = (ROOT / page).read_text()
    section = text[text.index(f"\n{heading}\n") + 1 :]
    end = section.find("\n## ", 1)
    section = section if end < 0 else section[:end]
    (script,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return script


@pytest.mark.parametrize(("page", "heading"), PAGES)
def test_the_documented_blender_script_runs_on_a_fresh_profile(installed, tmp_path, page, heading):
    script = documented_blender_script(page, heading)
    assert "bpy.ops.render.render(write_still=True)" in script
    # Headless and small: the only changes to Blender's default scene, made
    # before the page's lines run (a window would render with EEVEE at full size).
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
        from bl_ext.user_default.gravlensx.errors import last_error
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
