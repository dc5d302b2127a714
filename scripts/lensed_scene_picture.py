"""Render the Lensed Scene picture of the README and docs/blender.md: an
ordinary Blender object (a lit Suzanne) behind a Schwarzschild hole, rendered
by Cycles through the extension's custom camera, so the hole lenses it into a
ring; prints the lensing map's trace time and Cycles' render time. With
--plain, the same scene is then rendered again with the extension off
(straight camera rays), in the same process, and the ratio of the two frame
times is printed.

    python scripts/lensed_scene_picture.py docs/lensed_scene.png [--threads N] [--size WxH] [--samples S] [--plain]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import bpy
from mathutils import Vector

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def build(width: int, height: int, samples: int, threads: int) -> bpy.types.Scene:
    import addon  # the extension's source, registered directly

    if not hasattr(bpy.types.Object, "gravlensx"):
        addon.register()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.seed = 3
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 35.0
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = (0.0, -40.0, 1.5)
    cam.rotation_euler = (Vector((0, 0, 0)) - Vector(cam.location)).to_track_quat("-Z", "Y").to_euler()
    bpy.ops.gravlensx.black_hole_add(location=(0, 0, 0), mass=1.0)
    # The object: 30 BU behind the hole, beyond the 60 BU lensing sphere.
    bpy.ops.mesh.primitive_monkey_add(size=14.0, location=(0, 35, 0))
    monkey = bpy.context.active_object
    mod = monkey.modifiers.new("Smooth", "SUBSURF")
    mod.levels = mod.render_levels = 1
    bpy.ops.object.shade_smooth()
    mat = bpy.data.materials.new("Suzanne")
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.9, 0.45, 0.1, 1.0)
    bsdf.inputs["Roughness"].default_value = 0.35
    monkey.data.materials.append(mat)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 6.0
    sun.rotation_euler = (math.radians(65), 0, math.radians(25))  # shining from the camera's side
    scene.collection.objects.link(sun)
    # A checkered World, lensed too.
    world = bpy.data.worlds.new("World")
    scene.world = world
    tree = addon.compat.world_tree(world)
    checker = tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 8.0
    checker.inputs["Color1"].default_value = (0.01, 0.012, 0.025, 1.0)
    checker.inputs["Color2"].default_value = (0.03, 0.04, 0.08, 1.0)
    coords = tree.nodes.new("ShaderNodeTexCoord")
    tree.links.new(coords.outputs["Generated"], checker.inputs["Vector"])
    tree.links.new(checker.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    s = scene.gravlensx
    s.sky_radius = 60.0
    s.map_dir = tempfile.mkdtemp(prefix="gravlensx_map_")
    s.enabled = True
    s.output = "SCENE"
    return scene


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="lensed_scene.png")
    parser.add_argument("--size", default="480x270")
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--plain", action="store_true", help="also time the plain perspective render")
    args = parser.parse_args(argv)
    width, height = map(int, args.size.split("x"))
    scene = build(width, height, args.samples, args.threads)
    from addon.state import SESSION

    scene.render.filepath = str(Path(args.out).resolve())
    scene.render.image_settings.file_format = "PNG"
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    total = time.perf_counter() - start
    stats = SESSION.last_stats or {}
    trace = stats.get("seconds", 0.0)
    print(f"{width}x{height}, {args.samples} samples, {args.threads} threads: map traced in {trace:.2f} s "
          f"({stats.get('traced', 0)} of {stats.get('rays', 0)} rays), frame in {total:.1f} s")
    print(Path(args.out).resolve())
    if args.plain:
        scene.gravlensx.enabled = False
        scene.render.filepath = str(Path(args.out).with_suffix(".plain.png").resolve())
        start = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        plain = time.perf_counter() - start
        print(f"plain perspective render of the same scene: {plain:.1f} s; Lensed Scene / plain = {total / plain:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
