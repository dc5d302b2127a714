"""Output Lensed Scene: Cycles renders the scene through a custom camera that
follows the lensing map. Headless Cycles on the CPU, small images, a fixed
seed; every test compares numbers (against the plain render, the core's own
rays, the Image output, analytic shadows)."""

from __future__ import annotations

import math
import os

import bpy
import numpy as np
import pytest
from blender_helpers import (
    add_hole,
    compositor,
    load_pixels,
    look_along_y,
    projected_pixel,
    render_pixels,
    seen_directions,
    shadow_stats,
    uv_world,
)

from analytic import critical_coordinate_angle, einstein_ring_edges

HAS_CUSTOM_CAMERA = "CUSTOM" in bpy.types.Camera.bl_rna.properties["type"].enum_items.keys()
needs_custom_camera = pytest.mark.skipif(not HAS_CUSTOM_CAMERA, reason="Blender before 4.5 has no custom cameras")


def emissive(name, location, radius, strength=4.0, colour=(1.0, 1.0, 1.0)):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, location=location, segments=24, ring_count=12)
    obj = bpy.context.active_object
    obj.name = name
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    em = nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*colour, 1.0)
    em.inputs["Strength"].default_value = strength
    mat.node_tree.links.new(em.outputs["Emission"], nodes["Material Output"].inputs["Surface"])
    obj.data.materials.append(mat)
    return obj


def world_colour(scene, colour):
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    if hasattr(world, "use_nodes") and not world.use_nodes:
        world.use_nodes = True
    bg = next(n for n in world.node_tree.nodes if n.type == "BACKGROUND")
    bg.inputs["Color"].default_value = (*colour, 1.0)


def lensed_setup(scene, tmp_path, samples=16):
    scene.cycles.samples = samples
    scene.cycles.seed = 7
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.gravlensx.map_dir = str(tmp_path / "maps")
    scene.gravlensx.enabled = True
    scene.gravlensx.output = "SCENE"


def addon():
    from bl_ext.user_default import gravlensx

    return gravlensx


def uniform_interior(px: np.ndarray) -> np.ndarray:
    """Pixels whose 3 × 3 neighbourhood has one colour (no silhouette in it)."""
    ok = np.ones(px.shape[:2], bool)
    for axis in (0, 1):
        for shift in (-1, 1):
            ok &= (np.abs(np.roll(px, shift, axis=axis) - px) < 1e-3).all(-1)
    ok[[0, -1], :], ok[:, [0, -1]] = False, False
    return ok


@needs_custom_camera
def test_with_no_holes_the_lensed_scene_is_the_perspective_render(scene, tmp_path):
    """The spheres are traced as geometry: Cycles takes each ray over just
    before a sphere, so inside their silhouettes and in the World the
    picture is the plain render's, and across a silhouette each sphere's
    light is the same in all (the map resolves edges at its own samples)."""
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    look_along_y(scene.camera, (0, -30, 0))
    world_colour(scene, (0.2, 0.3, 0.5))
    emissive("A", (3, 40, 1), 2.0, colour=(1.0, 0.4, 0.1))
    emissive("B", (-6, 60, -3), 3.0, colour=(0.2, 1.0, 0.3))
    scene.cycles.samples, scene.cycles.seed, scene.cycles.use_denoising = 16, 7, False
    scene.cycles.pixel_filter_type = "BOX"
    plain = render_pixels(scene, tmp_path / "plain.exr")[..., :3]
    lensed_setup(scene, tmp_path)
    lensed = render_pixels(scene, tmp_path / "lensed.exr")[..., :3]
    assert scene.camera.data.type == "CUSTOM"
    gx = addon()
    frame = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get())
    assert frame.geometry.names == ["A", "B"]  # traced, not composited flat
    inside = uniform_interior(plain) & uniform_interior(lensed)
    assert inside.mean() > 0.8 and (plain[inside].max(-1) > 1.5).sum() > 15  # the spheres' interiors are in it
    np.testing.assert_allclose(lensed[inside], plain[inside], atol=1e-3)
    # Each sphere's light (red: A, green: B), summed over the frame.
    for channel in (0, 1):
        total_plain, total_lensed = plain[..., channel].sum(), lensed[..., channel].sum()
        assert abs(total_lensed - total_plain) < 0.02 * total_plain, (channel, total_lensed, total_plain)


