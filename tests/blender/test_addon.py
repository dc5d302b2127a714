"""The Blender extension, headless: install the built zip, add holes with the
operator, render with Cycles, and check numbers against analytic results."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Matrix, Vector
from analytic import critical_coordinate_angle


def look_along_y(cam, position):
    cam.location = position
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)  # local −Z → world +Y, local +Y → world +Z


def render_pixels(scene, path: Path) -> np.ndarray:
    """Render a still and return (H, W, 4) linear floats, row 0 at the top."""
    scene.render.filepath = str(path)
    scene.render.image_settings.file_format = "OPEN_EXR"
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(path), check_existing=False)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)[::-1]
    bpy.data.images.remove(img)
    return px


def shadow_stats(px: np.ndarray, threshold: float = 1e-6) -> tuple[float, float, float]:
    """(row, col) centroid and area-equivalent radius of the black shadow."""
    dark = px[..., :3].max(axis=-1) < threshold
    rows, cols = np.nonzero(dark)
    assert rows.size > 20, "no shadow found"
    return rows.mean(), cols.mean(), math.sqrt(dark.sum() / math.pi)


def projected_pixel(scene, obj_location) -> tuple[float, float]:
    co = world_to_camera_view(scene, scene.camera, obj_location)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    return (1 - co.y) * h - 0.5, co.x * w - 0.5


def add_hole(location, mass=1.0, spin=0.0):
    bpy.ops.gravlensx.black_hole_add(location=location, mass=mass, spin=spin)
    return bpy.context.view_layer.objects.active


def test_operator_creates_a_black_hole_sized_to_its_horizon(scene):
    obj = add_hole((1, 2, 3), mass=2.0, spin=0.6)
    assert obj.gravlensx.is_black_hole and obj.type == "EMPTY"
    assert obj.gravlensx.mass == pytest.approx(2.0) and obj.gravlensx.spin == pytest.approx(0.6)
    r_plus = 2.0 * (1 + math.sqrt(1 - 0.36))
    assert obj.empty_display_size == pytest.approx(math.hypot(r_plus, 1.2))
    assert tuple(obj.location) == pytest.approx((1, 2, 3))


@pytest.mark.parametrize("kwargs,field", [({"mass": -1.0}, "mass"), ({"mass": 0.0}, "mass"), ({"spin": 1.5}, "spin"), ({"spin": -1.01}, "spin")])
def test_bad_values_are_refused_with_a_message(scene, kwargs, field):
    before = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=field):
        bpy.ops.gravlensx.black_hole_add(**kwargs)
    assert len(bpy.data.objects) == before


def test_shadow_has_the_analytic_radius_and_lands_on_the_projected_hole(scene, tmp_path):
    scene.render.resolution_x = scene.render.resolution_y = 97
    look_along_y(scene.camera, (0, -30, 0))
    hole = add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    px = render_pixels(scene, tmp_path / "still.exr")
    row, col, radius = shadow_stats(px)
    cam = scene.camera.data
    focal_px = (97 / 2) / (0.5 * cam.sensor_width / cam.lens)
    expected = focal_px * math.tan(critical_coordinate_angle(30.0))
    assert abs(radius - expected) < 1.0, (radius, expected)
    prow, pcol = projected_pixel(scene, hole.location)
    assert abs(row - prow) < 0.5 and abs(col - pcol) < 0.5


def test_off_axis_shadow_follows_world_to_camera_view(scene, tmp_path):
    scene.render.resolution_x, scene.render.resolution_y = 120, 80
    scene.camera.data.shift_x = 0.05
    look_along_y(scene.camera, (0, -40, 0))
    hole = add_hole((4, 0, 2.5))
    scene.gravlensx.enabled = True
    row, col, _ = shadow_stats(render_pixels(scene, tmp_path / "off.exr"))
    prow, pcol = projected_pixel(scene, hole.location)
    assert abs(row - prow) < 1.0 and abs(col - pcol) < 1.0, ((row, col), (prow, pcol))


def test_animated_hole_shadow_moves_frame_to_frame(scene, tmp_path):
    look_along_y(scene.camera, (0, -40, 0))
    hole = add_hole((-4, 0, 0))
    hole.keyframe_insert("location", frame=1)
    hole.location = (4, 0, 0)
    hole.keyframe_insert("location", frame=2)
    scene.gravlensx.enabled = True
    scene.frame_start, scene.frame_end = 1, 2
    scene.render.filepath = str(tmp_path / "frame_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    bpy.ops.render.render(animation=True)
    cols = []
    for frame in (1, 2):
        img = bpy.data.images.load(str(tmp_path / f"frame_{frame:04d}.exr"))
        w, h = img.size
        px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)[::-1]
        cols.append(shadow_stats(px)[1])
        scene.frame_set(frame)
        assert abs(cols[-1] - projected_pixel(scene, hole.matrix_world.translation)[1]) < 1.0
    assert cols[1] - cols[0] > 5


def test_objects_in_front_of_the_hole_stay_visible(scene, tmp_path):
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, -20, 0))
    cube = bpy.context.active_object
    mat = bpy.data.materials.new("Glow")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Emission Color"].default_value = (1.0, 0.0, 0.0, 1.0)
    bsdf.inputs["Emission Strength"].default_value = 5.0
    cube.data.materials.append(mat)
    scene.gravlensx.enabled = True
    px = render_pixels(scene, tmp_path / "cube.exr")
    h, w = px.shape[:2]
    centre = px[h // 2, w // 2]
    assert centre[0] > 1.0 and centre[0] > 5 * centre[1], centre  # the red cube, not the black shadow
    corner = px[2, 2]
    assert corner[:3].max() > 1e-3  # the lensed sky around it


def test_user_compositor_is_kept_inside_ours(scene, tmp_path):
    # The user's own compositing: the render, brightened, to the group output.
    user = bpy.data.node_groups.new("Mine", "CompositorNodeTree")
    user.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    layers = user.nodes.new("CompositorNodeRLayers")
    out = user.nodes.new("NodeGroupOutput")
    user.links.new(layers.outputs["Image"], out.inputs["Image"])
    scene.compositing_node_group = user
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    render_pixels(scene, tmp_path / "c.exr")
    tree = scene.compositing_node_group
    assert tree.name.startswith("GravLensX Composite")
    assert any(n.bl_idname == "CompositorNodeGroup" and n.node_tree == user for n in tree.nodes)


def test_unchanged_frame_reuses_the_traced_background(scene, tmp_path):
    from bl_ext.user_default.gravlensx.render import trace_frame

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    assert trace_frame(scene) is not None
    assert trace_frame(scene) is None  # nothing changed
    scene.camera.location.x += 0.5
    bpy.context.view_layer.update()
    assert trace_frame(scene) is not None


def test_properties_survive_save_and_reload(scene, tmp_path):
    hole = add_hole((1, 0, 0), mass=2.5, spin=-0.7)
    hole.gravlensx.disk_enabled = True
    hole.gravlensx.disk_outer_radius = 22.0
    scene.gravlensx.tolerance = 1e-7
    scene.gravlensx.units_per_mass = 0.5
    scene.gravlensx.method = "RK4"
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    h = next(o for o in bpy.data.objects if o.gravlensx.is_black_hole)
    assert h.gravlensx.mass == pytest.approx(2.5) and h.gravlensx.spin == pytest.approx(-0.7)
    assert h.gravlensx.disk_enabled and h.gravlensx.disk_outer_radius == pytest.approx(22.0)
    sc = bpy.context.scene.gravlensx
    assert sc.tolerance == pytest.approx(1e-7) and sc.units_per_mass == pytest.approx(0.5) and sc.method == "RK4"


def test_environment_output_gives_the_same_background_as_the_image_output(scene, tmp_path):
    scene.render.resolution_x, scene.render.resolution_y = 96, 64
    scene.cycles.samples = 16
    scene.cycles.filter_width = 0.01  # one ray per pixel centre, as the traced image
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((2, 0, 1))
    scene.gravlensx.enabled = True
    image = render_pixels(scene, tmp_path / "image.exr")
    scene.gravlensx.output = "ENVIRONMENT"
    scene.gravlensx.environment_height = 384
    scene.render.film_transparent = False
    env = render_pixels(scene, tmp_path / "env.exr")
    assert scene.world.node_tree.nodes["GravLensX Environment"].image.name == "GravLensX Environment"
    diff = np.abs(image[..., :3] - env[..., :3])
    # Same picture: sampling a 768×384 panorama instead of tracing each pixel
    # blurs edges slightly, nothing more.
    assert np.median(diff) < 0.01 and diff.mean() < 0.02, (np.median(diff), diff.mean())
    (r1, c1, s1), (r2, c2, s2) = shadow_stats(image), shadow_stats(env, threshold=0.01)
    assert abs(r1 - r2) < 0.5 and abs(c1 - c2) < 0.5 and abs(s1 - s2) < 1.0


def test_cancelling_leaves_the_previous_background_and_scene_unchanged(scene):
    import gravlensx
    from bl_ext.user_default.gravlensx import jobs, render

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    render.trace_frame(scene)
    img = bpy.data.images[render.IMAGE_NAME]
    before = np.array(img.pixels[:])
    tree = scene.compositing_node_group
    scene.camera.location.x += 1.0
    bpy.context.view_layer.update()
    with pytest.raises(gravlensx.Cancelled):
        render.trace_frame(scene, progress=lambda done, total: False)
    # The same through the background job a modal operator uses.
    job = jobs.TraceJob(render.Frame(scene)).start()
    job.cancel()
    assert job.wait(timeout=60)
    assert isinstance(job.error, gravlensx.Cancelled) and job.result is None
    assert np.array_equal(np.array(bpy.data.images[render.IMAGE_NAME].pixels[:]), before)
    assert scene.compositing_node_group == tree
    # Not cancelled, the job delivers a result the main thread applies.
    job = jobs.TraceJob(render.Frame(scene)).start()
    assert job.wait(timeout=60) and job.error is None
    job.frame.apply(scene, job.result)
    assert not np.array_equal(np.array(bpy.data.images[render.IMAGE_NAME].pixels[:]), before)


def test_passes_are_blender_images_and_saved_beside_the_render(scene, tmp_path):
    look_along_y(scene.camera, (0, -30, 2))
    hole = add_hole((0, 0, 0))
    hole.gravlensx.disk_enabled = True
    scene.gravlensx.enabled = True
    scene.gravlensx.save_passes = True
    scene.render.filepath = str(tmp_path / "shot_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.frame_start = scene.frame_end = 3
    bpy.ops.render.render(animation=True)

    def pixels(name):
        img = bpy.data.images["GravLensX " + name]
        assert tuple(img.size) == (64, 48)
        return np.array(img.pixels[:], dtype=np.float32).reshape(48, 64, 4), img.colorspace_settings.name

    (bg, cs_bg), (sky, cs_sky), (disk, _), (alpha, cs_alpha), (direction, cs_dir) = (
        pixels(n) for n in ("Background", "Sky", "Disk", "Alpha", "Direction"))
    assert cs_bg == cs_sky == "Linear Rec.709" and cs_alpha == cs_dir == "Non-Color"
    # The compositing identity holds in the images Blender sees.
    recombined = disk[..., :3] + (1 - alpha[..., :1]) * sky[..., :3]
    assert np.abs(recombined - bg[..., :3]).max() < 1e-5
    assert alpha[..., 0].max() > 0.5 and disk[..., :3].max() > 0.01
    norms = np.linalg.norm(direction[..., :3], axis=-1)
    assert np.all((np.abs(norms - 1) < 1e-5) | (norms == 0))
    # One multilayer EXR holds every pass, equal to the Blender images (row 0
    # at the top in the file, at the bottom in Blender), and Blender reads it
    # back as a multilayer image.
    from bl_ext.user_default.gravlensx import exr

    path = tmp_path / "shot_0003_gravlensx.exr"
    saved = exr.read_multilayer(str(path))
    assert sorted(saved) == ["alpha", "combined", "direction", "disk", "sky"]
    for key, blender in (("combined", bg), ("sky", sky), ("disk", disk), ("alpha", alpha), ("direction", direction)):
        n = saved[key].shape[2]
        expected = blender[::-1, :, :n]  # alpha: the single channel Blender shows as grey
        assert saved[key].shape[:2] == (48, 64) and np.abs(saved[key] - expected).max() < 1e-6, key
    loaded = bpy.data.images.load(str(path))
    tree = bpy.data.node_groups.new("read passes", "CompositorNodeTree")
    node = tree.nodes.new("CompositorNodeImage")
    node.image = loaded
    assert loaded.type == "MULTILAYER"
    assert {"Combined", "Sky", "Disk", "Mask", "Direction"} <= {o.name for o in node.outputs}


def test_overlay_geometry_matches_the_kerr_radii(scene):
    import gravlensx
    from bl_ext.user_default.gravlensx import overlay

    r = gravlensx.kerr_radii(1.0, 0.0)
    assert (r["horizon"], r["isco_prograde"], r["photon_prograde"], r["photon_retrograde"]) == pytest.approx((2, 6, 3, 3))
    r = gravlensx.kerr_radii(1.0, 1.0)
    assert (r["horizon"], r["isco_prograde"], r["photon_prograde"], r["photon_retrograde"]) == pytest.approx((1, 1, 1, 4), abs=1e-6)
    scene.gravlensx.units_per_mass = 2.0
    hole = add_hole((5, 0, 0), mass=1.0, spin=0.6)
    hole.rotation_euler = (0.4, 0.0, 0.0)
    hole.gravlensx.disk_enabled = True
    bpy.context.view_layer.update()
    lines = overlay.hole_lines(hole, 2.0)
    centre = hole.matrix_world.translation
    r_plus = 1 + math.sqrt(1 - 0.36)
    dist = {k: np.array([(v - centre).length for v in verts]) for k, verts in lines.items()}
    assert np.allclose(dist["horizon"], 2 * math.sqrt(r_plus**2 + 0.36), atol=1e-5)
    radii = gravlensx.kerr_radii(1.0, 0.6)
    inner, outer = 2 * radii["isco_prograde"], 2 * 15.0
    assert np.all(np.isclose(dist["disk"], inner, atol=1e-5) | np.isclose(dist["disk"], outer, atol=1e-5))
    assert np.isclose(dist["disk"], inner, atol=1e-5).any() and np.isclose(dist["disk"], outer, atol=1e-5).any()
    for r in (radii["photon_prograde"], radii["photon_retrograde"]):
        assert np.isclose(dist["photon"], 2 * math.sqrt(r * r + 0.36), atol=1e-5).any()
    # The spin axis is the object's local +Z.
    axis = (lines["axis"][1] - lines["axis"][0]).normalized()
    assert (axis - hole.matrix_world.to_3x3() @ Vector((0, 0, 1))).length < 1e-6


def test_f12_traces_first_when_enabled_and_is_blenders_own_when_off(scene):
    """F12 is bound (add-on keymap, Screen) to Render Lensed Image, whose
    poll is false while GravLensX is off, so F12 then renders as always; on,
    it traces (with a progress bar and Esc when interactive) and then renders,
    the render's handler reusing that trace."""
    from bl_ext.user_default.gravlensx import render

    items = [k for k in bpy.context.window_manager.keyconfigs.addon.keymaps["Screen"].keymap_items
             if k.idname == "gravlensx.render_lensed"]
    assert len(items) == 1 and (items[0].type, items[0].value) == ("F12", "PRESS")
    assert not bpy.ops.gravlensx.render_lensed.poll()
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    assert bpy.ops.gravlensx.render_lensed.poll()
    rendered = []

    def count(*_args):
        rendered.append(1)

    bpy.app.handlers.render_complete.append(count)
    try:
        assert bpy.ops.gravlensx.render_lensed() == {"FINISHED"}
    finally:
        bpy.app.handlers.render_complete.remove(count)
    assert rendered == [1] and render._last["stats"]["rays"] == 64 * 48
    assert render.Frame(scene).unchanged()  # the render reused the trace


