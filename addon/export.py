"""bpy → the core's scene dict: black holes from objects, the camera exactly as
Blender projects it, the sky from the settings or the World. Pure reading of
bpy data: call it on the main thread, then trace anywhere."""

from __future__ import annotations

import math
from typing import Any

import bpy
from mathutils import Matrix, Vector

from .errors import SceneError
from .images import OWN_IMAGE_PREFIX, image_path

# On camera data while Output Lensed Scene is on: what the user had (type,
# custom mode, custom shader name), put back when the mode is switched off.
USER_CAMERA_KEY = "gravlensx_user_lens"


def world_environment_image(scene: bpy.types.Scene) -> bpy.types.Image | None:
    world = scene.world
    if world is None or world.node_tree is None:
        return None
    for node in world.node_tree.nodes:
        if node.type == "TEX_ENVIRONMENT" and node.image and not node.image.name.startswith(OWN_IMAGE_PREFIX):
            return node.image
    return None


def evaluated(obj, depsgraph):
    """The object as evaluated for this frame (animation applied)."""
    return obj.evaluated_get(depsgraph) if depsgraph is not None else obj


def black_hole_objects(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    """The scene's rendered black holes, in the order the core numbers them."""
    return [o for o in scene.objects if o.gravlensx.is_black_hole and not o.hide_render]


def local_z(obj: bpy.types.Object) -> Vector:
    """An object's local Z axis in world coordinates: a hole's spin axis and
    its disk's normal."""
    return (obj.matrix_world.to_3x3().normalized() @ Vector((0.0, 0.0, 1.0))).normalized()


def black_holes(scene: bpy.types.Scene, depsgraph=None) -> list[dict[str, Any]]:
    units = scene.gravlensx.units_per_mass
    holes = []
    for original in black_hole_objects(scene):
        obj = evaluated(original, depsgraph)
        p = obj.gravlensx
        mw = obj.matrix_world
        axis = local_z(obj)
        hole: dict[str, Any] = {
            "name": original.name,
            "position": list(mw.translation / units),
            "mass": p.mass,
            "spin": list(axis * (p.spin * p.mass)),
        }
        if p.capture_radius > 0:
            hole["capture_radius"] = p.capture_radius
        if p.disk_enabled:
            disk: dict[str, Any] = {
                "outer_radius": p.disk_outer_radius,
                "brightness": p.disk_brightness,
                "relativistic": p.disk_relativistic,
                "normal": list(axis),
            }
            if p.disk_inner_radius > 0:
                disk["inner_radius"] = p.disk_inner_radius
            if p.disk_texture is not None:
                disk["texture"] = image_path(p.disk_texture, f"{obj.name}: disk texture")
            hole["disk"] = disk
        holes.append(hole)
    return holes


def resolution(scene: bpy.types.Scene) -> tuple[int, int]:
    r = scene.render
    return (
        max(1, round(r.resolution_x * r.resolution_percentage / 100)),
        max(1, round(r.resolution_y * r.resolution_percentage / 100)),
    )


def camera(scene: bpy.types.Scene, depsgraph=None) -> dict[str, Any]:
    """The scene camera as the core's camera: same projection as Blender's
    (focal length, sensor size and fit, shift, resolution and percentage,
    pixel aspect), looking along local −Z with +Y up."""
    if scene.camera is None or scene.camera.type != "CAMERA":
        raise SceneError("camera", "the scene has no camera")
    cam_obj = evaluated(scene.camera, depsgraph)
    data = cam_obj.data
    width, height = resolution(scene)
    mw = cam_obj.matrix_world
    rot = mw.to_3x3().normalized()
    spec: dict[str, Any] = {
        "position": list(mw.translation / scene.gravlensx.units_per_mass),
        "rotation": [list(row) for row in rot],
        "width": width,
        "height": height,
    }
    kind = user_camera_type(data)
    if kind == "PANO":
        if getattr(data, "panorama_type", "") != "EQUIRECTANGULAR":
            raise SceneError("camera", "of the panoramic cameras only Equirectangular is supported")
        # Blender's panoramic cameras look along local −Z too; ours maps the
        # image centre to local +X, so turn local +X onto −Z (and +Z onto +Y).
        to_blender = [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]]
        spec["rotation"] = [list(r) for r in (rot @ Matrix(to_blender))]
        spec["type"] = "equirectangular"
        return with_motion(scene, spec)
    if kind != "PERSP":
        raise SceneError("camera", f"{kind.lower()} cameras are not supported (use perspective or equirectangular)")
    aspect = scene.render.pixel_aspect_x / scene.render.pixel_aspect_y
    shown_w, shown_h = width * aspect, height
    fit = data.sensor_fit
    if fit == "AUTO":
        fit, sensor = ("HORIZONTAL" if shown_w >= shown_h else "VERTICAL"), data.sensor_width
    else:
        sensor = data.sensor_width if fit == "HORIZONTAL" else data.sensor_height
    fov = math.degrees(2 * math.atan(0.5 * sensor / data.lens))
    spec["hfov_deg" if fit == "HORIZONTAL" else "vfov_deg"] = fov
    # Blender's shift is in units of the fitted side; ours of the larger side.
    fitted = shown_w if fit == "HORIZONTAL" else shown_h
    k = fitted / max(shown_w, shown_h)
    spec["shift"] = [data.shift_x * k, data.shift_y * k]
    spec["pixel_aspect"] = aspect
    return with_motion(scene, spec)