def focal_px(scene):
    cam = scene.camera.data
    return (scene.render.resolution_x / 2) / (0.5 * cam.sensor_width / cam.lens)


def ring_scene(scene, tmp_path):
    """A ball of 1 M 20 M behind a Schwarzschild hole, seen from 40 M at
    96×72: its Einstein ring's brightness-weighted radius in pixels, and
    the radius the exact orbit equation predicts for an evenly bright ring."""
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    look_along_y(scene.camera, (0, -40, 0))
    world_colour(scene, (0.0, 0.0, 0.0))
    add_hole((0, 0, 0))
    emissive("Source", (0, 20, 0), 1.0, strength=50.0)
    lensed_setup(scene, tmp_path)
    px = render_pixels(scene, tmp_path / "ring.exr")[..., :3].max(axis=-1)
    h, w = px.shape
    rows, cols = np.mgrid[0:h, 0:w]
    r = np.hypot(rows - (h - 1) / 2, cols - (w - 1) / 2)
    shadow = focal_px(scene) * math.tan(critical_coordinate_angle(40.0))
    weights = px * (px > 0.1 * px.max()) * (r > shadow + 3)  # the primary ring
    inner, outer = (focal_px(scene) * math.tan(a) for a in einstein_ring_edges(40.0, 20.0, 1.0))
    return (r * weights).sum() / weights.sum(), 2 / 3 * (outer**3 - inner**3) / (outer**2 - inner**2)


@needs_custom_camera
def test_the_worlds_sky_through_a_far_lensing_sphere_matches_the_image_output(scene, tmp_path):
    uv_world(scene, tmp_path)
    scene.render.resolution_x, scene.render.resolution_y = 96, 64
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((2, 0, 1))
    scene.cycles.samples = 16
    scene.cycles.seed = 7
    scene.gravlensx.sky_radius = 1e4  # Output Image's sky sphere; Lensed Scene sets its own far boundary
    scene.gravlensx.enabled = True
    image = render_pixels(scene, tmp_path / "image.exr")
    scene.gravlensx.map_dir = str(tmp_path / "maps")
    scene.gravlensx.output = "SCENE"
    assert not scene.render.film_transparent  # the World is Cycles' own again
    lensed = render_pixels(scene, tmp_path / "lensed.exr")
    # The same shadow. The traced image samples pixel centres; the camera
    # blends the map's transmittance between samples, so its fully dark
    # pixels end up to a map sample (1.5 px here, diagonally) inside the rim
    # (the shadow's true area is tested against the analytic radius below).
    (r1, c1, s1), (r2, c2, s2) = shadow_stats(image), shadow_stats(lensed)
    assert abs(r1 - r2) < 0.5 and abs(c1 - c2) < 0.5 and s1 - 2.5 < s2 <= s1, ((r1, c1, s1), (r2, c2, s2))
    # The same sky directions, away from the shadow's rim (where a pixel's
    # rays fan out) and the texture's seam (the exit point's offset from the
    # camera, 30 M / 1e4 M of a radian, is far below a texel).
    dark = (image[..., :3].max(-1) < 1e-6) | (lensed[..., :3].max(-1) < 1e-6)
    near_rim = dark.copy()
    for axis in (0, 1):
        for shift in (-3, -2, -1, 1, 2, 3):
            near_rim |= np.roll(dark, shift, axis=axis)
    sky = ~near_rim & (image[..., 0] > 0.05) & (image[..., 0] < 0.95)
    # and away from the frame's border, where Cycles' samples reach past the
    # pixel centres the traced image was sampled at.
    sky[:2], sky[-2:], sky[:, :2], sky[:, -2:] = False, False, False, False
    sky &= (lensed[..., 0] > 0.05) & (lensed[..., 0] < 0.95)
    angle = np.degrees(np.arccos(np.clip((seen_directions(image) * seen_directions(lensed)).sum(-1), -1, 1)))[sky]
    pixel = 360 / 256  # of the sky texture
    assert sky.mean() > 0.5
    median, q90 = np.median(angle), np.quantile(angle, 0.9)
    print(f"sky directions, Lensed Scene against Image: median {median:.3f}°, 90% {q90:.3f}°")
    # Cycles averages 16 jittered rays per pixel, the traced image takes its
    # centre: within a quarter of a sky texel (0.35°, under a frame pixel).
    assert median < 0.25 * pixel and q90 < 0.6 * pixel, (median, q90)


