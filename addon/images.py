"""Blender images and EXR files, both ways. The core's passes become float
images (its row 0 is the top, Blender's the bottom); Blender images become
files the core can read; the passes are written as EXRs with the
OpenImageIO that Blender bundles. Channel names of the multilayer file
follow Blender's convention ``<layer>.<pass>.<channel>``, so Blender (Image ▸
Open, the compositor's Image node), Nuke and OpenImageIO tools show one layer
"GravLensX" with a pass per lensed output."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import tempfile
import uuid
from collections.abc import Callable
from types import ModuleType

import bpy
import numpy as np

import gravlensx

from . import compat
from .errors import SceneError

# Images this add-on writes: never read back as a sky (no feedback loops).
OWN_IMAGE_PREFIX = "GravLensX "
BACKGROUND_IMAGE = OWN_IMAGE_PREFIX + "Background"
ENVIRONMENT_IMAGE = OWN_IMAGE_PREFIX + "Environment"
DISK_IMAGE = OWN_IMAGE_PREFIX + "Disk Emission"
# Passes kept as Blender images for compositors (colour space per pass).
PASS_IMAGES = {
    "sky": ("Sky", "Linear Rec.709"),
    "disk": ("Disk", "Linear Rec.709"),
    "alpha": ("Alpha", "Non-Color"),
    "direction": ("Direction", "Non-Color"),
}

# Blender puts its bundled site-packages on sys.path; the bpy module from the
# package registry ships the same folder without doing so: look there too
# (appended, so whatever the user installed comes first).
if importlib.util.find_spec("OpenImageIO") is None:
    compat.bundled_site_packages("OpenImageIO")
try:
    import OpenImageIO as _oiio
except ImportError:  # bpy 4.2 bundles none
    _oiio = None

LAYER = "GravLensX"
# pass key → (name in the file, channel ids in the order the core gives them)
EXR_PASSES = {
    "combined": ("Combined", "RGBA"),
    "sky": ("Sky", "RGBA"),
    "disk": ("Disk", "RGBA"),
    # Blender reads a one-channel pass only as X (or Z); "Alpha" is taken by
    # the Combined pass's own socket in the compositor's Image node.
    "alpha": ("Mask", "X"),
    "direction": ("Direction", "XYZ"),
}


def write_atomically(path: str, write: Callable[[str], object]) -> None:
    """Write a file as a whole or not at all: `write(temporary)` fills a name
    of this process's own in the same folder, which is then renamed onto
    `path`. Workers of a farm that write the same file at once never mix
    their bytes, and one killed mid-write leaves no file under `path`."""
    folder, name = os.path.split(path)
    stem, ext = os.path.splitext(name)
    temporary = os.path.join(folder, f".{stem}.{os.getpid()}-{uuid.uuid4().hex[:8]}.part{ext}")
    try:
        write(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.remove(temporary)


def save_image(path: str, pixels: np.ndarray) -> None:
    """gravlensx.save_image, written atomically (write_atomically)."""
    write_atomically(path, lambda temporary: gravlensx.save_image(temporary, pixels))


def file_digest(path: str) -> str:
    """SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def result_image(name: str, width: int, height: int, colorspace: str = "Linear Rec.709") -> bpy.types.Image:
    """A float RGBA image of this size and colour space. The colour space is
    set before pixels are written: changing it regenerates a generated image."""
    img = bpy.data.images.get(name)
    if img is not None and (tuple(img.size) != (width, height) or img.colorspace_settings.name != colorspace):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
        img.colorspace_settings.name = colorspace
    return img


def as_rgba(pixels: np.ndarray) -> np.ndarray:
    """(H, W, 1|3|4) → (H, W, 4), opaque where there was no alpha."""
    h, w, c = pixels.shape
    if c == 4:
        return pixels
    out = np.ones((h, w, 4), dtype=np.float32)
    out[..., :3] = pixels if c == 3 else pixels[..., :1]
    return out


def write_pixels(img: bpy.types.Image, pixels: np.ndarray) -> None:
    """Write (H, W, 1|3|4) pixels into an RGBA image through one temporary
    RGBA copy: our row 0 is the top, Blender's the bottom."""
    # as_rgba of the flipped view: its one copy when C < 4, ascontiguousarray's when C = 4.
    flipped = np.ascontiguousarray(as_rgba(pixels[::-1]), dtype=np.float32)
    img.pixels.foreach_set(flipped.ravel())
    img.update()


