"""``gravlensx bench-memory``: how much a render grows the process, against
the size of the passes it hands back.

Each case runs in a fresh child process, which reads its resident size once
everything is imported and the scene loaded, resets the kernel's high-water
mark (``/proc/self/clear_refs``), renders, and reads the high-water mark:
the growth is the peak minus that baseline, so it counts what the render
holds at its worst, not what Python or the libraries cost to load. Two ways
to render are measured:

- ``cli``: ``gravlensx render SCENE --all-passes`` in the child, which renders
  every pass and writes each to an EXR beside ``--output``;
- ``blender``: the extension in Blender's Python (``--blender-python``, with
  ``--extension`` its zip) tracing one frame of a ``blend_examples`` file in
  Image output, every pass into Blender images (what the add-on adds to a
  render; Cycles' own buffers are not counted).

Linux only (``/proc``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Any

from .. import PASSES, load_scene, render
from .report import machine, markdown_table, provenance, repository_file

SIZES = {"1080p": (1920, 1080), "4k": (3840, 2160), "8k": (7680, 4320)}
#: The goal: the growth at most this many times the passes' bytes, plus GOAL_SLACK_MB.
GOAL_FACTOR = 2.0
GOAL_SLACK_MB = 500.0

# Shared by both children: resident size now, and the peak since the last reset.
_PROBE = textwrap.dedent("""
    def _status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
        raise RuntimeError(key)
    def start():
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _status("VmRSS")
    def peak():
        return _status("VmHWM")
""")

_CLI_CHILD = _PROBE + textwrap.dedent("""
    import json, sys
    from gravlensx import cli
    argv = sys.argv[1:]
    cli.load_scene(argv[1])
    base = start()
    code = cli.main(argv)
    print(json.dumps({"code": code, "base": base, "peak": peak()}))
""")

_BLENDER_CHILD = _PROBE + textwrap.dedent("""
    import json, sys
    import bpy
    zip_path, blend, width, height = sys.argv[1:5]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    import gravlensx
    from bl_ext.user_default.gravlensx import frame, images
    # The passes Image output asks the core for, and their channels.
    desc = gravlensx.load_scene(sys.argv[5])
    desc["camera"].update(width=4, height=2)
    tiny = gravlensx.render(desc, passes=["combined", *images.PASS_IMAGES])
    bpy.ops.wm.open_mainfile(filepath=blend)
    scene = bpy.context.scene
    scene.gravlensx.output = "IMAGE"
    scene.render.resolution_x, scene.render.resolution_y = int(width), int(height)
    scene.render.resolution_percentage = 100
    base = start()
    stats = frame.trace_frame(scene)
    channels = sum(a.shape[-1] for a in tiny.values())
    print(json.dumps({"code": 0 if stats else 1, "base": base, "peak": peak(), "channels": channels}))
