"""Build the example .blend files with bpy (run: python blend_examples/build_examples.py).

Build them with the oldest Blender the extension supports (bpy 4.2): newer
versions open older files, not the other way round.

Each .blend is built from its scene file in examples/ (holes, disks, sky
radius, camera): the paper's two- and three-hole scenes (GravLensX, Sun et
al., ICCV 2025) and a single Kerr hole with a relativistic disk, at 50 %
of the scene file's resolution for a quick Cycles render.
Each renders headless out of the box once the GravLensX extension is
installed: `blender -b two_black_holes.blend -f 1`.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import bpy
from mathutils import Matrix, Vector

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import addon  # noqa: E402  (the extension's source, registered directly)
from addon import compat  # noqa: E402

EXAMPLES = ("two_black_holes", "three_black_holes", "single_kerr")


def ensure_addon():
    if not hasattr(bpy.types.Object, "gravlensx"):
        addon.register()


def studio_world(scene, name: str = "night") -> None:
    """Make the scene's World one of the studio-light HDRIs that ship with
    Blender (CC0; see the license.txt beside them), which the extension lenses
    as its sky."""
    hdri = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world")) / f"{name}.exr"
    world = bpy.data.worlds.new(name.title())
    scene.world = world
    tree = compat.world_tree(world)
    env = tree.nodes.new("ShaderNodeTexEnvironment")
    env.image = bpy.data.images.load(str(hdri))
    background = next(n for n in tree.nodes if n.type == "BACKGROUND")
    tree.links.new(env.outputs["Color"], background.inputs["Color"])


def new_scene(camera: dict, sky: dict, percentage=50):
    """A Cycles scene whose camera is the scene file's (position, look_at, up,
    vertical field of view, size) and whose sky sphere has its radius."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 16
    scene.render.resolution_x, scene.render.resolution_y = camera["width"], camera["height"]
    scene.render.resolution_percentage = percentage
    data = bpy.data.cameras.new("Camera")
    data.sensor_fit = "VERTICAL"
    data.sensor_height = 24.0
    data.lens = 0.5 * data.sensor_height / math.tan(math.radians(camera["vfov_deg"]) / 2)
    data.clip_end = 10000
    cam = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    # Blender's camera looks along its local −Z with +Y up.
    position = Vector(camera["position"])
    forward = (Vector(camera["look_at"]) - position).normalized()
    right = forward.cross(Vector(camera.get("up", (0, 0, 1)))).normalized()
    up = right.cross(forward)
    cam.matrix_world = Matrix((right, up, -forward)).transposed().to_4x4()
    cam.location = position
    scene.gravlensx.sky_radius = sky["radius"]
    scene.gravlensx.enabled = True
    return scene


def hole(spec: dict):
    """A black hole as the scene file has it: a spin vector s becomes the
    object's local +Z (kept in the upper half) and a/M = ±|s|/m."""
    mass = spec["mass"]
    spin = Vector(spec.get("spin", (0, 0, 0)))
    a = spin.length
    axis = spin / a if a > 0 else Vector((0, 0, 1))
    sign = 1.0 if axis.z >= 0 else -1.0
    bpy.ops.gravlensx.black_hole_add(location=spec["position"], mass=mass, spin=sign * a / mass)
    obj = bpy.context.view_layer.objects.active
    obj.name = spec.get("name", "Black Hole")
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = Vector((0, 0, 1)).rotation_difference(sign * axis)
    p = obj.gravlensx
    p.capture_radius = spec.get("capture_radius", 0.0)
    disk = spec.get("disk")
    if disk is not None:
        p.disk_enabled = True
        p.disk_inner_radius = disk.get("inner_radius", 0.0)
        p.disk_outer_radius = disk["outer_radius"]
        p.disk_relativistic = disk.get("relativistic", False)
        p.disk_brightness = disk.get("brightness", 1.0)
    return obj


def build(out_dir: Path = HERE) -> list[Path]:
    """One .blend per scene file in examples/, reproducing it (the test
    tests/blender/test_examples.py renders both and compares every pass)."""
    ensure_addon()
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups beside the examples
    paths = []
    for name in EXAMPLES:
        spec = json.loads((HERE.parent / "examples" / f"{name}.json").read_text(encoding="utf-8"))
        new_scene(spec["camera"], spec["sky"])
        for h in spec["black_holes"]:
            hole(h)
        paths.append(out_dir / f"{name}.blend")
        bpy.ops.wm.save_as_mainfile(filepath=str(paths[-1]), compress=True)
    return paths


if __name__ == "__main__":
    for p in build():
        print(p)