@needs_custom_camera
def test_the_shadow_renders_black_with_the_analytic_radius(scene, tmp_path):
    scene.render.resolution_x = scene.render.resolution_y = 97
    world_colour(scene, (0.5, 0.5, 0.5))
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    lensed_setup(scene, tmp_path, samples=4)
    px = render_pixels(scene, tmp_path / "shadow.exr")
    row, col, _ = shadow_stats(px)
    # Cycles samples the whole pixel: the shadow's area is its coverage.
    coverage = np.clip(1 - px[..., :3].mean(-1) / 0.5, 0, 1)
    radius = math.sqrt(coverage.sum() / math.pi)
    expected = focal_px(scene) * math.tan(critical_coordinate_angle(30.0))
    assert abs(radius - expected) < 0.5, (radius, expected)
    assert abs(row - 48) < 0.5 and abs(col - 48) < 0.5
    assert px[46:51, 46:51, :3].max() == 0.0  # no stray rays inside
    # Outside, the World's grey (no lamp, no objects): unchanged by lensing.
    assert abs(np.median(px[..., :3]) - 0.5) < 1e-3


def moving_hole_animation(scene, tmp_path, size, samples):
    """Frames 1–2: a hole moving from x = −3 to 3 in front of an emissive
    sphere behind it, seen through Lensed Scene."""
    scene.render.resolution_x, scene.render.resolution_y = size
    look_along_y(scene.camera, (0, -60, 0))
    world_colour(scene, (0.05, 0.05, 0.05))
    hole = add_hole((-3, 0, 0))
    hole.keyframe_insert("location", frame=1)
    hole.location = (3, 0, 0)
    hole.keyframe_insert("location", frame=2)
    emissive("Source", (0, 60, 0), 1.5, strength=50.0)
    lensed_setup(scene, tmp_path, samples=samples)
    scene.frame_start, scene.frame_end = 1, 2
    return hole