def test_render_thread_trace_progress_reaches_the_status_bar_timer(scene, monkeypatch):
    """A frame traced by the render handlers reports its progress to a shared
    text that a main-thread timer puts in the status bar, and clears it when done."""
    from bl_ext.user_default.gravlensx import render

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    seen, shown = [], []

    def tracing(scene, depsgraph=None, progress=None):
        for done in (12, 48):
            progress(done, 48)
            seen.append(render._progress["text"])

    monkeypatch.setattr(render, "trace_frame", tracing)
    render.trace_for_render(scene)
    assert seen == ["GravLensX: tracing the lensed background of frame 1: 25%",
                    "GravLensX: tracing the lensed background of frame 1: 100%"]
    assert render._progress["text"] is None  # cleared once the frame is traced
    monkeypatch.setattr(render, "set_status", shown.append)
    render._progress.update(text="GravLensX: tracing the lensed background of frame 1: 50%", shown=None)
    assert render.show_progress() == 0.25 and render.show_progress() == 0.25
    render._progress["text"] = None
    render.show_progress()
    assert shown == ["GravLensX: tracing the lensed background of frame 1: 50%", None]  # set once, then restored


def test_overlay_draw_code_runs_against_the_gpu_api(scene, monkeypatch):
    """The overlay's draw handler, run against the gpu stand-in (names, shader,
    uniforms and attributes checked against this Blender's gpu module): one
    line batch per drawn feature of each visible hole, with its colour."""
    from bl_ext.user_default.gravlensx import overlay
    from gpu_standin import Recorder

    with_disk = add_hole((0, 0, 0), spin=0.5)
    with_disk.gravlensx.disk_enabled = True
    plain = add_hole((12, 0, 0))
    hidden = add_hole((-12, 0, 0))
    hidden.hide_set(True)
    rec = Recorder(viewport=(0, 0, 800, 450)).install(monkeypatch)
    overlay.draw()
    expected = [(kind, len(verts)) for obj in (with_disk, plain)
                for kind, verts in overlay.hole_lines(obj, 1.0).items() if verts]
    assert [kind for kind, _ in expected].count("disk") == 1 and len(expected) == 7
    assert len(rec.draws) == len(expected)
    for (shader, primitive, count, uniforms), (kind, n) in zip(rec.draws, expected):
        assert (shader, primitive, count) == ("POLYLINE_UNIFORM_COLOR", "LINES", n)
        assert uniforms["color"] == overlay.COLOURS[kind]
        assert tuple(uniforms["viewportSize"]) == (800, 450) and uniforms["lineWidth"] == overlay.LINE_WIDTH
    assert rec.state["blend"] == "NONE"  # state restored for whatever draws next


