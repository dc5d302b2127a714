"""Where the time of a 1080p frame goes: the paper's two-hole scene
(examples/two_black_holes.json, disk and sky) at default settings, in the
core and then through the Blender extension.

- The core (`gravlensx.render`): wall-clock seconds, and each stage's
  seconds from the render's `stages` stats. Integration, map checks, fill,
  shading and film run on every thread at once (their thread-seconds are
  divided by the thread count to compare with the wall clock); output runs
  on one thread while the others wait. What is left of the wall clock is
  the threads waiting on each other (a group's slowest band) and the call
  from Python.
- The extension (blend_examples/two_black_holes.blend, Output Image, at
  100 % of 1920×1080): reading the scene from bpy (`Frame`), the trace, and
  writing the passes into Blender images; then a whole F12 render of the
  frame with the extension on (trace included), and the same render with
  it off (what Cycles itself costs).

Each figure is the fastest of --repeat runs, all in one process.

    python scripts/frame_breakdown.py [--size 1920x1080] [--repeat 3] [--no-blender]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# A fresh Blender user folder: an extension installed there earlier would
# bring its own (older) gravlensx wheel onto sys.path. Set before bpy loads.
os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="gravlensx-breakdown-")

import bpy  # noqa: E402

import gravlensx  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
import addon  # noqa: E402  (the extension's source, registered directly)
from addon.frame import Frame  # noqa: E402
from addon.state import SESSION  # noqa: E402

PARALLEL = ("integration", "map_checks", "fill", "shading", "film")
SERIAL = ("output",)


def fastest(repeat: int, run):
    """(seconds, result) of the fastest of `repeat` calls of `run`."""
    best = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = run()
        dt = time.perf_counter() - t0
        if best is None or dt < best[0]:
            best = (dt, out)
    assert best is not None
    return best


def core_breakdown(width: int, height: int, repeat: int) -> None:
    scene = gravlensx.load_scene(ROOT / "examples" / "two_black_holes.json")
    scene["camera"].update(width=width, height=height)
    threads = os.cpu_count() or 1
    wall, out = fastest(repeat, lambda: gravlensx.render(scene))
    st = out.stats
    stages = st["stages"]
    print(f"core: {width}×{height}, default settings, {threads} threads: {wall:.3f} s wall")
    print(f"  {st['traced']} of {st['rays']} rays traced, {st['evaluations'] / max(st['traced'], 1):.0f} evaluations each")
    print("| stage | thread-seconds | wall-clock share |")
    print("|---|---:|---:|")
    accounted = 0.0
    for name in PARALLEL + SERIAL:
        on_wall = stages[name] / threads if name in PARALLEL else stages[name]
        accounted += on_wall
        print(f"| {name} | {stages[name]:.3f} | {100 * on_wall / wall:.1f} % |")
    print(f"| threads waiting, and the Python call | — | {100 * (wall - accounted) / wall:.1f} % |")


def blender_breakdown(width: int, height: int, repeat: int) -> None:
    addon.register()
    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "blend_examples" / "two_black_holes.blend"))
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.threads_mode = "FIXED"
    scene.render.threads = os.cpu_count() or 1
    scene.render.filepath = str(Path(tempfile.mkdtemp(prefix="gravlensx-breakdown-")) / "frame.png")
    scene.gravlensx.save_passes = False
    depsgraph = bpy.context.evaluated_depsgraph_get()
    read, frame = fastest(repeat, lambda: Frame(scene, depsgraph))
    traced, result = fastest(repeat, frame.compute)
    write, _ = fastest(repeat, lambda: frame.apply(scene, dict_copy(result)))

    def f12() -> None:
        SESSION.last_key = None  # trace again
        bpy.ops.render.render(write_still=True)

    with_extension, _ = fastest(repeat, f12)
    scene.gravlensx.enabled = False
    plain, _ = fastest(repeat, lambda: bpy.ops.render.render(write_still=True))
    samples = scene.cycles.samples if scene.render.engine == "CYCLES" else "–"
    print(f"Blender {bpy.app.version_string}, {scene.render.engine} ({samples} samples), {width}×{height}:")
    print("| step | seconds |")
    print("|---|---:|")
    print(f"| read the scene from bpy (Frame: export and plan) | {read:.4f} |")
    print(f"| trace (Frame.compute: gravlensx.render) | {traced:.3f} |")
    print(f"| write the passes into Blender images (Frame.apply) | {write:.3f} |")
    print(f"| F12 with the extension (all of the above, then Cycles and the compositor) | {with_extension:.3f} |")
    print(f"| F12 with the extension off (Cycles alone) | {plain:.3f} |")


def dict_copy(result):
    """A result whose passes `apply` may pop, leaving the original whole."""
    copy = type(result)(result)
    copy.stats = result.stats
    return copy


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1920x1080")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-blender", action="store_true", help="the core only")
    args = parser.parse_args(argv)
    width, height = map(int, args.size.split("x"))
    core_breakdown(width, height, args.repeat)
    if not args.no_blender:
        blender_breakdown(width, height, args.repeat)
    return 0


if __name__ == "__main__":
    sys.exit(main())
