"""Camera Motion: the scene setting reaches the core's camera, an orbiting
camera sees the shadow thrown forward along its motion, the velocity is
animatable, and an impossible choice is a message naming the setting."""

from __future__ import annotations

import numpy as np
import pytest
from blender_helpers import add_hole, look_along_y, render_pixels, shadow_stats
from mathutils import Vector

import gravlensx


def exported_camera(scene) -> dict:
    from bl_ext.user_default.gravlensx import export

    return export.scene_to_dict(scene)["camera"]


def test_rest_exports_no_motion_and_orbit_names_the_only_hole(scene):
    look_along_y(scene.camera, (0, -12, 0))
    add_hole((0, 0, 0))
    assert "motion" not in exported_camera(scene)
    scene.gravlensx.camera_motion = "ORBIT"
    assert exported_camera(scene)["motion"] == {"type": "orbit", "hole": 0, "doppler": True}
    scene.gravlensx.doppler_shift = False
    assert exported_camera(scene)["motion"]["doppler"] is False


def test_with_two_holes_the_orbited_one_must_be_chosen(scene):
    from bl_ext.user_default.gravlensx import export

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((-8, 0, 0))
    second = add_hole((8, 0, 0))
    scene.gravlensx.camera_motion = "FREE_FALL"
    with pytest.raises(gravlensx.SceneError) as err:
        export.scene_to_dict(scene)
    assert err.value.field == "camera motion" and "fall into" in err.value.message
    scene.gravlensx.motion_hole = second
    assert exported_camera(scene)["motion"]["hole"] == 1


def test_velocity_is_animatable(scene):
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    s = scene.gravlensx
    s.camera_motion = "VELOCITY"
    s.camera_velocity = (0.0, 0.0, 0.0)
    s.keyframe_insert("camera_velocity", frame=1)
    s.camera_velocity = (0.5, 0.0, 0.0)
    s.keyframe_insert("camera_velocity", frame=3)
    seen = []
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        seen.append(exported_camera(scene)["motion"]["velocity"][0])
    assert seen[0] == 0.0 and 0.0 < seen[1] < 0.5 and seen[2] == pytest.approx(0.5)


