"""Build the example .blend files with bpy (run: python blend_examples/build_examples.py).

Build them with the oldest Blender the extension supports (bpy 4.2): newer
versions open older files, not the other way round.

The paper's two- and three-hole scenes (GravLensX, Sun et al., ICCV 2025: positions, masses, spins,
capture radius 1.6, disks 6–15 M, camera at (0, 60, 5) looking at the origin,
vertical FOV 60°, 1920×1080) and a single Kerr hole with a relativistic disk.
Each renders headless out of the box once the GravLensX extension is
installed: `blender -b two_black_holes.blend -f 1`.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
from mathutils import Vector

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def ensure_addon():
    if not hasattr(bpy.types.Object, "gravlensx"):
        import addon  # the extension's source, registered directly

        addon.register()


def new_scene(camera_position, look_at=(0, 0, 0), vfov_deg=60.0, size=(1920, 1080), percentage=50):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 16
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = percentage
    data = bpy.data.cameras.new("Camera")
    data.sensor_fit = "VERTICAL"
    data.sensor_height = 24.0
    data.lens = 0.5 * data.sensor_height / math.tan(math.radians(vfov_deg) / 2)
    data.clip_end = 10000
    cam = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = camera_position
    direction = Vector(look_at) - Vector(camera_position)
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.gravlensx.enabled = True
    return scene


def hole(location, mass, spin, capture=1.6, disk=(6.0, 15.0), relativistic=False, name="Black Hole"):
    bpy.ops.gravlensx.black_hole_add(location=location, mass=mass, spin=spin)
    obj = bpy.context.view_layer.objects.active
    obj.name = name
    p = obj.gravlensx
    p.capture_radius = capture
    if disk is not None:
        p.disk_enabled = True
        p.disk_inner_radius, p.disk_outer_radius = disk
        p.disk_relativistic = relativistic
    return obj


def build(out_dir: Path = HERE) -> list[Path]:
    ensure_addon()
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups beside the examples
    paths = []

    new_scene((0, 60, 5))
    hole((-30, 0, 0), 1.0, 1.0, name="A (m 1, a/m +1)")
    hole((30, 0, 0), 0.5, -1.0, name="B (m 0.5, a/m -1)")
    paths.append(out_dir / "two_black_holes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=str(paths[-1]), compress=True)

    new_scene((0, 60, 5))
    hole((30, 17.32, 0), 1.0, 1.0, name="A (a/m +1)")
    hole((-30, 17.32, 0), 1.0, -1.0, name="B (a/m -1)")
    hole((0, -34.64, 0), 1.0, 1.0, name="C (a/m +1)")
    paths.append(out_dir / "three_black_holes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=str(paths[-1]), compress=True)

    new_scene((0, 35, 6), vfov_deg=40.0, size=(1280, 720))
    hole((0, 0, 0), 1.0, 0.9, capture=0.0, disk=(0.0, 14.0), relativistic=True, name="Kerr (a/m 0.9)")
    paths.append(out_dir / "single_kerr.blend")
    bpy.ops.wm.save_as_mainfile(filepath=str(paths[-1]), compress=True)
    return paths


if __name__ == "__main__":
    for p in build():
        print(p)
