"""What the Blender tests share: camera placement, rendering a still to
pixels, finding the shadow, Blender's own projection of a point."""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from bpy_extras.object_utils import world_to_camera_view


def look_along_y(cam, position):
    cam.location = position
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)  # local −Z → world +Y, local +Y → world +Z


def load_pixels(path: Path) -> np.ndarray:
    """An RGBA image file as (H, W, 4) floats, row 0 at the top, read by Blender."""
    img = bpy.data.images.load(str(path), check_existing=False)
    w, h = img.size
    px = np.array(img.pixels[:], dtype=np.float32).reshape(h, w, 4)[::-1]
    bpy.data.images.remove(img)
    return px


def render_pixels(scene, path: Path) -> np.ndarray:
    """Render a still and return (H, W, 4) linear floats, row 0 at the top."""
    scene.render.filepath = str(path)
    scene.render.image_settings.file_format = "OPEN_EXR"
    bpy.ops.render.render(write_still=True)
    return load_pixels(path)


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


def compositor(scene):
    """The tree the scene composites through (5.x: a node group; before: its own tree)."""
    if hasattr(scene, "compositing_node_group"):
        return scene.compositing_node_group
    return scene.node_tree if scene.use_nodes else None


def uv_world(scene, tmp_path: Path) -> None:
    """A World whose equirectangular texture encodes its (u, v) in red and
    green, so each rendered pixel tells which sky direction it saw."""
    from bl_ext.user_default.gravlensx import compat

    import gravlensx

    u = (np.arange(256) + 0.5) / 256
    v = (np.arange(128) + 0.5) / 128
    tex = np.zeros((128, 256, 3), np.float32)
    tex[..., 0], tex[..., 1] = u[None, :], v[:, None]
    gravlensx.save_image(tmp_path / "sky.exr", tex)
    world = bpy.data.worlds.new("World")
    scene.world = world
    compat.world_tree(world)
    env = world.node_tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(str(tmp_path / "sky.exr"))
    world.node_tree.links.new(env.outputs["Color"], world.node_tree.nodes["Background"].inputs["Color"])


def seen_directions(px: np.ndarray) -> np.ndarray:
    """The unit sky directions a uv_world render's pixels saw."""
    phi, theta = (0.5 - px[..., 0]) * 2 * np.pi, px[..., 1] * np.pi
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