@needs_custom_camera
def test_a_two_frame_animation_writes_two_different_frames_and_reuses_maps(scene, tmp_path):
    hole = moving_hole_animation(scene, tmp_path, (64, 48), samples=4)
    scene.render.filepath = str(tmp_path / "frame_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.frame_set(1)  # as a farm opens the file
    bpy.ops.render.render(animation=True)
    frames = [load_pixels(tmp_path / f"frame_{frame:04d}.exr") for frame in (1, 2)]
    assert np.abs(frames[0][..., :3] - frames[1][..., :3]).mean() > 0.1 * frames[0][..., :3].mean()
    maps = sorted(os.listdir(tmp_path / "maps"))
    assert len(maps) == 8, maps  # two frames × (ray, position, disk, the manifest)
    for frame, px in zip((1, 2), frames, strict=True):
        # Each frame's shadow where Blender projects that frame's hole, and
        # the frame as a still of it renders it (same seed: same numbers).
        scene.frame_set(frame)
        _, col, _ = shadow_stats(px, threshold=1e-3)
        assert abs(col - projected_pixel(scene, hole.matrix_world.translation)[1]) < 1.0, (frame, col)
        still = render_pixels(scene, tmp_path / f"still_{frame}.exr")
        assert np.abs(still[..., :3] - px[..., :3]).max() < 1e-4
    # Rendering frame 1 again finds its map on disk and traces nothing.
    gx = addon()
    scene.frame_set(1)
    before = {m: os.path.getmtime(tmp_path / "maps" / m) for m in maps}
    gx.state.SESSION.forget_frames()
    assert gx.frame.trace_frame(scene) is None
    assert {m: os.path.getmtime(tmp_path / "maps" / m) for m in maps} == before


@needs_custom_camera
def test_switching_off_restores_the_users_camera_and_compositor(scene, tmp_path):
    cam = scene.camera.data
    cam.type = "PANO"
    cam.panorama_type = "EQUIRECTANGULAR"
    lensed_setup(scene, tmp_path)
    assert cam.type == "CUSTOM" and cam.custom_shader.name == "GravLensX Lens"
    assert "ray_map" in cam.cycles_custom
    tree = compositor(scene)
    assert tree is not None and "GravLensX Alpha Over" in tree.nodes
    scene.gravlensx.output = "IMAGE"
    assert cam.type == "PANO" and cam.custom_shader is None
    scene.gravlensx.output = "SCENE"
    assert cam.type == "CUSTOM"
    scene.gravlensx.enabled = False
    assert cam.type == "PANO" and cam.panorama_type == "EQUIRECTANGULAR"
    tree = compositor(scene)
    assert tree is None or not any(n.name.startswith("GravLensX") for n in tree.nodes)
    assert "GravLensX Near Scene" not in bpy.data.scenes
    assert not any(o.name.startswith("GravLensX Near") for o in bpy.data.objects)


@needs_custom_camera
def test_an_object_in_front_of_the_hole_hides_its_shadow(scene, tmp_path):
    """A small sphere 10 BU in front of the camera, between it and the hole:
    the rays to it barely bend, so it sits where Blender projects it, at its
    projected size, in its own colour, with the shadow black around it."""
    scene.render.resolution_x = scene.render.resolution_y = 65
    look_along_y(scene.camera, (0, -30, 0))
    world_colour(scene, (0.5, 0.5, 0.5))
    add_hole((0, 0, 0))
    emissive("Near", (0, -20, 0), 0.5, strength=1.0, colour=(0.0, 1.0, 0.0))
    lensed_setup(scene, tmp_path, samples=4)
    px = render_pixels(scene, tmp_path / "near.exr")
    centre = px[30:35, 30:35, :3]
    assert np.allclose(centre, (0.0, 1.0, 0.0), atol=1e-3), centre.mean(axis=(0, 1))
    coverage = np.clip(px[..., 1] - px[..., 0], 0, 1)  # green over the grey World and the black shadow
    radius_px = math.sqrt(coverage[20:45, 20:45].sum() / math.pi)
    expected = focal_px(scene) * math.tan(math.asin(0.5 / 10.0))
    assert abs(radius_px - expected) < 0.5, (radius_px, expected)
    ring = px[20:45, 20:45, :3].max(-1)
    assert (ring[coverage[20:45, 20:45] < 1e-3] < 1e-6).sum() > 100  # the shadow around it
    assert abs(np.median(px[..., :3]) - 0.5) < 1e-3
    assert not any(s.name.startswith("GravLensX Near") for s in bpy.data.scenes)  # one render, no flat copy


def test_lensed_scene_says_what_it_needs(scene, tmp_path):
    """Blender 4.5+ and Cycles; before 4.5 the mode gives a message (panel
    and render), never a crash."""
    gx = addon()
    scene.render.engine = (
        "BLENDER_EEVEE_NEXT"
        if "BLENDER_EEVEE_NEXT" in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items.keys()
        else "BLENDER_EEVEE"
    )
    why = gx.lensed.unsupported(scene)
    assert why is not None and ("Cycles" in why or "4.5" in why)
    scene.render.engine = "CYCLES"
    why = gx.lensed.unsupported(scene)
    if HAS_CUSTOM_CAMERA:
        assert why is None
        return
    assert "needs Blender 4.5" in why, why
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    lensed_setup(scene, tmp_path)
    assert scene.camera.data.type == "PERSP"  # nothing was changed
    render_pixels(scene, tmp_path / "old.exr")
    assert "needs Blender 4.5" in (gx.errors.last_error() or ""), gx.errors.last_error()


@needs_custom_camera
def test_a_saved_file_renders_its_animation_on_a_farm_node_with_no_extra_steps(scene, tmp_path, installed):
    """As `blender -b file.blend -a` on a fresh machine: the extension
    installed, the .blend opened, the animation rendered; the maps are traced
    there (none were shipped) into the folder beside the .blend."""
    import shutil
    import subprocess
    import sys
    import textwrap

    moving_hole_animation(scene, tmp_path, (48, 36), samples=2)
    scene.gravlensx.map_dir = "//gravlensx_map"
    scene.render.filepath = "//out/frame_"
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.frame_set(1)
    farm = tmp_path / "farm"
    farm.mkdir()
    blend = farm / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    shutil.rmtree(farm / "gravlensx_map", ignore_errors=True)
    script = textwrap.dedent(f"""
        import bpy
        bpy.ops.extensions.package_install_files(filepath={str(installed)!r}, repo="user_default",
                                                 enable_on_install=True)
        bpy.ops.wm.open_mainfile(filepath={str(blend)!r})
        bpy.ops.render.render(animation=True)
        from bl_ext.user_default.gravlensx.errors import last_error
        assert last_error() is None, last_error()
        print("FARM OK")
    """)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "profile"))
    run = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert run.returncode == 0 and "FARM OK" in run.stdout, (run.stdout[-2000:], run.stderr[-2000:])
    assert len(os.listdir(farm / "gravlensx_map")) == 8  # per frame three EXRs and their manifest
    frames = [load_pixels(farm / "out" / f"frame_{frame:04d}.exr")[..., :3] for frame in (1, 2)]
    for px in frames:
        assert px.max() > 1.0 and (px.max(-1) < 1e-6).sum() > 10  # the source's images, the shadow
    assert np.abs(frames[0] - frames[1]).mean() > 0.1 * frames[0].mean()


