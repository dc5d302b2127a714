"""The example .blend files render headless out of the box and reproduce the
paper's scenes (the same shadows as the JSON scenes traced by the core)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import pytest

import gravlensx

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["two_black_holes", "three_black_holes", "single_kerr"])
def test_example_blend_renders_and_matches_the_scene_file(installed, name, tmp_path):
    from bl_ext.user_default.gravlensx import export

    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "blend_examples" / f"{name}.blend"))
    scene = bpy.context.scene
    assert scene.gravlensx.enabled
    scene.render.resolution_percentage = 5
    scene.cycles.samples = 1
    scene.render.filepath = str(tmp_path / f"{name}.exr")
    scene.render.image_settings.file_format = "OPEN_EXR"
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(scene.render.filepath)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)
    assert (px[..., :3].max(axis=-1) < 1e-6).sum() > 3, "no shadow in the render"
    assert np.isfinite(px).all()

    desc = export.scene_to_dict(scene)
    blend = gravlensx.render(desc, passes=["status"])["status"][..., 0]
    reference = gravlensx.load_scene(ROOT / "examples" / f"{name}.json")
    reference["camera"].update(width=desc["camera"]["width"], height=desc["camera"]["height"])
    ref = gravlensx.render(reference, passes=["status"])["status"][..., 0]
    assert blend.shape == ref.shape
    assert np.mean(blend != ref) < 0.01, np.mean(blend != ref)
    assert (blend == 1).sum() > 3 and (blend == 2).sum() == 0
