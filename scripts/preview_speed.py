"""How fast the viewport preview follows a changed view: the add-on's own
preview code (its timer step, worker thread and core trace), driven headless
with a stand-in 3D view of the paper's two-hole scene (480×270 preview) whose
view moves a little before each round, the timer's delays slept as Blender's
timer would. For each round it measures, from the change, the time to the
first picture and to the full-size one, and how long each timer step held
the main thread (Blender's UI thread).

Two schedules run alternately in one process: the progressive one (a coarse
frame first, then the full one; the timer looks every BUSY_INTERVAL while
tracing) and a single full-size trace per change with the timer at 0.2 s
(the schedule before it).

    python scripts/preview_speed.py [--rounds N]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import bpy
from mathutils import Matrix

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
import addon  # noqa: E402  (the extension's source, registered directly)
from addon import preview  # noqa: E402
from addon.state import SESSION  # noqa: E402

REGION = SimpleNamespace(width=1280, height=720)  # a 16:9 view: the preview is 480×270
PROGRESSIVE = {
    "PREVIEW_COARSE_WIDTH": preview.PREVIEW_COARSE_WIDTH,
    "BUSY_INTERVAL": preview.BUSY_INTERVAL,
    "IDLE_INTERVAL": preview.IDLE_INTERVAL,
}
# Seconds each timer step held the main thread (Blender's UI thread).
TICKS: list[float] = []
SINGLE = {"PREVIEW_COARSE_WIDTH": preview.PREVIEW_WIDTH, "BUSY_INTERVAL": 0.2, "IDLE_INTERVAL": 0.2}


def follow(view: Matrix, projection: Matrix, schedule: dict, timeout: float = 10.0) -> tuple[float, float]:
    """Move the view to `view` (a camera matrix) and tick the preview until its
    full-size picture of it is in: seconds to the first picture and to that.
    Then let any trace still running finish, so the next change starts idle."""
    for name, value in schedule.items():
        setattr(preview, name, value)
    rv3d = SimpleNamespace(view_matrix=view.inverted(), window_matrix=projection, view_perspective="PERSP")
    preview._find_view = lambda: (None, REGION, rv3d)
    state = SESSION.preview
    before = state.pixels
    start = time.perf_counter()
    first = None
    while time.perf_counter() - start < timeout:
        tick = time.perf_counter()
        delay = preview._tick()
        TICKS.append(time.perf_counter() - tick)
        if state.pixels is not before:
            first = first or time.perf_counter() - start
            if state.pixels.shape[1] == preview.PREVIEW_WIDTH:
                full = time.perf_counter() - start
                while state.job is not None:
                    state.job._thread.join()  # the tick, not this loop, collects its result
                    preview._tick()
                return first, full
        time.sleep(delay)
    raise RuntimeError(f"no full-size picture within {timeout} s: {state.error}")


def main() -> int:
    argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args(argv)
    addon.register()
    bpy.ops.wm.open_mainfile(filepath=str(ROOT / "blend_examples" / "two_black_holes.blend"))
    scene = bpy.context.scene
    camera = scene.camera
    depsgraph = bpy.context.evaluated_depsgraph_get()
    projection = camera.calc_matrix_camera(depsgraph, x=REGION.width, y=REGION.height)
    state = SESSION.preview
    state.on, state.key, state.coarse = True, None, False
    times: dict[str, list[tuple[float, float]]] = {"progressive": [], "single": []}
    follow(camera.matrix_world, projection, PROGRESSIVE)  # warm up: the first trace loads the module's caches
    for k in range(args.rounds):
        # Each round a new view (a step sideways), seen by both schedules in turn.
        for name, schedule in (("progressive", PROGRESSIVE), ("single", SINGLE)):
            step = Matrix.Translation((0.05 * (2 * k + 1 + (name == "single")), 0.0, 0.0))
            times[name].append(follow(camera.matrix_world @ step, projection, schedule))
    preview.stop()
    coarse = PROGRESSIVE["PREVIEW_COARSE_WIDTH"]
    print(f"two-hole scene, 480×270 preview ({coarse} px across first), {args.rounds} view changes each")
    print("| schedule | first picture, median | fastest | full-size picture, median | fastest |")
    print("|---|---|---|---|---|")
    for name, rows in times.items():
        first, full = [r[0] for r in rows], [r[1] for r in rows]
        print(
            f"| {name} | {1e3 * statistics.median(first):.0f} ms | {1e3 * min(first):.0f} ms "
            f"| {1e3 * statistics.median(full):.0f} ms | {1e3 * min(full):.0f} ms |"
        )
    print(
        f"main thread per timer step, both schedules: median {1e3 * statistics.median(TICKS):.2f} ms, "
        f"longest {1e3 * max(TICKS):.2f} ms ({len(TICKS)} steps)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
