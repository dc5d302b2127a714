"""Draw what the 3D viewport shows with the extension on, headless: the live
lensed preview (preview.camera_from_matrices + the classical tracer, as the
preview's worker traces it) under the black-hole overlay (overlay.hole_lines:
horizon, photon orbits, disk annulus, spin axis, in the overlay's colours),
for the two-hole example seen through a view like its camera's.

Background Blender has no screen to capture, so this is the add-on's own
geometry and trace, projected with the view's matrices and rasterised here,
not a screen capture.  Run: .venv/bin/python scripts/viewport_picture.py
(writes docs/viewport_preview.png)."""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

# A fresh Blender user folder: an extension installed there earlier would
# bring its own (older) gravlensx wheel onto sys.path. Set before bpy loads.
os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="gravlensx-picture-")

import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def draw_line(img: np.ndarray, a, b, colour, width: float = 1.5) -> None:
    """Antialiased line from a to b (pixel coordinates, row 0 at the top), alpha-blended."""
    h, w = img.shape[:2]
    (x0, y0), (x1, y1) = a, b
    n = int(max(abs(x1 - x0), abs(y1 - y0)) * 2) + 1
    xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
    r = int(math.ceil(width)) + 1
    for dx in range(-r, r + 1):
        for dy in range(-r, r + 1):
            px, py = np.round(xs).astype(int) + dx, np.round(ys).astype(int) + dy
            ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
            dist = np.hypot(px - xs, py - ys)
            cover = np.clip(width / 2 + 0.5 - dist, 0, 1) * colour[3]
            for x, y, c in zip(px[ok], py[ok], cover[ok]):
                img[y, x, :3] = img[y, x, :3] * (1 - c) + np.array(colour[:3]) * c


def main() -> None:
    import addon  # the extension's source, registered directly
    from addon import overlay, preview

    addon.register()
    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "blend_examples" / "two_black_holes.blend"))
    scene = bpy.context.scene
    for obj in scene.objects:
        if obj.gravlensx.is_black_hole:
            obj.gravlensx.disk_enabled = True
    # A view a little above and to the side of the camera, as when placing holes.
    cam = scene.camera
    view = Matrix.Translation((8.0, 4.0, 14.0)) @ cam.matrix_world
    look = (Vector((0, 0, 0)) - view.translation).to_track_quat("-Z", "Y").to_matrix().to_4x4()
    view = Matrix.Translation(view.translation) @ look
    width, height = 960, 540
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    projection = cam.calc_matrix_camera(depsgraph, x=width, y=height)
    units = scene.gravlensx.units_per_mass
    # The preview's own frame for a view of this size (it traces 192 pixels across; here the full width).
    preview.PREVIEW_WIDTH = width
    region = SimpleNamespace(width=width, height=height)
    rv3d = SimpleNamespace(view_matrix=view.inverted(), window_matrix=projection, view_perspective="PERSP")
    lensed = preview.view_frame(scene, region, rv3d).compute()["combined"][..., :3]
    img = srgb(np.clip(lensed, 0, 1)).astype(np.float64)  # the overlay draws in display space
    to_clip = projection @ view.inverted()
    for obj in scene.objects:
        if not obj.gravlensx.is_black_hole:
            continue
        for kind, verts in overlay.hole_lines(obj, units).items():
            pts = []
            for v in verts:
                c = to_clip @ Vector((v.x, v.y, v.z, 1.0))
                pts.append(None if c.w <= 0 else ((c.x / c.w + 1) / 2 * width - 0.5, (1 - (c.y / c.w + 1) / 2) * height - 0.5))
            for a, b in zip(pts[0::2], pts[1::2]):
                if a is not None and b is not None:
                    draw_line(img, a, b, overlay.COLOURS[kind], width=2.0 if kind == "axis" else overlay.LINE_WIDTH)
    import gravlensx

    out = ROOT / "docs" / "viewport_preview.png"
    gravlensx.save_image(out, linear(img).astype(np.float32))  # .png is written sRGB-encoded
    print(out)


def srgb(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


if __name__ == "__main__":
    main()
