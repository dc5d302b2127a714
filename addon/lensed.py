"""Output "Lensed Scene" (Blender 4.5+, Cycles): the scene itself seen
through the holes. For each frame the core traces the lensing map of the
frame's camera (per map pixel: exit point on the lensing sphere, exit
direction, status, transmittance, disk emission); the map is written as float
EXRs beside the .blend (or the output), each file whole or not at all, with a
manifest of their digests written last, so farm workers that share the folder
use a map only when all of it is there; the camera becomes a Cycles custom
camera (lens_camera.osl) that starts every camera ray at its exit point along
its exit direction, with the transmittance as throughput. Cycles then renders
everything beyond the lensing sphere lensed (meshes, volumes, visible lamps,
the World); the disks' emission is added in the compositor.

Only camera rays are lensed: light reaching a surface travels straight, as
in Cycles. Objects inside the lensing sphere are not seen by the lensed rays
(they start on the sphere): a second scene ("GravLensX Near <scene>", the
same objects, a plain copy of the camera clipped at the sphere's radius, a
transparent film) renders them unlensed, and the compositor lays it over
the lensed render, as Output Image does with the whole scene. Aperture
(depth of field) is not applied: each ray starts at its exit point. Camera
motion blur follows the camera's transform, the map is the frame's.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

import bpy
import numpy as np
from mathutils import Vector

from . import compat, export
from .errors import SceneError
from .export import USER_CAMERA_KEY, user_camera_type
from .images import DISK_IMAGE, file_digest, read_exr, result_image, save_image, write_atomically, write_pixels

TEXT_NAME = "GravLensX Lens"
SHADER_FILE = os.path.join(os.path.dirname(__file__), "lens_camera.osl")
PASSES = ("position", "direction", "status", "alpha", "disk")
SUFFIXES = ("ray", "position", "disk")


def unsupported(scene: bpy.types.Scene) -> str | None:
    """Why this Blender or scene cannot render a Lensed Scene (the Output
    setting's message), or None."""
    if not compat.HAS_CUSTOM_CAMERA:
        have = ".".join(map(str, bpy.app.version[:2]))
        return (
            f"Lensed Scene needs Blender 4.5 or later (Cycles custom cameras); this is {have}. "
            "Use Output Image or Environment"
        )
    if scene.render.engine != "CYCLES":
        return "Lensed Scene renders with Cycles (set the render engine to Cycles)"
    return None


def sphere_radius_units(scene: bpy.types.Scene) -> float:
    """The lensing sphere's radius in Blender units (centred on the camera)."""
    s = scene.gravlensx
    return s.sky_radius * s.units_per_mass


def lens_text() -> bpy.types.Text:
    """The camera shader as a text block, kept equal to lens_camera.osl."""
    with open(SHADER_FILE, encoding="utf-8") as f:
        source = f.read()
    text = bpy.data.texts.get(TEXT_NAME) or bpy.data.texts.new(TEXT_NAME)
    if text.as_string() != source:
        text.from_string(source)
    return text


def ensure_camera(data: bpy.types.Camera) -> None:
    """Make the camera a custom camera running our shader (compiled when set)."""
    if USER_CAMERA_KEY not in data:
        shader = data.custom_shader.name if data.custom_shader is not None else ""
        data[USER_CAMERA_KEY] = "\n".join((data.type, data.custom_mode, shader))
    compat.ensure_oslquery()
    text = lens_text()
    if data.type != "CUSTOM":
        data.type = "CUSTOM"
    if data.custom_mode != "INTERNAL":
        data.custom_mode = "INTERNAL"
    if data.custom_shader != text or not data.custom_bytecode:
        data.custom_shader = text  # compiles it, and makes its parameters
    if "ray_map" not in data.cycles_custom:
        raise SceneError("output", "the Lensed Scene camera shader did not compile (see the console)")


NEAR_PREFIX = "GravLensX Near "
NEAR_KEY = "gravlensx_near_of"  # on a near scene: the scene it renders the inside of
# Camera settings the near camera copies from the user's camera.
CAMERA_SETTINGS = (
    "lens",
    "lens_unit",
    "sensor_width",
    "sensor_height",
    "sensor_fit",
    "shift_x",
    "shift_y",
    "clip_start",
    "panorama_type",
    "fisheye_fov",
    "fisheye_lens",
    "latitude_min",
    "latitude_max",
    "longitude_min",
    "longitude_max",
)


def near_scene(scene: bpy.types.Scene) -> bpy.types.Scene:
    """The scene that renders what lies inside the lensing sphere, unlensed:
    the same collections and objects, the World, the render size and
    samples, a transparent film, and a camera that follows the scene's (a
    Copy Transforms constraint, so animation needs nothing more) with the
    user's projection, clipped at the sphere's radius."""
    name = NEAR_PREFIX + scene.name
    near = bpy.data.scenes.get(name)
    if near is None or near.get(NEAR_KEY) != scene.name:
        near = bpy.data.scenes.new(name)
        near[NEAR_KEY] = scene.name
    _mirror(scene.collection, near.collection)
    near.world = scene.world
    r, nr = scene.render, near.render
    nr.engine = "CYCLES"
    for attr in ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y"):
        setattr(nr, attr, getattr(r, attr))
    nr.film_transparent = True
    for attr in ("samples", "seed", "device", "use_denoising", "pixel_filter_type", "filter_width"):
        setattr(near.cycles, attr, getattr(scene.cycles, attr))
    cam = near.camera
    if cam is None:
        cam = bpy.data.objects.new(NEAR_PREFIX + "Camera", bpy.data.cameras.new(NEAR_PREFIX + "Camera"))
        near.collection.objects.link(cam)
        near.camera = cam
        cam.constraints.new("COPY_TRANSFORMS")
    cam.constraints[0].target = scene.camera
    user = scene.camera.data
    cam.data.type = user_camera_type(user)
    for attr in CAMERA_SETTINGS:
        setattr(cam.data, attr, getattr(user, attr))
    cam.data.clip_end = max(sphere_radius_units(scene), cam.data.clip_start * 1.001)
    return near


def _mirror(source: bpy.types.Collection, target: bpy.types.Collection) -> None:
    """Link into `target` the children and objects of `source` (the near
    scene's own camera stays)."""
    for child in source.children:
        if child.name not in target.children:
            target.children.link(child)
    for child in list(target.children):
        if child.name not in source.children:
            target.children.unlink(child)
    for obj in source.objects:
        if obj.name not in target.objects:
            target.objects.link(obj)
    for obj in list(target.objects):
        if obj.name not in source.objects and not obj.name.startswith(NEAR_PREFIX):
            target.objects.unlink(obj)


# Object types that render nothing a camera ray could hit.
INVISIBLE_TYPES = {"EMPTY", "CAMERA", "LIGHT_PROBE", "SPEAKER", "ARMATURE", "LATTICE"}


def inside(scene: bpy.types.Scene, depsgraph=None) -> bool:
    """Whether anything renderable lies (partly) inside the lensing sphere:
    its world bounding box comes within the radius of the camera."""
    radius = sphere_radius_units(scene)
    centre = export.evaluated(scene.camera, depsgraph).matrix_world.translation
    for original in scene.objects:
        if original.type in INVISIBLE_TYPES or original.hide_render:
            continue
        if original.type == "LIGHT" and original.data.type == "SUN":  # at infinity, never seen
            continue
        obj = export.evaluated(original, depsgraph)
        corners = [obj.matrix_world @ Vector(c) for c in obj.bound_box]
        lo = Vector([min(c[i] for c in corners) for i in range(3)])
        hi = Vector([max(c[i] for c in corners) for i in range(3)])
        nearest = Vector([min(max(centre[i], lo[i]), hi[i]) for i in range(3)])
        if (nearest - centre).length < radius:
            return True
    return False


def remove_near_scene(scene: bpy.types.Scene) -> None:
    for near in [s for s in bpy.data.scenes if s.get(NEAR_KEY) == scene.name]:
        cam = near.camera
        bpy.data.scenes.remove(near)
        if cam is not None and cam.name.startswith(NEAR_PREFIX) and cam.users == 0:
            data = cam.data
            bpy.data.objects.remove(cam)
            if data is not None and data.users == 0:
                bpy.data.cameras.remove(data)


def restore(scene: bpy.types.Scene) -> None:
    """Put back every camera this mode changed (but those of scenes still
    lensing), and take the scene's near scene out."""
    remove_near_scene(scene)
    in_use = {
        s.camera.data.name
        for s in bpy.data.scenes
        if s != scene
        and s.camera is not None
        and s.camera.type == "CAMERA"
        and getattr(s, "gravlensx", None) is not None
        and s.gravlensx.enabled
        and s.gravlensx.output == "SCENE"
    }
    for data in bpy.data.cameras:
        if USER_CAMERA_KEY not in data or data.name in in_use:
            continue
        kind, mode, shader = str(data[USER_CAMERA_KEY]).split("\n")
        del data[USER_CAMERA_KEY]
        data.type = kind
        data.custom_mode = mode
        data.custom_shader = bpy.data.texts.get(shader) if shader else None


def map_dir(scene: bpy.types.Scene) -> str:
    """Where the maps go: the Map Folder ('//' beside the .blend), or beside
    the render output while the .blend is unsaved."""
    d = scene.gravlensx.map_dir or "//gravlensx_map"
    if d.startswith("//") and not bpy.data.filepath:
        out = bpy.path.abspath(scene.render.filepath) or os.getcwd()
        return os.path.join(os.path.dirname(out) or os.getcwd(), d[2:])
    return os.path.normpath(bpy.path.abspath(d))


class LensMap:
    """The files and camera transform of one frame's lensing map."""

    def __init__(self, scene: bpy.types.Scene, depsgraph, desc: dict[str, Any], key: str):
        scale = scene.gravlensx.map_scale
        cam = desc["camera"]
        cam["width"], cam["height"] = cam["width"] * scale, cam["height"] * scale
        desc["sky"].pop("texture", None)  # the World is Cycles' own: no sky colour needed
        obj = export.evaluated(scene.camera, depsgraph)
        mw = obj.matrix_world
        # World → the custom camera's space (+Z forward, +Y up: Blender's local −Z, +Y).
        rot = np.array(mw.to_3x3().normalized(), dtype=np.float64)
        self.to_camera = rot.T * np.array([[1.0], [1.0], [-1.0]])
        self.origin = np.array(mw.translation, dtype=np.float64)
        self.units = scene.gravlensx.units_per_mass
        self.size = (cam["width"], cam["height"])
        self.frame_size = export.resolution(scene)
        digest = hashlib.sha1(key.encode()).hexdigest()[:16]
        stem = os.path.join(map_dir(scene), f"{bpy.path.clean_name(scene.name)}_{digest}")
        self.paths = {name: f"{stem}_{name}.exr" for name in SUFFIXES}
        # Written after the EXRs: their digests and the map's size.
        self.manifest = f"{stem}.json"
        self.disk: np.ndarray | None = None  # (H, W, 4) once traced here

    def on_disk(self) -> bool:
        """Whether this frame's whole map is on disk: its manifest is there
        and every file has the digest it names. Anything else (a worker killed
        between two files, a damaged copy) is traced again, with a warning
        when a manifest was found that its files do not match."""
        if not os.path.isfile(self.manifest):
            return False
        try:
            with open(self.manifest, encoding="utf-8") as f:
                manifest = json.load(f)
            whole = manifest["size"] == list(self.size) and all(
                verified_digest(self.paths[name]) == manifest["files"][name] for name in SUFFIXES
            )
        except (OSError, ValueError, KeyError, TypeError):
            whole = False
        if not whole:
            print(f"GravLensX: the lensing map {self.manifest} does not match its files; tracing it again")
        return whole

    def write(self, result) -> None:
        """The traced passes as the shader's EXRs (any thread: no bpy)."""
        h, w = self.size[1], self.size[0]
        status = result["status"][..., 0]
        escaped = status == 0
        trans = np.where(escaped, 1.0 - result["alpha"][..., 0], 0.0)
        direction = result["direction"].reshape(-1, 3) @ self.to_camera.T
        position = (result["position"].reshape(-1, 3) * self.units - self.origin) @ self.to_camera.T
        ray = np.zeros((h, w, 4), np.float32)
        ray[..., :3] = direction.reshape(h, w, 3)
        ray[..., 3] = trans
        pos = np.zeros((h, w, 4), np.float32)
        pos[..., :3] = np.where(escaped[..., None], position.reshape(h, w, 3), 0.0)
        pos[..., 3] = smooth_cells(escaped, trans, ray[..., :3])
        # Disk emission at the frame's resolution (the mean of each map block),
        # alpha 0: the compositor adds it over the render.
        fw, fh = self.frame_size
        k = w // fw
        disk = result["disk"].reshape(fh, k, fw, k, 3).mean(axis=(1, 3))
        emission = np.zeros((fh, fw, 4), np.float32)
        emission[..., :3] = disk
        self.disk = emission
        os.makedirs(os.path.dirname(self.paths["ray"]), exist_ok=True)
        # Each file whole or not at all, the manifest last: a farm worker
        # never reads half a map, nor one that another worker is rewriting.
        for name, pixels in (("ray", ray), ("position", pos), ("disk", emission)):
            save_image(self.paths[name], pixels)
        manifest = {"size": list(self.size), "files": {n: verified_digest(self.paths[n]) for n in SUFFIXES}}
        write_atomically(self.manifest, lambda path: _write_json(path, manifest))

    def use(self, scene: bpy.types.Scene, depsgraph=None) -> bpy.types.Image:
        """Point the camera shader at this map; returns the disk image (main
        or render thread: sets properties only). An animation frame's
        depsgraph was evaluated before its frame_change_post: Cycles reads
        the camera from there, so its copy is set too."""
        data = scene.camera.data
        ensure_camera(data)
        params = data.cycles_custom
        params["ray_map"] = self.paths["ray"]
        params["position_map"] = self.paths["position"]
        params["width"], params["height"] = self.size
        data.update_tag()
        # A generated image (as Output Image's background): the compositor of
        # an animation frame reads its pixels, where a reloaded file may not be.
        w, h = self.frame_size
        img = result_image(DISK_IMAGE, w, h)
        disk = self.disk if self.disk is not None else read_exr(self.paths["disk"], "output")
        write_pixels(img, disk)
        return img


# Digests of files already read, by (path, modification time, size): a
# frame's map is checked once per process, not at every look.
_DIGESTS: dict[tuple[str, int, int], str] = {}


def verified_digest(path: str) -> str:
    stat = os.stat(path)
    key = (path, stat.st_mtime_ns, stat.st_size)
    if key not in _DIGESTS:
        _DIGESTS[key] = file_digest(path)
    return _DIGESTS[key]


def _write_json(path: str, data: dict) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)