def test_live_preview_traces_the_view_on_a_worker_and_draws_it(scene, monkeypatch):
    """The preview's timer and draw handler, driven with a stand-in 3D view
    (the scene camera's matrices) and the gpu stand-in: the first tick starts a
    trace, a later one collects it, the draw uploads it as a texture filling the
    view; an unchanged view starts nothing, a moved hole starts a new trace."""
    from types import SimpleNamespace

    from bl_ext.user_default.gravlensx import preview
    from gpu_standin import Recorder

    look_along_y(scene.camera, (0, -30, 0))
    hole = add_hole((0, 0, 0))
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    region = SimpleNamespace(width=384, height=216)
    rv3d = SimpleNamespace(view_matrix=scene.camera.matrix_world.inverted(),
                           window_matrix=scene.camera.calc_matrix_camera(depsgraph, x=384, y=216))
    redraws = []
    area = SimpleNamespace(tag_redraw=lambda: redraws.append(1))
    monkeypatch.setattr(preview, "_find_view", lambda: (area, region, rv3d))
    preview._state.update(on=True, key=None)
    try:
        assert preview._tick() == 0.2 and preview._state["job"] is not None
        job = preview._state["job"]
        job._thread.join(timeout=60)  # the worker is done; the tick (not this test) collects the result
        preview._tick()
        assert preview._state["job"] is None and preview._state["error"] is None and redraws
        pixels = preview._state["pixels"]
        direct = preview.view_frame(scene, region, rv3d).compute()["combined"]
        assert pixels.shape == (108, 192, 4)
        assert np.array_equal(pixels[::-1, :, :3], direct[..., :3])  # stored bottom row first
        dark = pixels[..., :3].max(axis=-1) < 1e-6
        assert 20 < dark.sum() < dark.size / 2  # the shadow is in view

        rec = Recorder(viewport=(0, 0, 384, 216)).install(monkeypatch)
        preview._draw()
        (texture,) = rec.textures
        assert texture["size"] == (192, 108) and texture["format"] == "RGBA16F"
        shader, _, _, uniforms, position, width, height = rec.draws[0]
        assert shader == "IMAGE_SCENE_LINEAR_TO_REC709_SRGB" and uniforms["image"] is texture
        assert (position, width, height) == ((0, 0), 384, 216)

        preview._tick()
        assert preview._state["job"] is None  # nothing changed: nothing traced
        hole.location.x = 3.0
        bpy.context.view_layer.update()
        preview._tick()
        assert preview._state["job"] is not None
    finally:
        preview.stop()
    assert preview._state["job"] is None and preview._state["pixels"] is None


