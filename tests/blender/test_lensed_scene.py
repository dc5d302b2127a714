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
from blender_helpers import add_hole, compositor, look_along_y, render_pixels, shadow_stats

from analytic import critical_coordinate_angle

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


@needs_custom_camera
def test_with_no_holes_the_lensed_scene_is_the_perspective_render(scene, tmp_path):
    look_along_y(scene.camera, (0, -30, 0))
    world_colour(scene, (0.2, 0.3, 0.5))
    emissive("A", (3, 40, 1), 2.0, colour=(1.0, 0.4, 0.1))
    emissive("B", (-6, 60, -3), 3.0, colour=(0.2, 1.0, 0.3))
    scene.cycles.samples, scene.cycles.seed, scene.cycles.use_denoising = 16, 7, False
    scene.cycles.pixel_filter_type = "BOX"
    plain = render_pixels(scene, tmp_path / "plain.exr")
    lensed_setup(scene, tmp_path)
    scene.gravlensx.sky_radius = 20.0
    lensed = render_pixels(scene, tmp_path / "lensed.exr")
    assert scene.camera.data.type == "CUSTOM"
    diff = np.abs(lensed[..., :3] - plain[..., :3])
    print("DBG", diff.mean(), plain[..., :3].mean(), np.percentile(diff, 99), diff.max(), os.listdir(tmp_path / "maps"))
    # Within Cycles' noise: the same seed, the same sensor positions.
    assert diff.mean() < 0.01 * plain[..., :3].mean(), (diff.mean(), plain[..., :3].mean())
    assert np.percentile(diff, 99) < 0.05, np.percentile(diff, 99)
    assert plain[..., 0].max() > 1.0  # the spheres are in the picture