def smooth_cells(escaped: np.ndarray, trans: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """1 at (y, x) where the cell between samples (y, x) and (y + 1, x + 1)
    may be blended: all four escaped through the same transmittance (no
    shadow or disk edge) with directions within ~25° (no fold of the map)."""
    h, w = escaped.shape
    out = np.zeros((h, w), np.float32)
    if h < 2 or w < 2:
        return out
    corners = [
        (slice(0, -1), slice(0, -1)),
        (slice(0, -1), slice(1, None)),
        (slice(1, None), slice(0, -1)),
        (slice(1, None), slice(1, None)),
    ]
    ok = np.ones((h - 1, w - 1), bool)
    t0, d0 = trans[corners[0]], direction[corners[0]]
    for c in corners:
        ok &= escaped[c] & (np.abs(trans[c] - t0) <= 1e-3) & ((direction[c] * d0).sum(-1) >= 0.9)
    out[:-1, :-1] = ok
    return out


def blank(scene: bpy.types.Scene) -> None:
    """A frame that could not be traced renders no lensed rays (black), never a stale map."""
    if scene.camera is not None and USER_CAMERA_KEY in scene.camera.data:
        params = scene.camera.data.cycles_custom
        if "ray_map" in params:
            params["ray_map"] = ""
            params["position_map"] = ""
