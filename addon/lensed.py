"""Output "Lensed Scene" (Blender 4.5+, Cycles): the scene itself seen
through the holes. For each frame the core traces the camera's rays against
the scene's own triangles (geometry.py) out to a far boundary, and records
per map pixel where Cycles should take each ray over: just before the
surface it met, along the tangent there, or its exit point on the far
boundary along its exit direction; with the disks' transmittance in front
and their emission. The map is written as float EXRs beside the .blend (or
the output), each file whole or not at all, with a manifest of their
digests written last, so farm workers that share the folder use a map only
when all of it is there. The camera becomes a Cycles custom camera
(lens_camera.osl) that starts every camera ray there, with the
transmittance as throughput: Cycles shades what the ray met with its own
materials, lights and shadows, and beyond the boundary everything (meshes,
volumes, visible lamps, the World) straight. The disks' emission is added
in the compositor.

Only camera rays are lensed: light reaching a surface travels straight, as
in Cycles. A volume is entered at its bounding surface and marched straight
from there. Aperture (depth of field) is not applied: each ray starts where
the map says. Camera motion blur follows the camera's transform, the map is
the frame's.
"""

from __future__ import annotations

import hashlib
import json
import os
from typing import Any

import bpy
import numpy as np

from . import compat, export
from .errors import SceneError
from .export import USER_CAMERA_KEY
from .images import DISK_IMAGE, file_digest, read_exr, result_image, save_image, write_atomically, write_pixels

TEXT_NAME = "GravLensX Lens"
SHADER_FILE = os.path.join(os.path.dirname(__file__), "lens_camera.osl")
PASSES = ("position", "direction", "status", "object", "transmittance", "disk")
# The largest extra step back, in M, of a hit's origin (see LensMap.write).
MAX_BACKOFF = 2.0
SUFFIXES = ("ray", "position", "disk")
# On a lensing camera: the digest of the shader source it was compiled from.
SHADER_DIGEST_KEY = "gravlensx_shader"
# The ray map's alpha where a cell is open sky (`open_sky_cells`), above any
# transmittance: the camera reads transmittance as min(alpha, 1).
OPEN_SKY = 3.0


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
    # Compiled again when the shader changed since (an upgraded extension):
    # a text's new source alone is not compiled.
    source = hashlib.sha1(text.as_string().encode()).hexdigest()
    if data.custom_shader != text or not data.custom_bytecode or data.get(SHADER_DIGEST_KEY) != source:
        if data.custom_shader == text:
            data.custom_shader = None
        data.custom_shader = text  # compiles it, and makes its parameters
        data[SHADER_DIGEST_KEY] = source
    if "ray_map" not in data.cycles_custom:
        raise SceneError("output", "the Lensed Scene camera shader did not compile (see the console)")


