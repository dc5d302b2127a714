"""The lensed passes as one multilayer OpenEXR file, written with the
OpenImageIO that Blender bundles. Channel names follow Blender's multilayer
convention ``<layer>.<pass>.<channel>``, so Blender (Image ▸ Open, the
compositor's Image node), Nuke and OpenImageIO tools show one layer
"GravLensX" with a pass per lensed output."""

from __future__ import annotations

import numpy as np

LAYER = "GravLensX"
# pass key → (name in the file, channel ids in the order the core gives them)
PASSES = {
    "combined": ("Combined", "RGBA"),
    "sky": ("Sky", "RGBA"),
    "disk": ("Disk", "RGBA"),
    # Blender reads a one-channel pass only as X (or Z); "Alpha" is taken by
    # the Combined pass's own socket in the compositor's Image node.
    "alpha": ("Mask", "X"),
    "direction": ("Direction", "XYZ"),
}


def openimageio():
    """Blender's OpenImageIO module, or None. Blender puts its bundled
    site-packages on sys.path; the bpy module from the package registry ships
    the same folder without doing so, so look there too (appended: whatever
    the user installed comes first)."""
    try:
        import OpenImageIO

        return OpenImageIO
    except ImportError:
        pass
    from . import compat

    compat.bundled_site_packages("OpenImageIO")
    try:
        import OpenImageIO

        return OpenImageIO
    except ImportError:
        return None


def _required():
    oiio = openimageio()
    if oiio is None:
        raise RuntimeError("OpenImageIO is not available in this Python")
    return oiio


def channels(key: str, pixels: np.ndarray) -> tuple[list[str], np.ndarray]:
    """One pass's channel names and its (H, W, n) float32 data; a pass with
    fewer channels than its ids (RGB sky) is padded with an opaque alpha."""
    name, ids = PASSES[key]
    data = np.asarray(pixels, dtype=np.float32)
    if data.shape[2] < len(ids):
        pad = np.ones(data.shape[:2] + (len(ids) - data.shape[2],), np.float32)
        data = np.concatenate([data, pad], axis=2)
    return [f"{LAYER}.{name}.{c}" for c in ids], data[..., : len(ids)]


def write_multilayer(path: str, passes: dict[str, np.ndarray]) -> None:
    """Write these passes ((H, W, C) float32, row 0 at the top) into one
    full-float, ZIP-compressed multilayer EXR. Raises OSError with
    OpenImageIO's message when the file cannot be written, RuntimeError when
    no OpenImageIO is available."""
    oiio = _required()
    names, planes = [], []
    for key in PASSES:
        if key in passes:
            n, data = channels(key, passes[key])
            names += n
            planes.append(data)
    pixels = np.ascontiguousarray(np.concatenate(planes, axis=2))
    height, width, count = pixels.shape
    spec = oiio.ImageSpec(width, height, count, "float")
    spec.channelnames = tuple(names)
    spec.attribute("compression", "zip")
    spec.attribute("Software", "GravLensX")
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, spec):
        raise OSError(f"cannot write {path}: {oiio.geterror() if out is None else out.geterror()}")
    try:
        if not out.write_image(pixels):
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
    for key, (name, ids) in PASSES.items():
        wanted = [f"{LAYER}.{name}.{c}" for c in ids]
        if all(w in names for w in wanted):
            result[key] = pixels[..., [names.index(w) for w in wanted]]
    return result
