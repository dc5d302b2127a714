"""Rendering with Cycles through the render handlers and the compositor:
shadows against analytic results and Blender's own projection, passes,
outputs, errors."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from blender_helpers import (
    add_hole,
    look_along_y,
    projected_pixel,
    render_pixels,
    seen_directions,
    shadow_stats,
    uv_world,
)

from analytic import critical_coordinate_angle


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
    if mat.node_tree is None:  # before 5.0
        mat.use_nodes = True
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


GROUP_COMPOSITOR = "compositing_node_group" in bpy.types.Scene.bl_rna.properties  # 5.x


def user_compositing(scene):
    """The user's own compositing: the render, brightened, to the output.
    Returns the node (before 5.0) or group (5.x) that does it."""
    if GROUP_COMPOSITOR:
        user = bpy.data.node_groups.new("Mine", "CompositorNodeTree")
        user.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        layers = user.nodes.new("CompositorNodeRLayers")
        out = user.nodes.new("NodeGroupOutput")
        user.links.new(layers.outputs["Image"], out.inputs["Image"])
        scene.compositing_node_group = user
        return user
    scene.use_nodes = True
    tree = scene.node_tree
    layers = next(n for n in tree.nodes if n.type == "R_LAYERS")
    out = next(n for n in tree.nodes if n.type == "COMPOSITE")
    bright = tree.nodes.new("CompositorNodeBrightContrast")
    tree.links.new(layers.outputs["Image"], bright.inputs["Image"])
    tree.links.new(bright.outputs["Image"], out.inputs["Image"])
    return bright


def composite_source(scene):
    """The node whose output reaches the scene's final composite (before 5.0)."""
    out = next(n for n in scene.node_tree.nodes if n.type == "COMPOSITE")
    return out.inputs["Image"].links[0].from_node


def test_user_compositor_is_kept_inside_ours(scene, tmp_path):
    user = user_compositing(scene)
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    px = render_pixels(scene, tmp_path / "c.exr")
    assert (px[..., :3].max(axis=-1) < 1e-6).sum() > 20  # the lensed background is in the render
    if GROUP_COMPOSITOR:
        tree = scene.compositing_node_group
        assert tree.name.startswith("GravLensX Composite")
        assert any(n.bl_idname == "CompositorNodeGroup" and n.node_tree == user for n in tree.nodes)
    else:
        over = composite_source(scene)
        assert over.type == "ALPHAOVER" and over.inputs[2].links[0].from_node == user


def test_unchanged_frame_reuses_the_traced_background(scene, tmp_path):
    from bl_ext.user_default.gravlensx.frame import trace_frame

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    assert trace_frame(scene) is not None
    assert trace_frame(scene) is None  # nothing changed
    scene.camera.location.x += 0.5
    bpy.context.view_layer.update()
    assert trace_frame(scene) is not None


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
        pixels(n) for n in ("Background", "Sky", "Disk", "Alpha", "Direction")
    )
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
    from bl_ext.user_default.gravlensx import images

    named = (("combined", bg), ("sky", sky), ("disk", disk), ("alpha", alpha), ("direction", direction))
    if images.openimageio() is None:  # bpy 4.2 bundles no OpenImageIO: an EXR per pass
        assert not (tmp_path / "shot_0003_gravlensx.exr").exists()
        for key, blender in named:
            img = bpy.data.images.load(str(tmp_path / f"shot_0003_gravlensx_{key}.exr"))
            back = np.array(img.pixels[:], dtype=np.float32).reshape(48, 64, 4)
            n = 1 if key == "alpha" else 3
            assert np.abs(back[..., :n] - blender[..., :n]).max() < 1e-6, key
        return
    path = tmp_path / "shot_0003_gravlensx.exr"
    saved = images.read_multilayer(str(path))
    assert sorted(saved) == ["alpha", "combined", "direction", "disk", "sky"]
    for key, blender in named:
        n = saved[key].shape[2]
        expected = blender[::-1, :, :n]  # alpha: the single channel Blender shows as grey
        assert saved[key].shape[:2] == (48, 64) and np.abs(saved[key] - expected).max() < 1e-6, key
    loaded = bpy.data.images.load(str(path))
    tree = bpy.data.node_groups.new("read passes", "CompositorNodeTree")
    node = tree.nodes.new("CompositorNodeImage")
    node.image = loaded
    assert loaded.type == "MULTILAYER"
    assert {"Combined", "Sky", "Disk", "Mask", "Direction"} <= {o.name for o in node.outputs}


def test_a_missing_texture_gives_a_message_and_a_marked_frame_not_a_traceback(scene, tmp_path):
    from bl_ext.user_default.gravlensx import errors

    look_along_y(scene.camera, (0, -30, 0))
    hole = add_hole((0, 0, 0))
    hole.gravlensx.disk_enabled = True
    missing = bpy.data.images.new("lost", 4, 4)
    missing.source = "FILE"
    missing.filepath = str(tmp_path / "does_not_exist.png")
    hole.gravlensx.disk_texture = missing
    scene.gravlensx.enabled = True
    px = render_pixels(scene, tmp_path / "err.exr")  # must not raise
    assert "disk texture" in errors.last_error() and "not found" in errors.last_error()
    assert np.allclose(px[2, 2, :3], (1.0, 0.0, 1.0), atol=1e-3)  # magenta, not a stale background
    hole.gravlensx.disk_texture = None
    render_pixels(scene, tmp_path / "ok.exr")
    assert errors.last_error() is None