def test_a_missing_texture_gives_a_message_and_a_marked_frame_not_a_traceback(scene, tmp_path):
    from bl_ext.user_default.gravlensx import render

    look_along_y(scene.camera, (0, -30, 0))
    hole = add_hole((0, 0, 0))
    hole.gravlensx.disk_enabled = True
    missing = bpy.data.images.new("lost", 4, 4)
    missing.source = "FILE"
    missing.filepath = str(tmp_path / "does_not_exist.png")
    hole.gravlensx.disk_texture = missing
    scene.gravlensx.enabled = True
    px = render_pixels(scene, tmp_path / "err.exr")  # must not raise
    assert "disk texture" in render.last_error() and "not found" in render.last_error()
    assert np.allclose(px[2, 2, :3], (1.0, 0.0, 1.0), atol=1e-3)  # magenta, not a stale background
    hole.gravlensx.disk_texture = None
    render_pixels(scene, tmp_path / "ok.exr")
    assert render.last_error() is None


def test_preview_camera_from_view_matrices_sees_what_the_scene_camera_sees(scene):
    """The viewport preview derives its camera from a view and projection
    matrix; fed the scene camera's, it must trace exactly the render's rays."""
    import gravlensx
    from bl_ext.user_default.gravlensx import export, preview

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


def test_preview_toggle_refuses_background_mode_with_a_message(scene):
    with pytest.raises(RuntimeError, match="background mode"):
        bpy.ops.gravlensx.preview_toggle()


