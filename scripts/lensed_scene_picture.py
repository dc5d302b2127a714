"""Render the Lensed Scene pictures of the README and docs/blender.md with
Cycles through the extension's custom camera, at default GravLensX settings,
and print the lensing map's trace time and Cycles' render time:

- ``--scene suzanne`` (default): an ordinary Blender object (a lit Suzanne)
  behind a Schwarzschild hole, lensed into a ring;
- ``--scene planet``: a textured planet on a close orbit (15 M) around a
  spinning hole with its disk, lit by a sun and lensed into its primary and
  secondary images.

With --plain the same scene is then rendered again with the extension off
(straight camera rays), in the same process, and the ratio of the two frame
times is printed. Two controls separate what the lensing camera costs Cycles
from what the lensing puts in the frame:

- --without-holes takes the holes out first: the two pictures are then the
  same;
- --matched also renders the plain scene zoomed in until its objects cover
  as much of the frame as the lensed picture's do (the lensed ring holds
  several times the object pixels of the plain view, and an object pixel
  costs Cycles far more than a World one).

    python scripts/lensed_scene_picture.py docs/lensed_scene.png [--scene suzanne|planet]
        [--threads N] [--size WxH] [--samples S] [--plain] [--without-holes] [--matched]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
import addon  # noqa: E402  (the extension's source, registered directly)
from addon.state import SESSION  # noqa: E402


def base_scene(width: int, height: int, samples: int, threads: int) -> bpy.types.Scene:
    """An empty Cycles scene (CPU, fixed threads and seed) with the extension registered."""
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
    return scene


def add_camera(scene: bpy.types.Scene, location, target, lens: float) -> None:
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = location
    cam.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()


def add_sun(scene: bpy.types.Scene, energy: float, pitch: float, heading: float) -> None:
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = energy
    sun.rotation_euler = (math.radians(pitch), 0, math.radians(heading))
    scene.collection.objects.link(sun)


def lens_the_scene(scene: bpy.types.Scene) -> None:
    """GravLensX on, Output Lensed Scene, at its defaults (maps in a temporary folder)."""
    s = scene.gravlensx
    s.map_dir = tempfile.mkdtemp(prefix="gravlensx_map_")
    s.enabled = True
    s.output = "SCENE"


def build_suzanne(scene: bpy.types.Scene) -> None:
    add_camera(scene, (0.0, -40.0, 1.5), (0, 0, 0), 35.0)
    bpy.ops.gravlensx.black_hole_add(location=(0, 0, 0), mass=1.0)
    # The object: 35 BU behind the hole.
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
    add_sun(scene, 6.0, 65, 25)  # shining from the camera's side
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


def build_planet(scene: bpy.types.Scene) -> None:
    add_camera(scene, (0.0, -42.0, 4.0), (1.5, 0, 0), 40.0)
    bpy.ops.gravlensx.black_hole_add(location=(0, 0, 0), mass=1.0, spin=0.9)
    hole = bpy.context.active_object
    hole.gravlensx.disk_enabled = True
    hole.gravlensx.disk_outer_radius = 10.0
    hole.gravlensx.disk_brightness = 2.0
    # The planet: 15 M from the hole, behind it and to the side, above the disk.
    bpy.ops.mesh.primitive_uv_sphere_add(radius=2.2, location=(6.0, 13.5, 2.2), segments=64, ring_count=32)
    planet = bpy.context.active_object
    bpy.ops.object.shade_smooth()
    mat = bpy.data.materials.new("Planet")
    tree = mat.node_tree
    bsdf = tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.8
    # Banded clouds: a noise-distorted wave along the planet's axis, coloured by a ramp.
    wave = tree.nodes.new("ShaderNodeTexWave")
    wave.wave_type = "BANDS"
    wave.bands_direction = "Z"
    wave.inputs["Scale"].default_value = 2.5
    wave.inputs["Distortion"].default_value = 6.0
    wave.inputs["Detail"].default_value = 4.0
    ramp = tree.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (0.55, 0.32, 0.16, 1.0)
    ramp.color_ramp.elements[1].color = (0.95, 0.86, 0.7, 1.0)
    tree.links.new(wave.outputs["Fac"], ramp.inputs["Fac"])
    tree.links.new(ramp.outputs["Color"], bsdf.inputs["Base Color"])
    planet.data.materials.append(mat)
    add_sun(scene, 4.0, 70, -35)
    # A dark World with faint stars (a Voronoi field), lensed too.
    world = bpy.data.worlds.new("World")
    scene.world = world
    wtree = addon.compat.world_tree(world)
    voronoi = wtree.nodes.new("ShaderNodeTexVoronoi")
    voronoi.inputs["Scale"].default_value = 400.0
    stars = wtree.nodes.new("ShaderNodeMapRange")
    stars.inputs["From Min"].default_value = 0.02
    stars.inputs["From Max"].default_value = 0.0
    stars.inputs["To Max"].default_value = 3.0
    coords = wtree.nodes.new("ShaderNodeTexCoord")
    wtree.links.new(coords.outputs["Generated"], voronoi.inputs["Vector"])
    wtree.links.new(voronoi.outputs["Distance"], stars.inputs["Value"])
    wtree.links.new(stars.outputs["Result"], wtree.nodes["Background"].inputs["Color"])


SCENES = {"suzanne": build_suzanne, "planet": build_planet}


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", default="lensed_scene.png")
    parser.add_argument("--scene", choices=sorted(SCENES), default="suzanne")
    parser.add_argument("--size", default="480x270")
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--plain", action="store_true", help="also time the plain perspective render")
    parser.add_argument("--without-holes", action="store_true", help="take the holes out (the control for --plain)")
    parser.add_argument("--matched", action="store_true", help="also time a plain render zoomed to the same coverage")
    args = parser.parse_args(argv)
    width, height = map(int, args.size.split("x"))
    scene = base_scene(width, height, args.samples, args.threads)
    SCENES[args.scene](scene)
    if args.without_holes:
        for obj in [o for o in scene.objects if o.gravlensx.is_black_hole]:
            bpy.data.objects.remove(obj)
    lens_the_scene(scene)
    scene.render.image_settings.file_format = "PNG"
    total = timed_render(scene, Path(args.out))
    stats = SESSION.last_stats or {}
    trace = stats.get("seconds", 0.0)
    print(f"{width}x{height}, {args.samples} samples, {args.threads} threads: map traced in {trace:.2f} s "
          f"({stats.get('traced', 0)} of {stats.get('rays', 0)} rays), frame in {total:.1f} s")
    print(Path(args.out).resolve())
    scene.gravlensx.enabled = False  # the plain camera from here on
    if args.plain:
        plain = timed_render(scene, Path(args.out).with_suffix(".plain.png"))
        print(f"plain perspective render of the same scene: {plain:.1f} s; Lensed Scene / plain = {total / plain:.2f}")
    if args.matched:
        lensed_cover = stats.get("hits", 0) / max(stats.get("rays", 1), 1)
        zoom, cover = zoom_to_coverage(scene, lensed_cover)
        matched = timed_render(scene, Path(args.out).with_suffix(".matched.png"))
        print(
            f"objects cover {lensed_cover:.1%} of the lensed frame; the plain camera zoomed {zoom:.2f}× covers "
            f"{cover:.1%} in {matched:.1f} s; Lensed Scene / matched plain = {total / matched:.2f}"
        )
    return 0


def timed_render(scene: bpy.types.Scene, path: Path) -> float:
    """Render the frame to `path`; its wall-clock seconds."""
    scene.render.filepath = str(path.resolve())
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True)
    return time.perf_counter() - start


def coverage(scene: bpy.types.Scene) -> float:
    """The fraction of the frame the scene's objects cover (a 1-sample render
    with a transparent film, a quarter of the size: its alpha)."""
    r = scene.render
    saved = (scene.cycles.samples, r.film_transparent, r.resolution_percentage, r.filepath)
    scene.cycles.samples, r.film_transparent, r.resolution_percentage = 1, True, 25
    r.filepath = str(Path(tempfile.mkdtemp(prefix="gravlensx_cover_")) / "cover.exr")
    fmt = r.image_settings.file_format
    r.image_settings.file_format = "OPEN_EXR"
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(r.filepath, check_existing=False)
    px = np.empty(image.size[0] * image.size[1] * 4, np.float32)
    image.pixels.foreach_get(px)
    bpy.data.images.remove(image)
    r.image_settings.file_format = fmt
    scene.cycles.samples, r.film_transparent, r.resolution_percentage, r.filepath = saved
    return float((px[3::4] > 0.5).mean())


def zoom_to_coverage(scene: bpy.types.Scene, target: float) -> tuple[float, float]:
    """Lengthen the plain camera's lens until its objects cover `target` of
    the frame (bisection on the zoom); returns the zoom and its coverage."""
    lens = scene.camera.data.lens
    lo, hi = 1.0, 8.0
    for _ in range(8):
        mid = math.sqrt(lo * hi)
        scene.camera.data.lens = lens * mid
        lo, hi = (mid, hi) if coverage(scene) < target else (lo, mid)
    zoom = math.sqrt(lo * hi)
    scene.camera.data.lens = lens * zoom
    return zoom, coverage(scene)


if __name__ == "__main__":
    sys.exit(main())
