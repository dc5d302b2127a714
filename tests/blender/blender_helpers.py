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


def compositor(scene):
    """The tree the scene composites through (5.x: a node group; before: its own tree)."""
    if hasattr(scene, "compositing_node_group"):
        return scene.compositing_node_group
    return scene.node_tree if scene.use_nodes else None