def test_two_traces_at_once_are_refused_not_interleaved(scene):
    from bl_ext.user_default.gravlensx import jobs, render

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    scene.gravlensx.method = "EULER"  # slow enough to still be running
    first = jobs.TraceJob(render.Frame(scene)).start()
    with pytest.raises(jobs.JobBusy, match="already running"):
        jobs.TraceJob(render.Frame(scene)).start()
    first.cancel()
    assert first.wait(timeout=60)
    second = jobs.TraceJob(render.Frame(scene))
    second.start().cancel()
    assert second.wait(timeout=60)


def test_switching_off_restores_the_users_compositor_and_film(scene, tmp_path):
    user = bpy.data.node_groups.new("Mine", "CompositorNodeTree")
    scene.compositing_node_group = user
    scene.render.film_transparent = False
    add_hole((0, 0, 0))
    look_along_y(scene.camera, (0, -30, 0))
    scene.gravlensx.enabled = True
    assert scene.render.film_transparent and scene.compositing_node_group.name.startswith("GravLensX")
    scene.gravlensx.enabled = False
    assert scene.compositing_node_group == user and not scene.render.film_transparent


def test_panoramic_camera_sees_the_sky_as_cycles_does(scene, tmp_path):
    """No holes: through an equirectangular Blender camera, the traced sky must
    show the same directions as Cycles' own render of the World texture. The
    texture encodes its (u, v) in red and green, so each pixel tells which sky
    direction it saw."""
    import gravlensx

    u = (np.arange(256) + 0.5) / 256
    v = (np.arange(128) + 0.5) / 128
    tex = np.zeros((128, 256, 3), np.float32)
    tex[..., 0], tex[..., 1] = u[None, :], v[:, None]
    gravlensx.save_image(tmp_path / "sky.exr", tex)
    world = bpy.data.worlds.new("World")
    scene.world = world
    env = world.node_tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(str(tmp_path / "sky.exr"))
    world.node_tree.links.new(env.outputs["Color"], world.node_tree.nodes["Background"].inputs["Color"])
    cam = scene.camera
    cam.data.type = "PANO"
    cam.data.panorama_type = "EQUIRECTANGULAR"
    cam.location = (0, 0, 0)
    cam.rotation_euler = (1.2, 0.0, 0.7)
    scene.render.resolution_x, scene.render.resolution_y = 128, 64
    scene.cycles.samples = 1
    scene.cycles.filter_width = 0.01
    cycles = render_pixels(scene, tmp_path / "cycles.exr")
    scene.gravlensx.enabled = True
    ours = render_pixels(scene, tmp_path / "ours.exr")

    def seen(px):
        phi, theta = (0.5 - px[..., 0]) * 2 * np.pi, px[..., 1] * np.pi
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1), px[..., 0]

    (da, ua), (db, ub) = seen(cycles), seen(ours)
    away_from_seam = (ua > 0.05) & (ua < 0.95) & (ub > 0.05) & (ub < 0.95)
    angle = np.degrees(np.arccos(np.clip((da * db).sum(-1), -1, 1)))[away_from_seam]
    pixel = 360 / 128
    assert away_from_seam.mean() > 0.8
    assert np.median(angle) < 0.2 * pixel and np.quantile(angle, 0.9) < 0.5 * pixel, (np.median(angle), np.quantile(angle, 0.9))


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