@pytest.mark.parametrize("had_compositing", [False, True])
def test_switching_off_restores_the_users_compositor_and_film(scene, had_compositing):
    user = user_compositing(scene) if had_compositing else None
    scene.render.film_transparent = False
    add_hole((0, 0, 0))
    look_along_y(scene.camera, (0, -30, 0))
    scene.gravlensx.enabled = True
    assert scene.render.film_transparent
    scene.gravlensx.enabled = False
    assert not scene.render.film_transparent
    if GROUP_COMPOSITOR:
        assert scene.compositing_node_group == user
    else:
        assert scene.use_nodes == had_compositing
        assert not any(n.name.startswith("GravLensX") for n in scene.node_tree.nodes)
        if had_compositing:
            assert composite_source(scene) == user


def test_panoramic_camera_sees_the_sky_as_cycles_does(scene, tmp_path):
    """No holes: through an equirectangular Blender camera, the traced sky must
    show the same directions as Cycles' own render of the World texture. The
    texture encodes its (u, v) in red and green, so each pixel tells which sky
    direction it saw."""
    uv_world(scene, tmp_path)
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

    (da, ua), (db, ub) = (seen_directions(cycles), cycles[..., 0]), (seen_directions(ours), ours[..., 0])
    away_from_seam = (ua > 0.05) & (ua < 0.95) & (ub > 0.05) & (ub < 0.95)
    angle = np.degrees(np.arccos(np.clip((da * db).sum(-1), -1, 1)))[away_from_seam]
    pixel = 360 / 128
    assert away_from_seam.mean() > 0.8
    median, q90 = np.median(angle), np.quantile(angle, 0.9)
    assert median < 0.2 * pixel and q90 < 0.5 * pixel, (median, q90)


def test_render_thread_trace_progress_reaches_the_status_bar_timer(scene, monkeypatch):
    """A frame traced by the render handlers reports its progress to a shared
    text that a main-thread timer puts in the status bar, and clears it when done."""
    from bl_ext.user_default.gravlensx import frame, handlers
    from bl_ext.user_default.gravlensx.state import SESSION

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    seen, shown = [], []

    def tracing(scene, depsgraph=None, progress=None):
        for done in (12, 48):
            progress(done, 48)
            seen.append(SESSION.progress_text)

    monkeypatch.setattr(frame, "trace_frame", tracing)
    frame.trace_for_render(scene)
    assert seen == [
        "GravLensX: tracing the lensed background of frame 1: 25%",
        "GravLensX: tracing the lensed background of frame 1: 100%",
    ]
    assert SESSION.progress_text is None  # cleared once the frame is traced
    monkeypatch.setattr(handlers, "set_status", shown.append)
    SESSION.progress_text, SESSION.progress_shown = "GravLensX: tracing the lensed background of frame 1: 50%", None
    assert handlers.show_progress() == 0.25 and handlers.show_progress() == 0.25
    SESSION.progress_text = None
    handlers.show_progress()
    assert shown == ["GravLensX: tracing the lensed background of frame 1: 50%", None]  # set once, then restored


def _grey_world(scene):
    from bl_ext.user_default.gravlensx import compat

    world = bpy.data.worlds.new("Grey")
    scene.world = world
    tree = compat.world_tree(world)
    background = next(n for n in tree.nodes if n.type == "BACKGROUND")
    background.inputs["Color"].default_value = (0.2, 0.2, 0.2, 1.0)
    return world


@pytest.mark.parametrize(
    "steps",
    [
        ["IMAGE", "ENVIRONMENT", "IMAGE", "OFF"],
        ["ENVIRONMENT", "IMAGE", "ENVIRONMENT", "OFF"],
        ["IMAGE", "OFF", "ENVIRONMENT", "OFF", "IMAGE"],
    ],
    ids=lambda steps: "-".join(steps),
)
def test_switching_outputs_in_any_order_renders_what_the_last_switch_asked_for(scene, tmp_path, steps):
    """Each step ticks Lensed Background (or sets Output while ticked) in the
    order a user might: the render after it has the lensed shadow in it for
    Image and Environment, opaque everywhere, and none when switched off."""
    scene.render.resolution_x, scene.render.resolution_y = 48, 32
    scene.gravlensx.environment_height = 96
    scene.cycles.samples = 1
    world = _grey_world(scene)
    look_along_y(scene.camera, (0, -20, 0))
    add_hole((0, 0, 0))
    s = scene.gravlensx
    for i, step in enumerate(steps):
        if step == "OFF":
            s.enabled = False
        elif s.enabled:
            s.output = step
        else:
            s.output = step
            s.enabled = True
        px = render_pixels(scene, tmp_path / f"{i}_{step}.exr")
        dark = (px[..., :3].max(axis=-1) < 1e-3).sum()
        assert np.all(px[..., 3] > 0.999), (i, step, "transparent pixels")
        if step == "OFF":
            assert dark == 0, (i, step)
            assert "GravLensX Environment" not in world.node_tree.nodes
            assert not scene.render.film_transparent
        else:
            assert dark > 20, (i, step, dark)
