"""The example .blend files render headless out of the box and reproduce
their scene files in examples/: every pass the core traces from the .blend
matches the scene file's at full resolution."""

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

    # Every pass of the .blend's scene, traced at full resolution, against the scene file's.
    scene.render.resolution_percentage = 100
    desc = export.scene_to_dict(scene, sky_at_origin=True)  # the scene files' sky is centred on the origin
    reference = gravlensx.load_scene(ROOT / "examples" / f"{name}.json")
    assert (desc["camera"]["width"], desc["camera"]["height"]) == (
        reference["camera"]["width"],
        reference["camera"]["height"],
    )
    blend = gravlensx.render(desc, passes=PASSES)
    ref = gravlensx.render(reference, passes=PASSES)
    assert np.array_equal(blend["status"], ref["status"])
    assert (ref["status"] == 1).sum() > 100 and (ref["status"] == 2).sum() == 0
    # Measured: 65 to 108 dB, and mean differences near 1e-6 (a few pixels in
    # chaotic regions take other interpolation decisions); a wrong disk
    # radius, mass or camera angle costs tens of dB.
    for colour in ("combined", "sky", "disk"):
        assert psnr(blend[colour], ref[colour]) > 55.0, colour
    for data in ("alpha", "direction"):
        assert np.abs(blend[data] - ref[data]).mean() < 1e-4, data


PASSES = ["combined", "sky", "disk", "alpha", "direction", "status"]


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((np.clip(a[..., :3], 0, 1) - np.clip(b[..., :3], 0, 1)) ** 2)
    return float(10 * np.log10(1 / max(mse, 1e-20)))