def test_an_orbiting_camera_sees_the_shadow_thrown_forward_as_the_core_renders_it(scene, tmp_path):
    # Camera 12 M from the hole on its equator, looking at it: the prograde
    # orbit about +z moves the camera towards +x, image right.
    scene.render.resolution_x, scene.render.resolution_y = 96, 64
    look_along_y(scene.camera, (0, -12, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    _, rest_col, rest_radius = shadow_stats(render_pixels(scene, tmp_path / "rest.exr"))
    scene.gravlensx.camera_motion = "ORBIT"
    px = render_pixels(scene, tmp_path / "orbit.exr")
    _, col, radius = shadow_stats(px)
    assert col - rest_col > 5, (rest_col, col)
    # The picture is the core's render of the exported scene, motion included.
    from bl_ext.user_default.gravlensx import export

    desc = export.scene_to_dict(scene)
    assert desc["camera"]["motion"]["type"] == "orbit"
    core = gravlensx.render(desc, passes=["combined"])["combined"][..., :3]
    dark = core.max(axis=-1) < 1e-6
    assert abs(np.nonzero(dark)[1].mean() - col) < 0.5
    assert radius > 0.5 * rest_radius and np.isfinite(px).all()


def test_an_impossible_orbit_is_a_message_not_a_traceback(scene, tmp_path):
    look_along_y(scene.camera, (0, -12, 3))  # above the equatorial plane
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    scene.gravlensx.camera_motion = "ORBIT"
    from bl_ext.user_default.gravlensx.state import SESSION

    render_pixels(scene, tmp_path / "refused.exr")
    assert SESSION.last_error is not None and "camera.motion" in SESSION.last_error
    assert "equatorial plane" in SESSION.last_error


def test_the_preview_sees_the_camera_motion_through_the_camera_only(scene):
    """Looking through the scene camera, the viewport preview aberrates as
    the render does; a free view (orbiting the viewport) has no motion."""
    from types import SimpleNamespace

    import bpy
    from bl_ext.user_default.gravlensx import preview

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.camera_motion = "VELOCITY"
    scene.gravlensx.camera_velocity = (0.4, 0.0, 0.0)
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    region = SimpleNamespace(width=160, height=90)

    def frame(perspective: str):
        rv3d = SimpleNamespace(
            view_matrix=scene.camera.matrix_world.inverted(),
            window_matrix=scene.camera.calc_matrix_camera(depsgraph, x=160, y=90),
            view_perspective=perspective,
        )
        return preview.view_frame(scene, region, rv3d)

    through, free = frame("CAMERA"), frame("PERSP")
    motion = through.desc["camera"]["motion"]
    assert motion["type"] == "velocity" and motion["velocity"] == pytest.approx([0.4, 0.0, 0.0]) and motion["doppler"]
    assert "motion" not in free.desc["camera"]

    # Aberration crowds the view towards the motion (+x, the image's right):
    # the shadow, straight ahead at rest, moves right.
    def shadow_column(f) -> float:
        dark = f.compute()["combined"][..., :3].max(axis=-1) < 1e-6
        return float(np.nonzero(dark)[1].mean())

    rest_column, moving_column = shadow_column(free), shadow_column(through)
    assert rest_column == pytest.approx(0.5 * preview.PREVIEW_WIDTH, abs=1.0)
    assert moving_column > rest_column + 5


@pytest.mark.parametrize("spin", [0.0, -0.6])
def test_animate_orbit_carries_the_camera_round_at_the_kepler_rate_without_keyframes(scene, spin):
    """Animate Orbit: each frame the camera (and its view) has turned about
    the hole's spin axis by (frame − start) × Ω × time per frame, Ω =
    √m/(r^{3/2} + a√m) in the prograde sense (clockwise seen from +z for a
    hole spinning about −z); no keyframes; the export stays a valid orbit."""
    import math

    import bpy
    from bl_ext.user_default.gravlensx import export

    look_along_y(scene.camera, (0, -12, 0))
    add_hole((0, 0, 0), mass=1.0, spin=spin)
    s = scene.gravlensx
    s.camera_motion, s.orbit_time_scale = "ORBIT", 2.0
    scene.frame_set(3)
    assert bpy.ops.gravlensx.animate_orbit() == {"FINISHED"}
    a = abs(spin)
    r = math.sqrt(12.0**2 - a * a)
    omega = 1.0 / (r**1.5 + a)
    sense = -1.0 if spin < 0 else 1.0
    for f in (3, 13, 40):
        scene.frame_set(f)
        phi = sense * (f - 3) * omega * 2.0
        want = (12.0 * math.sin(phi), -12.0 * math.cos(phi), 0.0)
        got = scene.camera.matrix_world.translation
        assert max(abs(g - w) for g, w in zip(got, want, strict=True)) < 1e-4, (f, tuple(got), want)
        # The view turns with it: still looking at the hole.
        view = scene.camera.matrix_world.to_3x3() @ Vector((0.0, 0.0, -1.0))
        assert view.dot(-got.normalized()) > 1.0 - 1e-9
        assert exported_camera(scene)["motion"]["type"] == "orbit"
    assert scene.camera.animation_data is None or scene.camera.animation_data.action is None
    # Twice the time per frame, twice the angle (the driver reads the setting).
    s.orbit_time_scale = 4.0
    scene.frame_set(13)
    phi = sense * 10 * omega * 4.0
    assert scene.camera.matrix_world.translation.x == pytest.approx(12.0 * math.sin(phi), abs=1e-4)
    # Run again: the orbit restarts from where the camera is, with one pivot.
    assert bpy.ops.gravlensx.animate_orbit() == {"FINISHED"}
    assert sum(1 for o in scene.objects if o.name.startswith("GravLensX Orbit")) == 1
    assert scene.camera.parent.name == f"GravLensX Orbit {export.orbited_hole(scene).name}"


def test_animate_orbit_off_the_equatorial_plane_is_a_message(scene):
    import bpy

    look_along_y(scene.camera, (0, -12, 2))
    add_hole((0, 0, 0))
    scene.gravlensx.camera_motion = "ORBIT"
    with pytest.raises(RuntimeError, match="equatorial plane"):
        bpy.ops.gravlensx.animate_orbit()
    assert scene.camera.parent is None


def test_the_panel_offers_animate_orbit_with_the_time_scale_for_an_orbit_only(scene):
    from bl_ext.user_default.gravlensx import ui

    class Layout:
        def __init__(self):
            self.props, self.operators = [], []

        def prop(self, _data, name, **_kw):
            self.props.append(name)

        def operator(self, name, **_kw):
            self.operators.append(name)

        def row(self, **_kw):
            return self

        def label(self, **_kw):
            pass

    for motion, offered in (("ORBIT", True), ("VELOCITY", False), ("REST", False)):
        scene.gravlensx.camera_motion = motion
        col = Layout()
        ui.draw_camera_motion(col, scene.gravlensx)
        assert ("gravlensx.animate_orbit" in col.operators) == offered
        assert ("orbit_time_scale" in col.props) == offered
