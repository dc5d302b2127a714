"""The scene's own surfaces for Lensed Scene: every object a camera ray can
meet, as the triangles the core traces its geodesics against. Meshes are
the evaluated ones (modifiers applied, instances included, the frame's
animation), in world space and in M; curves, text, metaballs and surfaces
are meshed as Blender meshes them; a volume counts by its bounding box (the
core hands Cycles the ray at the box, Cycles marches the volume straight
from there). Pure reading of bpy data: call it on the main thread (or the
render thread, from an already evaluated depsgraph), then trace anywhere.

Left out: objects hidden from camera rays or from the render, and objects
wholly beyond the far boundary (`far_radius`), which Cycles sees along the
exit rays, straight, with an error below `BEND_PIXELS` of a pixel. Not
traceable, so not seen by lensed rays inside the boundary: hair curves,
point clouds, Grease Pencil strokes and the shapes of lamps."""

from __future__ import annotations

import hashlib
import math
from typing import Any

import bpy
import numpy as np

import gravlensx

# Object types Blender turns into a triangle mesh (Object.to_mesh).
MESHED_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
TRACED_TYPES = MESHED_TYPES | {"VOLUME"}
# The largest image displacement, in pixels, that leaving an object beyond
# the far boundary to Cycles' straight rays may cause.
BEND_PIXELS = 0.1
# The 12 triangles of a box whose corners are in Blender's bound_box order.
BOX_TRIANGLES = np.array(
    [
        [0, 1, 2], [0, 2, 3], [4, 7, 6], [4, 6, 5], [0, 4, 5], [0, 5, 1],
        [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0],
    ],
    dtype=np.uint32,
)  # fmt: skip


def far_radius(desc: dict[str, Any], pixel_angle: float) -> float:
    """The far boundary of Lensed Scene, in M: a sphere around the camera
    beyond which every ray is straight to within `BEND_PIXELS` of a pixel
    (`pixel_angle` radians). A ray leaving radius R with impact parameter b
    from a hole of mass M still bends by about M·b/R² (the weak-field
    deflection left beyond R), and a camera ray passes each hole at b ≤ d,
    the hole's distance from the camera: R = √(Σ M·d / (BEND_PIXELS ·
    pixel)), and at least twice the farthest hole's distance."""
    camera = np.asarray(desc["camera"]["position"], dtype=np.float64)
    reach, moment = 100.0, 0.0
    for hole in desc["black_holes"]:
        d = float(np.linalg.norm(np.asarray(hole["position"], dtype=np.float64) - camera))
        mass = float(hole["mass"])
        reach = max(reach, 2.0 * d + 20.0 * mass)
        moment += mass * max(d, 2.0 * mass)
    return max(reach, math.sqrt(moment / (BEND_PIXELS * pixel_angle)))


def pixel_angle(camera: dict[str, Any]) -> float:
    """The angle one pixel spans at the centre of the core's camera, radians."""
    if camera.get("type") == "equirectangular":
        return 2.0 * math.pi / camera["width"]
    if "vfov_deg" in camera:
        return 2.0 * math.tan(math.radians(camera["vfov_deg"]) / 2) / camera["height"]
    return 2.0 * math.tan(math.radians(camera.get("hfov_deg", 60.0)) / 2) / camera["width"]


class SceneGeometry:
    """The frame's traceable objects: `meshes` for gravlensx.render, `names`
    by object index, and a digest of them all (a frame whose surfaces did not
    change reuses its map). `reaches_beyond`: whether anything camera rays
    can see (a surface or a lamp) extends beyond the far boundary; where
    nothing does, a ray that escaped sees only the World, whatever its exit
    point."""

    def __init__(self, meshes: list[gravlensx.Mesh], names: list[str], reaches_beyond: bool = False):
        self.meshes = meshes
        self.names = names
        self.reaches_beyond = reaches_beyond
        h = hashlib.sha1()
        for mesh in meshes:
            h.update(np.asarray(mesh.vertices).tobytes())
            h.update(np.asarray(mesh.triangles).tobytes())
        self.digest = h.hexdigest()


def scene_geometry(scene: bpy.types.Scene, depsgraph, camera: list[float], far: float) -> SceneGeometry:
    """Every object camera rays can meet within `far` M of `camera` (M), at
    the frame `depsgraph` was evaluated for."""
    if depsgraph is None:  # the render thread: the view layer's depsgraph, already evaluated
        depsgraph = scene.view_layers[0].depsgraph
    units = scene.gravlensx.units_per_mass
    centre = np.asarray(camera, dtype=np.float64) * units
    reach = far * units
    local: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # per evaluated object: its own triangles
    meshes: list[gravlensx.Mesh] = []
    names: list[str] = []
    reaches_beyond = False
    for instance in depsgraph.object_instances:
        obj = instance.object
        owner = instance.parent if instance.is_instance and instance.parent is not None else obj
        if owner.original.hide_render or not getattr(obj, "visible_camera", True):
            continue
        if obj.type == "LIGHT":
            if obj.data.type != "SUN":  # a sun is a direction, the same from every exit point
                size = float(getattr(obj.data, "shadow_soft_size", 0.0)) + float(getattr(obj.data, "size", 0.0))
                distance = np.linalg.norm(np.array(instance.matrix_world.translation) - centre)
                reaches_beyond |= bool(distance + size > reach)
            continue
        if obj.type not in TRACED_TYPES:
            continue
        if obj.name not in local:
            shape = _local_triangles(obj)
            if shape is None:
                continue
            local[obj.name] = shape
        vertices, triangles = local[obj.name]
        if not len(triangles):
            continue
        m = np.array(instance.matrix_world, dtype=np.float64)
        world = vertices @ m[:3, :3].T + m[:3, 3]
        lo, hi = world.min(axis=0), world.max(axis=0)
        reaches_beyond |= bool(np.linalg.norm(np.maximum(np.abs(lo - centre), np.abs(hi - centre))) > reach)
        if np.linalg.norm(np.clip(centre, lo, hi) - centre) > reach:
            continue  # wholly beyond the far boundary: Cycles sees it straight
        name = obj.original.name
        if instance.is_instance:
            name = f"{name} (instanced by {owner.original.name})"
        meshes.append(gravlensx.Mesh((world / units).astype(np.float32), triangles, len(meshes)))
        names.append(name)
    return SceneGeometry(meshes, names, reaches_beyond)


def _local_triangles(obj) -> tuple[np.ndarray, np.ndarray] | None:
    """An evaluated object's triangles in its own space (float64 vertices,
    uint32 triangles), or None when it has no surface."""
    if obj.type == "VOLUME":
        corners = np.array([tuple(c) for c in obj.bound_box], dtype=np.float64)
        return corners, BOX_TRIANGLES
    try:
        mesh = obj.to_mesh()
    except RuntimeError:  # an object with nothing to mesh (an empty curve, say)
        return None
    if mesh is None:
        return None
    try:
        mesh.calc_loop_triangles()
        vertices = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", vertices)
        triangles = np.empty(len(mesh.loop_triangles) * 3, np.int32)
        mesh.loop_triangles.foreach_get("vertices", triangles)
    finally:
        obj.to_mesh_clear()
    return vertices.reshape(-1, 3).astype(np.float64), triangles.reshape(-1, 3).astype(np.uint32)
