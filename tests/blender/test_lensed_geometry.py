"""Lensed Scene meets the scene's own objects: the core bends each camera ray
to the first surface it meets, Cycles shades it there. Headless Cycles on the
CPU at default settings (no lensing radius to tune); every prediction comes
from the exact Schwarzschild orbit by quadrature (tests/analytic.py) or from
the plain perspective render, never from the core."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole, look_along_y, render_pixels, uv_world
from test_lensed_scene import emissive, focal_px, lensed_setup, needs_custom_camera, world_colour

from analytic import critical_coordinate_angle, einstein_ring_edges, schwarzschild_image_angles

pytestmark = needs_custom_camera
CAMERA = 40.0  # M in front of the hole
SOURCE = 20.0  # M behind it


def addon():
    from bl_ext.user_default import gravlensx

    return gravlensx


def polar(px: np.ndarray):
    """Per pixel: distance from the image centre and azimuth (0 along +x, to the right)."""
    h, w = px.shape[:2]
    rows, cols = np.mgrid[0:h, 0:w]
    x, y = cols - (w - 1) / 2, (h - 1) / 2 - rows
    return np.hypot(x, y), np.arctan2(y, x)


def hole_and_source(scene, tmp_path, source=(0.0, SOURCE, 0.0), size=128, samples=16, colour=(1.0, 1.0, 1.0)):
    scene.render.resolution_x = scene.render.resolution_y = size
    look_along_y(scene.camera, (0, -CAMERA, 0))
    world_colour(scene, (0.0, 0.0, 0.0))
    add_hole((0, 0, 0))
    source_obj = emissive("Source", source, 1.0, strength=20.0, colour=colour)
    # A finer sphere than the helper's: its silhouette within 0.3 % of the radius.
    source_obj.modifiers.new("Smooth", "SUBSURF").render_levels = 2
    lensed_setup(scene, tmp_path, samples=samples)
    return source_obj


def brightness(px: np.ndarray) -> np.ndarray:
    return px[..., :3].max(-1)


def test_a_sphere_behind_the_hole_is_its_einstein_ring_at_default_settings(scene, tmp_path):
    hole_and_source(scene, tmp_path)
    px = brightness(render_pixels(scene, tmp_path / "ring.exr"))
    rho, phi = polar(px)
    lit = px > 0.05 * px.max()
    assert np.histogram(phi[lit], bins=12, range=(-math.pi, math.pi))[0].min() > 0, "not a closed ring"
    # The primary ring: beyond the photon ring's thin images just outside the shadow.
    shadow = focal_px(scene) * math.tan(critical_coordinate_angle(CAMERA))
    primary = lit & (rho > shadow + 3)
    radius = (rho * px)[primary].sum() / px[primary].sum()
    inner, outer = (focal_px(scene) * math.tan(a) for a in einstein_ring_edges(CAMERA, SOURCE, 1.0))
    expected = 2 / 3 * (outer**3 - inner**3) / (outer**2 - inner**2)  # an evenly bright annulus
    print(f"Einstein ring: {radius:.2f} px, predicted {expected:.2f} px")
    assert abs(radius - expected) < 1.0, (radius, expected)
    # Nothing unlensed: the sphere seen straight would be a dot at the centre, inside the shadow.
    assert px[rho < shadow - 2].max() == 0.0
    assert addon().frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).geometry.names == ["Source"]


def test_an_off_axis_sphere_has_two_images_at_the_lens_equations_angles(scene, tmp_path):
    offset = 4.0
    hole_and_source(scene, tmp_path, source=(offset, SOURCE, 0.0))
    px = brightness(render_pixels(scene, tmp_path / "two.exr"))
    rho, phi = polar(px)
    lit = px > 0.05 * px.max()
    shadow = focal_px(scene) * math.tan(critical_coordinate_angle(CAMERA))
    primary, secondary = schwarzschild_image_angles(CAMERA, math.hypot(offset, SOURCE), math.atan2(offset, SOURCE))
    for side, theta in ((1, primary), (-1, secondary)):
        on_side = lit & (rho > shadow + 3) & (np.sign(np.cos(phi)) == side)
        assert on_side.sum() >= 3, f"no image on side {side}"
        radius = (rho * px)[on_side].sum() / px[on_side].sum()
        expected = focal_px(scene) * math.tan(theta)
        height = ((rho * np.sin(phi)) * px)[on_side].sum() / px[on_side].sum()
        print(f"image on side {side}: {radius:.2f} px, predicted {expected:.2f} px, {height:.2f} px off the line")
        assert abs(radius - expected) < 1.0, (side, radius, expected)
        assert abs(height) < 0.5  # on the line through the hole and the source
    # The primary (outside the ring, on the source's side) is the brighter one.
    right = lit & (rho > shadow + 3) & (np.cos(phi) > 0)
    left = lit & (rho > shadow + 3) & (np.cos(phi) < 0)
    assert px[right].sum() > px[left].sum()


def test_a_small_object_by_the_camera_lands_where_the_plain_render_puts_it(scene, tmp_path):
    scene.render.resolution_x, scene.render.resolution_y = 128, 96
    look_along_y(scene.camera, (0, -CAMERA, 0))
    world_colour(scene, (0.0, 0.0, 0.0))
    add_hole((0, 0, 0))
    emissive("Pebble", (0.6, -CAMERA + 3.0, 0.35), 0.08, strength=5.0, colour=(0.0, 1.0, 0.0))
    scene.cycles.samples, scene.cycles.seed, scene.cycles.use_denoising = 16, 7, False
    scene.cycles.pixel_filter_type = "BOX"
    plain = render_pixels(scene, tmp_path / "plain.exr")[..., 1]
    lensed_setup(scene, tmp_path)
    lensed = render_pixels(scene, tmp_path / "lensed.exr")[..., 1]

    def centroid(green):
        rows, cols = np.mgrid[0 : green.shape[0], 0 : green.shape[1]]
        return np.array([(rows * green).sum(), (cols * green).sum()]) / green.sum()

    shift = np.linalg.norm(centroid(lensed) - centroid(plain))
    print(f"the pebble 3 M from the camera: {shift:.3f} px from the plain render's")
    assert plain.sum() > 5 and shift < 0.5
    assert abs(lensed.sum() - plain.sum()) < 0.05 * plain.sum()


def test_the_nearer_object_along_the_bent_path_hides_the_farther(scene, tmp_path):
    """A green ball on the bent path of the ring's rays, between the hole
    and the red source: where it lies on that path it hides the source's
    ring (a straight line from the camera would miss it: it sits 4 M off
    the axis, behind the hole)."""
    import gravlensx

    hole_and_source(scene, tmp_path, colour=(1.0, 0.0, 0.0))
    ring = 0.5 * sum(einstein_ring_edges(CAMERA, SOURCE, 1.0))
    # Where the ring's ray on the +x side crosses y = 10 M: a plane there stops it.
    plane = {
        "vertices": [[-50, 10, -50], [50, 10, -50], [50, 10, 50], [-50, 10, 50]],
        "triangles": [[0, 1, 2], [0, 2, 3]],
    }
    scene_dict = {"black_holes": [{"position": [0, 0, 0], "mass": 1.0}], "sky": {"radius": 1e3}}
    out = gravlensx.trace_rays(
        scene_dict, [[0, -CAMERA, 0]], [[math.sin(ring), math.cos(ring), 0]], geometry=[dict(plane, index=0)]
    )
    assert out["status"][0] == 3
    on_path = out["position"][0]
    assert 2.0 < on_path[0] < 6.0, on_path
    emissive("Blocker", tuple(on_path), 0.6, strength=20.0, colour=(0.0, 1.0, 0.0))
    px = render_pixels(scene, tmp_path / "blocked.exr")
    rho, phi = polar(px)
    inner, outer = (focal_px(scene) * math.tan(a) for a in einstein_ring_edges(CAMERA, SOURCE, 1.0))
    band = (rho > inner - 1) & (rho < outer + 1)
    towards = band & (np.abs(phi) < 0.05)  # the ring where the blocker sits (to the right)
    away = band & (np.abs(np.abs(phi) - math.pi) < 0.05)  # the opposite side
    red, green = px[..., 0], px[..., 1]
    assert green[towards].max() > 1.0 and red[towards].max() < 0.05 * red[away].max(), (
        green[towards].max(),
        red[towards].max(),
        red[away].max(),
    )
    assert red[away].max() > 1.0 and green[away].max() < 0.05


def test_an_object_moving_behind_the_hole_makes_then_breaks_a_ring(scene, tmp_path):
    source = hole_and_source(scene, tmp_path, source=(-4.0, SOURCE, 0.0), size=64, samples=64)
    for frame, x in ((1, -4.0), (2, 0.0), (3, 4.0)):
        source.location = (x, SOURCE, 0.0)
        source.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.filepath = str(tmp_path / "frame_")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.frame_set(1)
    bpy.ops.render.render(animation=True)
    from blender_helpers import load_pixels

    frames = [load_pixels(tmp_path / f"frame_{f:04d}.exr") for f in (1, 2, 3)]
    closed = []
    for px in frames:
        b = brightness(px)
        rho, phi = polar(b)
        lit = b > 0.05 * b.max()
        closed.append(np.histogram(phi[lit], bins=12, range=(-math.pi, math.pi))[0].min() > 0)
    assert closed == [False, True, False], closed
    # The first and last frames mirror each other (the source crossed the axis):
    # the same light, its centroid mirrored.
    first, last = brightness(frames[0]), brightness(frames[2])
    assert abs(first.sum() - last.sum()) < 0.05 * first.sum()
    cols = np.arange(first.shape[1]) - (first.shape[1] - 1) / 2
    x_first, x_last = ((first * cols).sum() / first.sum(), (last * cols).sum() / last.sum())
    assert x_first < -1 and abs(x_first + x_last) < 0.5, (x_first, x_last)
    for frame, px in zip((1, 2, 3), frames, strict=True):
        scene.frame_set(frame)
        still = render_pixels(scene, tmp_path / f"still_{frame}.exr")
        assert np.abs(still[..., :3] - px[..., :3]).max() < 1e-4, frame


def test_an_object_beyond_the_far_boundary_is_seen_where_tracing_it_would_put_it(scene, tmp_path, monkeypatch):
    """The far boundary is where the bending left is under 0.1 px: an object
    wholly beyond it is left to Cycles' straight rays from the boundary, and
    its ring is where tracing all the way to it puts it."""
    gx = addon()
    scene.render.resolution_x = scene.render.resolution_y = 128
    look_along_y(scene.camera, (0, -CAMERA, 0))
    world_colour(scene, (0.0, 0.0, 0.0))
    add_hole((0, 0, 0))
    lensed_setup(scene, tmp_path, samples=16)
    frame = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get())
    far = frame.desc["sky"]["radius"]
    assert 200 < far < 400, far  # √(40 M² / (0.1 px)) at this pixel size
    emissive("Far", (0, far - CAMERA + 20.0, 0), 6.0, strength=20.0)

    def ring_radius(path):
        b = brightness(render_pixels(scene, path))
        rho, _ = polar(b)
        lit = b > 0.05 * b.max()
        return (rho * b)[lit].sum() / b[lit].sum()

    straight = ring_radius(tmp_path / "straight.exr")
    assert gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).geometry.names == []
    monkeypatch.setattr(gx.geometry, "BEND_PIXELS", 1e-4)  # the boundary 30× farther: the object traced
    assert gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).geometry.names == ["Far"]
    traced = ring_radius(tmp_path / "traced.exr")
    print(f"ring beyond the boundary: {straight:.3f} px straight from it, {traced:.3f} px traced")
    assert traced > 20 and abs(straight - traced) < 0.25, (straight, traced)


def test_open_sky_reads_only_directions_and_renders_as_its_exit_points_do(scene, tmp_path):
    """Where nothing lies beyond the far boundary, a cell whose four rays
    escaped unobscured is marked open sky: the camera starts them where their
    directions meet the boundary and reads no origins. A lamp beyond the
    boundary (seen straight from the exit points) turns that off: the same
    picture, from the exit points."""
    gx = addon()
    hole_and_source(scene, tmp_path, size=96)
    uv_world(scene, tmp_path)  # over the black World of hole_and_source
    scene.cycles.samples = 4

    def ray_alpha():
        frame = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get())
        return gx.images.read_exr(frame.map.paths["ray"], "ray")[..., 3]

    open_sky = render_pixels(scene, tmp_path / "open.exr")[..., :3]
    alpha = ray_alpha()
    marked = alpha == gx.lensed.OPEN_SKY
    assert 0.5 < marked.mean() < 0.95, marked.mean()  # not in the shadow, the ring or along their edges
    assert np.all((alpha[~marked] >= 0) & (alpha[~marked] <= 1))
    far = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).desc["sky"]["radius"]
    lamp = bpy.data.objects.new("Far lamp", bpy.data.lights.new("Far lamp", "POINT"))
    lamp.data.energy, lamp.data.shadow_soft_size = 0.0, 0.0
    lamp.location = (0, -CAMERA - far - 10.0, 0)  # behind the camera, beyond the boundary
    lamp.visible_camera = True  # (lamps are hidden from camera rays by default)
    scene.collection.objects.link(lamp)
    from_exits = render_pixels(scene, tmp_path / "exits.exr")[..., :3]
    assert not np.any(ray_alpha() == gx.lensed.OPEN_SKY)
    assert from_exits.max() > 0.5
    np.testing.assert_allclose(open_sky, from_exits, atol=2e-4)


@pytest.mark.parametrize("hidden", ["hide_render", "visible_camera"])
def test_objects_hidden_from_camera_rays_are_not_traced(scene, tmp_path, hidden):
    source = hole_and_source(scene, tmp_path)
    setattr(source, hidden, hidden == "hide_render")
    assert addon().frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).geometry.names == []


def test_instances_modifiers_and_units_are_exported_in_m(scene, tmp_path):
    """The evaluated meshes: a subdivided sphere, and two instances of a
    collection (an empty instancing it), in world space, divided by Units
    per M."""
    gx = addon()
    hole_and_source(scene, tmp_path)  # the source, with a Subdivision modifier
    scene.gravlensx.units_per_mass = 2.0
    shelf = bpy.data.collections.new("Shelf")
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0, 0, 0))
    cube = bpy.context.active_object
    for c in cube.users_collection:
        c.objects.unlink(cube)
    shelf.objects.link(cube)
    for x in (-10.0, 10.0):
        empty = bpy.data.objects.new(f"Shelf at {x}", None)
        empty.instance_type = "COLLECTION"
        empty.instance_collection = shelf
        empty.location = (x, 30.0, 4.0)
        scene.collection.objects.link(empty)
    found = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get()).geometry
    names = sorted(found.names)
    assert names == ["Cube (instanced by Shelf at -10.0)", "Cube (instanced by Shelf at 10.0)", "Source"], names
    by_name = dict(zip(found.names, found.meshes, strict=True))
    for x in (-10.0, 10.0):
        v = np.asarray(by_name[f"Cube (instanced by Shelf at {x})"].vertices)
        np.testing.assert_allclose(v.mean(axis=0), np.array([x, 30.0, 4.0]) / 2.0, atol=1e-6)
        np.testing.assert_allclose(v.max(axis=0) - v.min(axis=0), 0.5, atol=1e-6)  # 1 BU = 0.5 M
    source = by_name["Source"]
    subdivided = bpy.data.objects["Source"].evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    assert len(source.triangles) == len(subdivided.loop_triangles) > 4 * 24 * 12  # the modifier applied
    np.testing.assert_allclose(np.asarray(source.vertices).mean(axis=0), np.array([0.0, SOURCE, 0.0]) / 2.0, atol=1e-3)


def test_with_neural_fields_a_frame_with_objects_is_traced_classically(scene, tmp_path, monkeypatch, capsys):
    """Neural fields do not meet geometry: the frame's map is traced with the
    classical method, and the console says so; without objects the fields
    stay in use."""
    gx = addon()
    source = hole_and_source(scene, tmp_path)
    desc, classical = gx.plan.render_plan(scene)
    neural = {"method": "neural", "fields": str(tmp_path / "f.glxfields"), "tolerance": 1e-6, "trust": "strict"}
    monkeypatch.setattr(gx.plan, "render_plan", lambda *a, **k: (dict(desc), dict(neural)))
    monkeypatch.setattr(gx.plan, "neural_preset", lambda scene: "fast")
    frame = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get())
    assert frame.settings == classical and frame.fields_preset is None
    assert "neural fields do not meet the scene's 1 object;" in capsys.readouterr().out
    source.hide_render = True
    frame = gx.frame.Frame(scene, bpy.context.evaluated_depsgraph_get())
    assert frame.settings["method"] == "neural" and frame.geometry.meshes == []
