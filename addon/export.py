"""bpy → the core's scene dict: black holes from objects, the camera exactly as
Blender projects it, the sky from the settings or the World. Pure reading of
bpy data: call it on the main thread, then trace anywhere."""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from typing import Any

import bpy
import numpy as np
from mathutils import Matrix, Vector

# Images this add-on writes: never read back as a sky (no feedback loops).
OWN_IMAGE_PREFIX = "GravLensX "


class ExportError(ValueError):
    """A scene that cannot be traced: `field` names the setting at fault,
    `message` says how (as gravlensx.SceneError); str() is "field: message"."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def image_path(image: bpy.types.Image, what: str) -> str:
    """A file the core can read for `image`: its own file when that holds what
    Blender shows, else an EXR of its pixels (a generated, painted, packed or
    edited image). The EXR's name carries a digest of the pixels, so an edit
    is a new file (and a new frame key: the frame is traced again)."""
    if image.source == "FILE" and not image.packed_file and not image.is_dirty:
        path = bpy.path.abspath(image.filepath, library=image.library)
        if os.path.isfile(path):
            return path
        raise ExportError(what, f"image file '{path}' not found")
    pixels = linear_pixels(image, what)
    digest = hashlib.sha1(pixels.tobytes()).hexdigest()[:16]
    path = os.path.join(tempfile.gettempdir(), f"gravlensx_{bpy.path.clean_name(image.name)}_{digest}.exr")
    if not os.path.isfile(path):
        import gravlensx

        gravlensx.save_image(path, pixels)
    return path


def linear_pixels(image: bpy.types.Image, what: str) -> np.ndarray:
    """The image as Blender shows it, (H, W, 3) linear float32, row 0 at the
    top. Byte images in sRGB hold encoded values; float images and data
    (Non-Color) images hold linear ones."""
    w, h = image.size
    if w == 0 or h == 0 or image.channels == 0:
        raise ExportError(what, f"image '{image.name}' has no pixels (is its file missing?)")
    flat = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    px = flat.reshape(h, w, image.channels)[::-1]
    rgb = px[..., :3] if image.channels >= 3 else np.repeat(px[..., :1], 3, axis=-1)
    if not image.is_float and image.colorspace_settings.name == "sRGB":
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.ascontiguousarray(rgb, dtype=np.float32)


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


def black_holes(scene: bpy.types.Scene, depsgraph=None) -> list[dict[str, Any]]:
    units = scene.gravlensx.units_per_mass
    holes = []
    for original in scene.objects:
        if not original.gravlensx.is_black_hole or original.hide_render:
            continue
        obj = evaluated(original, depsgraph)
        p = obj.gravlensx
        mw = obj.matrix_world
        axis = (mw.to_3x3().normalized() @ Vector((0.0, 0.0, 1.0))).normalized()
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
        raise ExportError("camera", "the scene has no camera")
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
    from . import lensed

    kind = lensed.user_camera_type(data)
    if kind == "PANO":
        if getattr(data, "panorama_type", "") != "EQUIRECTANGULAR":
            raise ExportError("camera", "of the panoramic cameras only Equirectangular is supported")
        # Blender's panoramic cameras look along local −Z too; ours maps the
        # image centre to local +X, so turn local +X onto −Z (and +Z onto +Y).
        to_blender = [[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]]
        spec["rotation"] = [list(r) for r in (rot @ Matrix(to_blender))]
        spec["type"] = "equirectangular"
        return spec
    if kind != "PERSP":
        raise ExportError("camera", f"{kind.lower()} cameras are not supported (use perspective or equirectangular)")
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
    return spec


def sky(scene: bpy.types.Scene, camera_position: list[float]) -> dict[str, Any]:
    """The sky sphere, centred on the camera so that it behaves like Blender's
    infinitely distant World background."""
    s = scene.gravlensx
    spec: dict[str, Any] = {"radius": s.sky_radius, "center": camera_position}
    image = s.sky_image or world_environment_image(scene)
    if image is not None:
        spec["texture"] = image_path(image, "sky image")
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


def fields_dir(scene: bpy.types.Scene) -> str:
    """The fields folder as an absolute path ('//' is the .blend's folder)."""
    import os

    d = scene.gravlensx.fields_dir or "//gravlensx_fields"
    if d.startswith("//") and not bpy.data.filepath:
        raise ExportError("fields folder", "save the .blend first, so the fields can be stored beside it")
    return os.path.normpath(bpy.path.abspath(d))


def fields_path(scene: bpy.types.Scene, desc: dict[str, Any]) -> str:
    """Where the fields for this frame's spacetime live: <folder>/<hash>.glxfields."""
    import os

    from gravlensx import neural

    key = neural.spacetime_hash(desc, neural_preset(scene))
    return os.path.join(fields_dir(scene), key[:24] + neural.FILE_SUFFIX)


def _core_name(value: str, known: tuple[str, ...], field: str) -> str:
    """An enum property's value as the core spells it (one of ``known``), or ExportError naming ``field``."""
    name = value.lower()
    if name not in known:
        raise ExportError(field, f"{name!r} is none of the presets {', '.join(known)}")
    return name


def neural_trust(scene: bpy.types.Scene) -> str:
    """The core's name of the scene's Trust setting (one of gravlensx.neural.TRUST_PRESETS)."""
    from gravlensx import neural

    return _core_name(scene.gravlensx.neural_trust, neural.TRUST_PRESETS, "trust")


def neural_preset(scene: bpy.types.Scene) -> str:
    """The core's name of the scene's Fields Preset (one of gravlensx.neural.PRESETS)."""
    from gravlensx import neural

    return _core_name(scene.gravlensx.neural_preset, neural.PRESETS, "neural preset")


def _fields_folder_has_files(scene: bpy.types.Scene) -> bool:
    """Anything in the fields folder (cheap: AUTO imports torch only then)."""
    import os

    try:
        d = fields_dir(scene)
    except ExportError:
        return False
    return os.path.isdir(d) and bool(os.listdir(d))


def _has_fields_files(scene: bpy.types.Scene, neural) -> bool:
    import os

    d = fields_dir(scene)
    return any(n.endswith(neural.FILE_SUFFIX) for n in os.listdir(d))


def render_plan(
    scene: bpy.types.Scene, depsgraph=None, environment: bool = False, environment_height: int | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(core scene, render keyword arguments) for this frame. NEURAL needs
    fields trained for this frame's spacetime; AUTO uses them when they exist
    and a GPU is there (on a CPU the adaptive tracer is faster), else adaptive."""
    import os

    s = scene.gravlensx
    wants_neural = s.method == "NEURAL" or (s.method == "AUTO" and _fields_folder_has_files(scene))
    if wants_neural:
        from . import neural_setup

        # Say what is missing before anything loads libtorch; AUTO then traces classically.
        lack = neural_setup.missing_message()
        if lack and s.method == "NEURAL":
            raise ExportError("method", lack)
        wants_neural = lack is None
    if wants_neural:
        try:
            from gravlensx import neural
        except ImportError as e:
            if s.method == "NEURAL":
                raise ExportError("method", f"neural fields cannot be loaded ({e})") from None
            # AUTO without the neural package: classical below.
        else:
            if s.method == "NEURAL" or (_has_fields_files(scene, neural) and neural.cuda_available()):
                desc = scene_to_dict(
                    scene, depsgraph, environment=environment, environment_height=environment_height, sky_at_origin=True
                )
                path = fields_path(scene, desc)
                if os.path.exists(path):
                    return desc, {
                        "method": "neural",
                        "fields": path,
                        "tolerance": s.tolerance,
                        "trust": neural_trust(scene),
                    }
                if s.method == "NEURAL":
                    raise ExportError(
                        "method",
                        "no trained fields for this frame's spacetime "
                        f"({os.path.basename(path)} in {os.path.dirname(path)}): press Train Fields",
                    )
    desc = scene_to_dict(scene, depsgraph, environment=environment, environment_height=environment_height)
    return desc, classical_settings(scene)


def classical_settings(scene: bpy.types.Scene) -> dict[str, Any]:
    """Render arguments of the scene's method when no fields are used."""
    s = scene.gravlensx
    from gravlensx import _core

    # The classical methods are the core's (METHODS); Auto and Neural fall back to adaptive.
    method = s.method.lower() if s.method.lower() in _core.METHODS else "adaptive"
    settings: dict[str, Any] = {"method": method}
    if method == "adaptive":
        settings["tolerance"] = s.tolerance
    return settings