# A scene an older version of the add-on made to render what lay inside the
# lensing sphere unlensed: taken out wherever it is found.
NEAR_PREFIX = "GravLensX Near "
NEAR_KEY = "gravlensx_near_of"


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
    lensing), and take out a near scene an older version made."""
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
        data.pop(SHADER_DIGEST_KEY, None)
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

    def __init__(self, scene: bpy.types.Scene, depsgraph, desc: dict[str, Any], key: str, sky_alone: bool = False):
        """`sky_alone`: nothing camera rays can see lies beyond the far
        boundary, so an escaped ray sees only the World (see `write`)."""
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
        # Cycles starts a custom camera's ray clip_start along it too.
        self.clip_start = scene.camera.data.clip_start
        self.sky_alone = sky_alone
        self.far_radius = float(desc["sky"]["radius"]) * self.units  # around the camera, BU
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
        """The traced passes as the shader's EXRs (any thread: no bpy). A
        sample hands Cycles a ray where it escaped (from its exit point on
        the far boundary) or met a surface (from just before the hit, along
        the tangent there), with the disks' transmittance in front."""
        h, w = self.size[1], self.size[0]
        status = result["status"][..., 0]
        escaped, hit = status == 0, status == 3
        # What each sample's ray goes to: -1 the sky, an object's index, -2 nothing.
        kind = np.where(escaped, -1, np.where(hit, result["object"][..., 0], -2)).astype(np.int32)
        trans = np.where(kind >= -1, result["transmittance"][..., 0], 0.0)
        direction = (result["direction"].reshape(-1, 3) @ self.to_camera.T).reshape(h, w, 3)
        position = ((result["position"].reshape(-1, 3) * self.units - self.origin) @ self.to_camera.T).reshape(h, w, 3)
        # The camera blends the origins of a smooth cell's four samples; on a
        # curved surface that blend lies up to the cell's sagitta behind the
        # chord, so each hit origin steps back by its distance to its
        # neighbours on the same object (at most MAX_BACKOFF M): along the
        # tangent, where the ray is straight to far better than a pixel; and
        # by the camera's clip_start, which Cycles skips from the origin.
        back = np.minimum(neighbour_spread(position, kind), MAX_BACKOFF * self.units) + self.clip_start
        position -= np.where(hit, back, 0.0)[..., None] * direction
        smooth = smooth_cells(kind, trans, direction)
        ray = np.zeros((h, w, 4), np.float32)
        ray[..., :3] = direction
        ray[..., 3] = trans
        if self.sky_alone:
            # Nothing to see beyond the boundary: where a cell's four rays
            # escaped unobscured, the camera needs only their direction (it
            # starts them on the boundary), and reads no position.
            ray[..., 3] = np.where(open_sky_cells(kind, trans, smooth), OPEN_SKY, trans)
        pos = np.zeros((h, w, 4), np.float32)
        pos[..., :3] = np.where((kind >= -1)[..., None], position, 0.0)
        pos[..., 3] = smooth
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
        params["far_radius"] = self.far_radius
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


CORNERS = (
    (slice(0, -1), slice(0, -1)),
    (slice(0, -1), slice(1, None)),
    (slice(1, None), slice(0, -1)),
    (slice(1, None), slice(1, None)),
)


def smooth_cells(kind: np.ndarray, trans: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """1 at (y, x) where the cell between samples (y, x) and (y + 1, x + 1)
    may be blended: all four rays go to the same thing (the sky, or one
    object: no silhouette or disk edge), through the same transmittance,
    with directions within ~25° (no fold of the map); or none goes anywhere
    (inside a shadow)."""
    h, w = kind.shape
    out = np.zeros((h, w), np.float32)
    if h < 2 or w < 2:
        return out
    k0, t0, d0 = kind[CORNERS[0]], trans[CORNERS[0]], direction[CORNERS[0]]
    ok = np.ones(k0.shape, bool)
    for c in CORNERS[1:]:
        ok &= (kind[c] == k0) & (np.abs(trans[c] - t0) <= 1e-3) & ((k0 < -1) | ((direction[c] * d0).sum(-1) >= 0.9))
    out[:-1, :-1] = ok
    return out


def open_sky_cells(kind: np.ndarray, trans: np.ndarray, smooth: np.ndarray) -> np.ndarray:
    """Where a smooth cell's four rays all escaped with nothing in front
    (transmittance 1): what the camera sees there depends on their
    directions only, once nothing lies beyond the far boundary."""
    h, w = kind.shape
    sky = (kind == -1) & (trans >= 1.0)
    out = smooth > 0.5
    if h >= 2 and w >= 2:
        out[:-1, :-1] &= np.logical_and.reduce([sky[c] for c in CORNERS])
    return out


def neighbour_spread(position: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """Per sample, the largest distance from its point to a neighbour's
    (the eight around it) whose ray goes to the same object; 0 alone."""
    h, w = kind.shape
    spread = np.zeros((h, w))
    padded_p = np.pad(position, ((1, 1), (1, 1), (0, 0)), mode="edge")
    padded_k = np.pad(kind, 1, mode="constant", constant_values=-3)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy == dx == 0:
                continue
            p = padded_p[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            same = padded_k[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] == kind
            spread = np.maximum(spread, np.where(same, np.linalg.norm(p - position, axis=-1), 0.0))
    return spread


def blank(scene: bpy.types.Scene) -> None:
    """A frame that could not be traced renders no lensed rays (black), never a stale map."""
    if scene.camera is not None and USER_CAMERA_KEY in scene.camera.data:
        params = scene.camera.data.cycles_custom
        if "ray_map" in params:
            params["ray_map"] = ""
            params["position_map"] = ""