def linear_pixels(image: bpy.types.Image, what: str) -> np.ndarray:
    """The image as Blender shows it, (H, W, 3) linear float32, row 0 at the
    top. Byte images in sRGB hold encoded values; float images and data
    (Non-Color) images hold linear ones."""
    w, h = image.size
    if w == 0 or h == 0 or image.channels == 0:
        raise SceneError(what, f"image '{image.name}' has no pixels (is its file missing?)")
    flat = np.empty(w * h * image.channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    px = flat.reshape(h, w, image.channels)[::-1]
    rgb = px[..., :3] if image.channels >= 3 else np.repeat(px[..., :1], 3, axis=-1)
    if not image.is_float and image.colorspace_settings.name == "sRGB":
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def image_path(image: bpy.types.Image, what: str) -> str:
    """A file the core can read for `image`: its own file when that holds what
    Blender shows, else an EXR of its pixels (a generated, painted, packed or
    edited image). The EXR's name carries a digest of the pixels, so an edit
    is a new file (and a new frame key: the frame is traced again)."""
    if image.source == "FILE" and not image.packed_file and not image.is_dirty:
        path = bpy.path.abspath(image.filepath, library=image.library)
        if os.path.isfile(path):
            return path
        raise SceneError(what, f"image file '{path}' not found")
    pixels = linear_pixels(image, what)
    digest = hashlib.sha1(pixels.tobytes()).hexdigest()[:16]
    path = os.path.join(tempfile.gettempdir(), f"gravlensx_{bpy.path.clean_name(image.name)}_{digest}.exr")
    if not os.path.isfile(path):
        save_image(path, pixels)
    return path


def openimageio() -> ModuleType | None:
    """Blender's OpenImageIO module, or None where this Blender bundles none."""
    return _oiio


def _required() -> ModuleType:
    oiio = openimageio()
    if oiio is None:
        raise RuntimeError("OpenImageIO is not available in this Python")
    return oiio


def channels(key: str, pixels: np.ndarray) -> tuple[list[str], np.ndarray]:
    """One pass's channel names and its (H, W, n) float32 data; a pass with
    fewer channels than its ids (RGB sky) is padded with an opaque alpha."""
    name, ids = EXR_PASSES[key]
    data = np.asarray(pixels, dtype=np.float32)
    if data.shape[2] < len(ids):
        pad = np.ones(data.shape[:2] + (len(ids) - data.shape[2],), np.float32)
        data = np.concatenate([data, pad], axis=2)
    return [f"{LAYER}.{name}.{c}" for c in ids], data[..., : len(ids)]


#: Rows of a multilayer EXR written at a time.
EXR_BAND_ROWS = 256


def write_multilayer(path: str, passes: dict[str, np.ndarray]) -> None:
    """Write these passes ((H, W, C) float32, row 0 at the top) into one
    full-float, ZIP-compressed multilayer EXR. Raises OSError with
    OpenImageIO's message when the file cannot be written, RuntimeError when
    no OpenImageIO is available."""
    oiio = _required()
    write_atomically(path, lambda temporary: _write_multilayer(oiio, temporary, passes))


def _write_multilayer(oiio: ModuleType, path: str, passes: dict[str, np.ndarray]) -> None:
    keys = [key for key in EXR_PASSES if key in passes]
    names = [name for key in keys for name in channels(key, passes[key][:1])[0]]
    height, width = passes[keys[0]].shape[:2]
    spec = oiio.ImageSpec(width, height, len(names), "float")
    spec.channelnames = tuple(names)
    spec.attribute("compression", "zip")
    spec.attribute("Software", "GravLensX")
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, spec):
        raise OSError(f"cannot write {path}: {oiio.geterror() if out is None else out.geterror()}")
    try:
        # In bands of rows: the interleaved copy OpenImageIO takes stays small at any size.
        for y in range(0, height, EXR_BAND_ROWS):
            rows = slice(y, y + EXR_BAND_ROWS)
            band = np.ascontiguousarray(np.concatenate([channels(k, passes[k][rows])[1] for k in keys], axis=2))
            if not out.write_scanlines(y, y + band.shape[0], 0, band):
                raise OSError(f"cannot write {path}: {out.geterror()}")
    finally:
        out.close()


def read_multilayer(path: str) -> dict[str, np.ndarray]:
    """The passes of a file write_multilayer wrote, by pass key (for tests and scripts)."""
    oiio = _required()
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise OSError(f"cannot read {path}: {oiio.geterror()}")
    try:
        names = list(inp.spec().channelnames)
        pixels = inp.read_image("float")
    finally:
        inp.close()
    result = {}
    for key, (name, ids) in EXR_PASSES.items():
        wanted = [f"{LAYER}.{name}.{c}" for c in ids]
        if all(w in names for w in wanted):
            result[key] = pixels[..., [names.index(w) for w in wanted]]
    return result


def read_exr(path: str, what: str) -> np.ndarray:
    """(H, W, C) float32 of a single-layer EXR the add-on wrote; a SceneError
    naming `what` when it cannot be read."""
    oiio = openimageio()
    if oiio is None:
        raise SceneError(what, f"cannot read {path} (no OpenImageIO)")
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise SceneError(what, f"cannot read {path}")
    try:
        return np.asarray(inp.read_image("float"), dtype=np.float32)
    finally:
        inp.close()