MOTION_TYPES = {"ORBIT": "orbit", "FREE_FALL": "free_fall", "NORMAL": "normal_observer", "VELOCITY": "velocity"}


def orbited_hole(scene: bpy.types.Scene) -> bpy.types.Object:
    """The hole Camera Motion Orbit or Free Fall is about: the chosen one,
    or the scene's only hole."""
    s = scene.gravlensx
    holes = black_hole_objects(scene)
    chosen = s.motion_hole
    if chosen is None and len(holes) == 1:
        chosen = holes[0]
    if chosen is None:
        verb = "fall into" if s.camera_motion == "FREE_FALL" else "orbit"
        raise SceneError("camera motion", f"choose the hole to {verb}")
    if chosen not in holes:
        raise SceneError("camera motion", f"{chosen.name} is not a rendered black hole")
    return chosen


def with_motion(scene: bpy.types.Scene, spec: dict[str, Any]) -> dict[str, Any]:
    """`spec` with the scene's Camera Motion (nothing for a camera at rest)."""
    s = scene.gravlensx
    if s.camera_motion == "REST":
        return spec
    motion: dict[str, Any] = {"type": MOTION_TYPES[s.camera_motion], "doppler": bool(s.doppler_shift)}
    if s.camera_motion in {"ORBIT", "FREE_FALL"}:
        motion["hole"] = black_hole_objects(scene).index(orbited_hole(scene))
    if s.camera_motion == "VELOCITY":
        motion["velocity"] = list(s.camera_velocity)
    spec["motion"] = motion
    return spec


def user_camera_type(data: bpy.types.Camera) -> str:
    """The projection the user chose (ours is CUSTOM only while Lensed Scene is on)."""
    if data.type == "CUSTOM" and USER_CAMERA_KEY in data:
        return str(data[USER_CAMERA_KEY]).split("\n")[0]
    return str(data.type)


def sky(scene: bpy.types.Scene, camera_position: list[float]) -> dict[str, Any]:
    """The sky sphere, centred on the camera so that it behaves like Blender's
    infinitely distant World background."""
    s = scene.gravlensx
    spec: dict[str, Any] = {"radius": s.sky_radius, "center": camera_position}
    image = s.sky_image or world_environment_image(scene)
    if image is not None:
        spec["texture"] = image_path(image, "sky image")
    if s.stars:
        spec["stars"] = {"seed": s.star_seed, "density": s.star_density, "brightness": s.star_brightness}
    return spec


def scene_to_dict(
    scene: bpy.types.Scene,
    depsgraph=None,
    environment: bool = False,
    environment_height: int | None = None,
    sky_at_origin: bool = False,
) -> dict[str, Any]:
    """The whole core scene for the frame `depsgraph` was evaluated at (the
    current frame as the scene's objects have it when None). Neural fields
    need a sky that stays put (`sky_at_origin`): it is part of their spacetime."""
    cam = camera(scene, depsgraph)
    if environment:
        # A world-aligned panorama from the camera position, for the World background.
        height = environment_height or max(128, cam["height"])
        cam = {
            "type": "equirectangular",
            "position": cam["position"],
            "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            "width": 2 * height,
            "height": height,
        }
    centre = [0.0, 0.0, 0.0] if sky_at_origin else cam["position"]
    return {"black_holes": black_holes(scene, depsgraph), "sky": sky(scene, centre), "camera": cam}
