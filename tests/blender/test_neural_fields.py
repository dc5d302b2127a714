"""Neural fields from Blender: train, save beside the .blend, render with them."""

from __future__ import annotations

import os
import sys

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole, uv_world
from mathutils import Vector


def _two_hole_scene(scene):
    """The paper's two holes (sky 100 M at the origin), camera as the paper's, small."""
    scene.render.resolution_x, scene.render.resolution_y = 64, 36
    scene.gravlensx.sky_radius = 100.0
    a = add_hole((-30, 0, 0), mass=1.0, spin=1.0)
    b = add_hole((30, 0, 0), mass=0.5, spin=-1.0)
    for h in (a, b):
        h.gravlensx.capture_radius = 1.6
        h.gravlensx.disk_enabled = True
        h.gravlensx.disk_inner_radius = 6.0
        h.gravlensx.disk_outer_radius = 15.0
    cam = scene.camera
    cam.location = (0, 60, 5)
    direction = Vector((0, 0, 0)) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    return a, b


def export_plan_trust(scene) -> str:
    from bl_ext.user_default.gravlensx import plan

    return plan.render_plan(scene)[1]["trust"]


def test_train_fields_then_render_with_them(scene, tmp_path):

    if os.environ.get("GRAVLENSX_REQUIRE_NEURAL"):
        import gravlensx.neural as neural
    else:
        neural = pytest.importorskip(
            "gravlensx.neural",
            reason=f"no torch in this Blender's Python ({sys.executable}); GRAVLENSX_REQUIRE_NEURAL is unset",
            exc_type=ImportError,
        )
    from bl_ext.user_default.gravlensx import frame as pipeline
    from bl_ext.user_default.gravlensx import images

    a, _ = _two_hole_scene(scene)
    # A sky whose colour names its direction: a wrong neural exit shows up as a
    # wrong colour (a uniform World would hide every sky error).
    uv_world(scene, tmp_path)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "holes.blend"))
    s = scene.gravlensx
    s.enabled = True
    s.method = "NEURAL"
    s.neural_preset = "TEST"
    # No fields yet: a clear message, no traceback.
    with pytest.raises(ValueError, match="Train Fields"):
        pipeline.trace_frame(scene)
    assert bpy.ops.gravlensx.train_fields() == {"FINISHED"}
    files = list((tmp_path / "gravlensx_fields").glob("*.glxfields"))
    assert len(files) == 1
    fields = neural.load(files[0])
    assert fields.config["preset"] == "test" and fields.complete
    stats = pipeline.trace_frame(scene)
    assert stats["method"] == "neural" and 0 < stats["flagged"]
    # The status line says how much of the frame the classical tracer took.
    traces = stats["traced"] + stats["retraced"]
    share = 100 * (stats["flagged"] + stats["classical_direct"]) / traces
    assert f", {share:.0f} % of {traces} traced rays classical" in pipeline.summary(stats)
    assert "classical" not in pipeline.summary({**stats, "method": "adaptive"})
    neural_px = np.array(bpy.data.images[images.BACKGROUND_IMAGE].pixels[:]).reshape(36, 64, 4)[::-1]
    # Trust: Lean goes into the render plan as the core's preset.
    s.neural_trust = "LEAN"
    assert export_plan_trust(scene) == "lean"
    lean = pipeline.trace_frame(scene)

    # The setting reaches the render: the same fields and frame flag other
    # rays. (Which preset flags fewer is the core's property, swept in
    # tests/test_neural.py: here, through the map at 64×36 with the test
    # preset's fields, nearly every marched ray is flagged under either.)
    counts = ("traced", "flagged", "classical_direct")
    assert [lean[k] for k in counts] != [stats[k] for k in counts], (lean, stats)
    s.neural_trust = "STRICT"
    # The classical render of the same frame with the same (origin-centred) sky.
    from bl_ext.user_default.gravlensx import export

    import gravlensx

    frame = export.scene_to_dict(scene, sky_at_origin=True)
    classical_px = gravlensx.render(frame, passes=["combined"])["combined"]

    def psnr(a: np.ndarray, b: np.ndarray) -> float:
        mse = np.mean((np.clip(a[..., :3], 0, 1) - np.clip(b[..., :3], 0, 1)) ** 2)
        return float(10 * np.log10(1 / max(mse, 1e-12)))

    # The add-on's render (with fallback) holds up, and so do the fields it
    # trained on their own: with the uv sky a wrong exit is a wrong colour
    # (measured 80 dB and 34 dB; the test preset's stated bars are 20 and 13).
    assert psnr(neural_px, classical_px) > 20.0
    alone = gravlensx.render(frame, method="neural", fields=fields, fallback=False, passes=["combined"])
    assert alone.stats["flagged"] > 0 and psnr(alone["combined"], classical_px) > 20.0
    # Moving the camera keeps the fields; changing a hole needs new ones.
    s.method = "NEURAL"
    scene.camera.location.x += 3.0
    bpy.context.view_layer.update()
    assert pipeline.trace_frame(scene)["method"] == "neural"
    a.gravlensx.mass = 1.1
    with pytest.raises(ValueError, match="Train Fields"):
        pipeline.trace_frame(scene)
    # AUTO on a machine without a GPU: the classical tracer.
    a.gravlensx.mass = 1.0
    s.method = "AUTO"
    assert pipeline.trace_frame(scene)["method"] == ("neural" if neural.cuda_available() else "adaptive")