""")


def channels(scene: str) -> int:
    """Channels of every pass together, as the core hands them back (float32)."""
    desc = load_scene(scene)
    desc["camera"].update(width=4, height=2)
    return sum(a.shape[-1] for a in render(desc, passes=list(PASSES)).values())


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=repository_file("examples/two_black_holes.json"), help="scene file (CLI)")
    p.add_argument("--blend", default=repository_file("blend_examples/two_black_holes.blend"), help=".blend (Blender)")
    p.add_argument("--sizes", default="1080p,4k,8k", help=f"comma-separated, of {', '.join(SIZES)}")
    p.add_argument("--blender-python", help="a Python with bpy (and numpy) to measure the extension in")
    p.add_argument("--extension", help="the extension zip (scripts/build_extension.py) for --blender-python")
    p.add_argument("--out", default="benchmarks", help="folder for memory.md and memory.json")


def _child(args: list[str], env: dict[str, str] | None = None) -> dict[str, Any]:
    done = subprocess.run(args, capture_output=True, text=True, env=env, check=False)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"{args[:3]} failed ({done.returncode}): {done.stderr[-2000:]}")
    result = json.loads(lines[-1])
    if result["code"] != 0:
        raise RuntimeError(f"{args[:3]} rendered nothing: {done.stderr[-2000:]}")
    return result


def measure(kind: str, size: str, args: argparse.Namespace, folder: Path, all_channels: int) -> dict[str, Any]:
    width, height = SIZES[size]
    if kind == "cli":
        out = folder / f"{size}.exr"
        argv = ["render", args.scene, "--width", str(width), "--height", str(height), "--all-passes", "--quiet"]
        got = _child([sys.executable, "-c", _CLI_CHILD, *argv, "--output", str(out)])
    else:
        profile = folder / "profile"
        env = dict(os.environ, BLENDER_USER_RESOURCES=str(profile))
        child = [
            args.blender_python,
            "-c",
            _BLENDER_CHILD,
            args.extension,
            args.blend,
            str(width),
            str(height),
            args.scene,
        ]
        got = _child(child, env)
    mb = 1e6
    # float32 channels of the passes this render asked for (the Blender child counts its own).
    bytes_per_pixel = 4 * got.get("channels", all_channels)
    growth, passes = (got["peak"] - got["base"]) / mb, width * height * bytes_per_pixel / mb
    goal = GOAL_FACTOR * passes + GOAL_SLACK_MB
    return {
        "kind": kind,
        "size": size,
        "width": width,
        "height": height,
        "passes_mb": passes,
        "growth_mb": growth,
        "ratio": growth / passes,
        "goal_mb": goal,
        "within_goal": growth <= goal,
    }


def run(args: argparse.Namespace) -> int:
    sizes = args.sizes.split(",")
    unknown = [s for s in sizes if s not in SIZES]
    if unknown:
        raise SystemExit(f"bench-memory: unknown size {unknown[0]!r} (known: {', '.join(SIZES)})")
    kinds = ["cli"] + (["blender"] if args.blender_python else [])
    if args.blender_python and not args.extension:
        raise SystemExit("bench-memory: --blender-python needs --extension (the extension zip)")
    rows, all_channels = [], channels(args.scene)
    print(f"# peak memory growth of a render with every pass; {machine()}")
    with tempfile.TemporaryDirectory(prefix="gravlensx-memory-") as tmp:
        for kind in kinds:
            for size in sizes:
                row = measure(kind, size, args, Path(tmp), all_channels)
                rows.append(row)
                print(
                    f"{kind:8} {size:6} passes {row['passes_mb']:8.0f} MB, grew {row['growth_mb']:8.0f} MB "
                    f"({row['ratio']:.2f}x), goal {row['goal_mb']:.0f} MB: {'met' if row['within_goal'] else 'MISSED'}"
                )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    measured = provenance()
    (out / "memory.json").write_text(json.dumps({"measured": measured, "rows": rows}, indent=1) + "\n")
    table = markdown_table(
        ["render", "size", "passes (MB)", "peak growth (MB)", "growth / passes", "goal (MB)"],
        [
            [
                r["kind"],
                f"{r['width']}×{r['height']}",
                f"{r['passes_mb']:.0f}",
                f"{r['growth_mb']:.0f}",
                f"{r['ratio']:.2f}",
                f"{r['goal_mb']:.0f}",
            ]
            for r in rows
        ],
    )
    head = [
        "# Peak memory of a render with every pass",
        "",
        f"Written by `gravlensx bench-memory` (python/gravlensx/tools/bench_memory.py); measured on "
        f"{measured['date']} at commit {measured['commit']}, {measured['machine']}.",
        "",
        "Each row is a fresh process: its high-water mark while rendering the two-hole scene, minus its resident "
        f"size before. The goal is at most {GOAL_FACTOR:g}× the bytes of the passes the render asks the core for, "
        f"plus {GOAL_SLACK_MB:.0f} MB. *cli* renders every pass ({', '.join(PASSES)}) and writes an EXR of each; "
        "*blender* traces one frame in Image output, the passes it shows (combined, sky, disk, alpha, direction), "
        "into Blender's RGBA float images (Cycles' own buffers not counted).",
        "",
    ]
    (out / "memory.md").write_text("\n".join(head + table) + "\n")
    return 0 if all(r["within_goal"] for r in rows) else 1