@needs_custom_camera
def test_a_disk_dims_what_lies_behind_it_and_adds_its_emission(scene, tmp_path):
    """Through a disk the camera ray's throughput is the transmittance and the
    compositor adds the disk's emission: each pixel is disk + (1 − alpha)·World,
    the core's own passes for the same camera."""
    import gravlensx

    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    look_along_y(scene.camera, (0, -40, 6))
    world_colour(scene, (0.5, 0.5, 0.5))
    hole = add_hole((0, 0, 0))
    hole.gravlensx.disk_enabled = True
    hole.gravlensx.disk_outer_radius = 12.0
    lensed_setup(scene, tmp_path, samples=16)
    px = render_pixels(scene, tmp_path / "disk.exr")[..., :3]
    desc, settings = addon().plan.render_plan(scene)
    core = gravlensx.render(desc, passes=["disk", "alpha", "status"], **settings)
    expected = core["disk"] + (1 - core["alpha"]) * 0.5 * (core["status"] == 0)
    # Compare where the core's pixel and its neighbours agree (Cycles averages
    # over the pixel, the core samples its centre).
    smooth = np.ones(expected.shape[:2], bool)
    for axis in (0, 1):
        for shift in (-1, 1):
            smooth &= (np.abs(np.roll(expected, shift, axis=axis) - expected) < 0.02 + 0.1 * expected).all(-1)
    alpha = core["alpha"][..., 0]
    on_disk = smooth & (alpha > 0.05)
    assert on_disk.sum() > 100, on_disk.sum()
    partial = on_disk & (alpha < 0.95) & (core["status"][..., 0] == 0)
    assert partial.sum() > 10, partial.sum()  # the World seen through the disk, dimmed
    for where in (on_disk, partial):
        diff = np.abs(px - expected)[where]
        print(f"disk pixels: median |Lensed Scene − core| {np.median(diff):.4f}, 95% {np.quantile(diff, 0.95):.4f}")
        assert np.median(diff) < 0.01 and np.quantile(diff, 0.95) < 0.05


@needs_custom_camera
def test_a_finer_map_gives_the_same_ring(scene, tmp_path):
    """Map Detail 2: four map samples per pixel, the ring where the orbit
    equation puts it (tests/blender/test_lensed_geometry.py checks Map Detail 1)."""
    scene.gravlensx.map_scale = 2
    radius, expected = ring_scene(scene, tmp_path)
    assert abs(radius - expected) < 1.0, (radius, expected)
    params = scene.camera.data.cycles_custom
    assert params["width"] == 2 * 96 and params["height"] == 2 * 72


@needs_custom_camera
def test_render_lensed_image_prepares_and_renders_the_lensed_scene(scene, tmp_path):
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    lensed_setup(scene, tmp_path, samples=1)
    assert bpy.ops.gravlensx.render_lensed() == {"FINISHED"}
    params = scene.camera.data.cycles_custom
    assert os.path.isfile(params["ray_map"]) and os.path.isfile(params["position_map"])
    assert params["width"] == 64 and params["height"] == 48
    assert tuple(bpy.data.images["GravLensX Disk Emission"].size) == (64, 48)
    before = params["ray_map"]
    add_hole((6, 0, 0)).gravlensx.mass = 0.5  # what lenses changed: a new map
    assert bpy.ops.gravlensx.render_lensed() == {"FINISHED"}
    assert params["ray_map"] != before and os.path.isfile(before)
