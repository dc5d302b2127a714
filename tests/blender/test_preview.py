"""The live viewport preview, driven with a stand-in view and gpu."""

from __future__ import annotations

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole, look_along_y
from mathutils import Matrix


def test_live_preview_traces_the_view_on_a_worker_and_draws_it(scene, monkeypatch):
    """The preview's timer and draw handler, driven with a stand-in 3D view
    (the scene camera's matrices) and the gpu stand-in: the first tick starts a
    coarse trace, a later one collects it and starts the full-size one, the
    next collects that; the draw uploads it as a texture filling the view; an
    unchanged view starts nothing, a moved hole starts a new coarse trace."""
    from types import SimpleNamespace

    from bl_ext.user_default.gravlensx import compat, preview
    from bl_ext.user_default.gravlensx.state import SESSION
    from gpu_standin import Recorder

    look_along_y(scene.camera, (0, -30, 0))
    hole = add_hole((0, 0, 0))
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    region = SimpleNamespace(width=384, height=216)
    rv3d = SimpleNamespace(
        view_matrix=scene.camera.matrix_world.inverted(),
        window_matrix=scene.camera.calc_matrix_camera(depsgraph, x=384, y=216),
        view_perspective="CAMERA",
    )
    redraws = []
    area = SimpleNamespace(tag_redraw=lambda: redraws.append(1))
    monkeypatch.setattr(preview, "_find_view", lambda: (area, region, rv3d))
    state = SESSION.preview
    state.on, state.key, state.coarse = True, None, False
    try:
        assert preview._tick() == preview.BUSY_INTERVAL and state.job is not None and state.coarse
        state.job._thread.join(timeout=60)  # the worker is done; the tick (not this test) collects the result
        assert preview._tick() == preview.BUSY_INTERVAL
        assert state.error is None and redraws
        assert state.pixels.shape == (68, preview.PREVIEW_COARSE_WIDTH, 4)  # 384×216's aspect
        # The same tick started the full-size trace of the unchanged view.
        assert state.job is not None and not state.coarse
        state.job._thread.join(timeout=60)
        assert preview._tick() == preview.IDLE_INTERVAL
        assert state.job is None and state.error is None
        pixels = state.pixels
        direct = preview.view_frame(scene, region, rv3d).compute()["combined"]
        assert pixels.shape == (270, 480, 4)
        # Stored bottom row first; linear where this Blender draws scene-linear textures, else sRGB.
        linear = compat.draws_scene_linear()
        expected = direct[..., :3] if linear else preview.encode_srgb(direct[..., :3])
        assert np.array_equal(pixels[::-1, :, :3], expected)
        dark = pixels[..., :3].max(axis=-1) < 1e-6
        assert 20 < dark.sum() < dark.size / 2  # the shadow is in view

        rec = Recorder(viewport=(0, 0, 384, 216)).install(monkeypatch)
        preview._draw()
        (texture,) = rec.textures
        assert texture["size"] == (480, 270) and texture["format"] == "RGBA16F"
        shader, _, _, uniforms, position, width, height = rec.draws[0]
        assert shader == ("IMAGE_SCENE_LINEAR_TO_REC709_SRGB" if linear else "IMAGE") and uniforms["image"] is texture
        assert (position, width, height) == ((0, 0), 384, 216)

        assert preview._tick() == preview.IDLE_INTERVAL
        assert state.job is None  # nothing changed: nothing traced
        hole.location.x = 3.0
        bpy.context.view_layer.update()
        preview._tick()
        assert state.job is not None and state.coarse
    finally:
        preview.stop()
    assert state.job is None and state.pixels is None


def test_preview_camera_from_view_matrices_sees_what_the_scene_camera_sees(scene):
    """The viewport preview derives its camera from a view and projection
    matrix; fed the scene camera's, it must trace exactly the render's rays."""
    from bl_ext.user_default.gravlensx import export, preview

    import gravlensx

    scene.render.resolution_x, scene.render.resolution_y = 80, 50
    scene.render.pixel_aspect_x = 1.25
    scene.camera.data.shift_x, scene.camera.data.shift_y = 0.07, -0.04
    scene.camera.data.lens = 35
    look_along_y(scene.camera, (1, -30, 2))
    add_hole((0, 0, 0), spin=0.5)
    bpy.context.view_layer.update()
    cam = scene.camera
    depsgraph = bpy.context.evaluated_depsgraph_get()
    projection = cam.calc_matrix_camera(depsgraph, x=80, y=50, scale_x=scene.render.pixel_aspect_x, scale_y=1.0)
    derived = preview.camera_from_matrices(cam.matrix_world.inverted(), projection, 80, 50, 1.0)
    reference = export.camera(scene)
    holes = export.black_holes(scene)
    sky = {"radius": 1000, "center": reference["position"]}
    a = gravlensx.render({"black_holes": holes, "sky": sky, "camera": derived}, passes=["direction"])["direction"]
    b = gravlensx.render({"black_holes": holes, "sky": sky, "camera": reference}, passes=["direction"])["direction"]
    diff = np.abs(a - b).max(axis=-1)
    # Blender's matrices are float32: start directions agree to ~1e-7, which
    # only rays grazing the photon sphere amplify.
    assert np.quantile(diff, 0.98) < 1e-5 and diff.max() < 1e-2, (np.quantile(diff, 0.98), diff.max())
    with pytest.raises(ValueError, match="orthographic"):
        preview.camera_from_matrices(Matrix.Identity(4), Matrix.Identity(4), 10, 10, 1.0)