def test_train_fields_then_render_with_them(scene, tmp_path):
    import os

    if os.environ.get("GRAVLENSX_REQUIRE_NEURAL"):
        import gravlensx.neural as neural
    else:
        neural = pytest.importorskip("gravlensx.neural")
    from bl_ext.user_default.gravlensx import render
    a, _ = _two_hole_scene(scene)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "holes.blend"))
    s = scene.gravlensx
    s.enabled = True
    s.method = "NEURAL"
    s.neural_preset = "TEST"
    # No fields yet: a clear message, no traceback.
    with pytest.raises(ValueError, match="Train Fields"):
        render.trace_frame(scene)
    assert bpy.ops.gravlensx.train_fields() == {"FINISHED"}
    files = list((tmp_path / "gravlensx_fields").glob("*.glxfields"))
    assert len(files) == 1
    fields = neural.load(files[0])
    assert fields.config["preset"] == "test" and fields.complete
    stats = render.trace_frame(scene)
    assert stats["method"] == "neural" and 0 < stats["flagged"] < stats["rays"]
    neural_px = np.array(bpy.data.images[render.IMAGE_NAME].pixels[:]).reshape(36, 64, 4)[::-1]
    # The classical render of the same frame with the same (origin-centred) sky.
    import gravlensx
    from bl_ext.user_default.gravlensx import export

    classical_px = gravlensx.render(export.scene_to_dict(scene, sky_at_origin=True), passes=["combined"])["combined"]
    mse = np.mean((np.clip(neural_px[..., :3], 0, 1) - np.clip(classical_px[..., :3], 0, 1)) ** 2)
    assert 10 * np.log10(1 / mse) > 20.0  # the test preset with fallback (tests/test_neural.py states the same)
    # Moving the camera keeps the fields; changing a hole needs new ones.
    s.method = "NEURAL"
    scene.camera.location.x += 3.0
    bpy.context.view_layer.update()
    assert render.trace_frame(scene)["method"] == "neural"
    a.gravlensx.mass = 1.1
    with pytest.raises(ValueError, match="Train Fields"):
        render.trace_frame(scene)
    # AUTO on a machine without a GPU: the classical tracer.
    a.gravlensx.mass = 1.0
    s.method = "AUTO"
    assert render.trace_frame(scene)["method"] == ("neural" if neural.cuda_available() else "adaptive")
