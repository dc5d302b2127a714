"""The ``gravlensx`` command line (also ``python -m gravlensx``).

``gravlensx render SCENE -o OUT`` renders a scene file to an image:
  ``-o/--output`` (required; .exr keeps linear floats, .png/.jpg/.tif are sRGB),
  ``--width``, ``--height`` (override the camera's), ``--method`` (adaptive,
  rk4, euler or neural), ``--fields`` (neural: a saved fields file),
  ``--no-fallback`` (neural: keep flagged rays), ``--tolerance`` (adaptive),
  ``--step`` (rk4/euler), ``--samples`` (rays per pixel per axis),
  ``--sampling`` (map, the default: the lensing map; full: every ray),
  ``--map-tolerance`` (map: rad), ``--all-passes`` (also OUT_<pass>.exr for
  every pass), ``-q/--quiet``.

``gravlensx bench``: time against error for every classical method and the lensing map:
  ``--scene`` (default the two-hole example), ``--width``, ``--height``,
  ``--out`` (folder), ``--quick``, ``--no-slow`` (no Euler, RK4 or tolerance
  sweep), ``--reference-tolerance``, ``--pairs`` (instead: the map at pairs
  of map and integrator tolerance, to map_tolerance.md), ``--plot``, ``--replot``.

``gravlensx bench-neural``: neural fields against the classical tracer:
  ``--scenes``, ``--examples``, ``--preset``, ``--device``, ``--width``,
  ``--height``, ``--out`` (output stem), ``--fields-dir``, ``--keep-other-scenes``.

``gravlensx bench-memory``: peak memory of renders with every pass against their size:
  ``--scene``, ``--blend``, ``--sizes``, ``--blender-python``, ``--extension``, ``--out``.

``gravlensx stress``: the numerical stress suite:
  ``--fast``, ``--only TEXT``, ``--out FOLDER``, ``--neural`` (the neural
  fields' cases), ``--examples`` (with --neural).

Bad input prints ``error: field: message`` and exits 2; a cancel (Ctrl-C)
exits 130. The benchmark and stress code lives in :mod:`gravlensx.tools`.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path
from typing import NoReturn, TextIO

from . import DEFAULT_MAP_TOLERANCE, PASSES, Cancelled, SceneError, _core, load_scene, render, save_image
from ._errors import SceneTypeError
from .tools import bench, bench_memory, bench_neural, stress


class ProgressBar:
    """A one-line text progress bar on stderr with rate and ETA."""

    def __init__(self, label: str, stream: TextIO = sys.stderr) -> None:
        self.label = label
        self.stream = stream
        self.start = time.perf_counter()
        self.last_draw = -1.0
        self.finished = False
        # On a terminal redraw in place; in a log write a line every few seconds.
        self.interactive = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int) -> None:
        if self.finished:
            return
        frac = done / total if total else 1.0
        elapsed = time.perf_counter() - self.start
        if not self.interactive and done < total and elapsed - self.last_draw < 5.0:
            return
        self.last_draw = elapsed
        eta = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
        bar = "#" * int(frac * 30)
        line = f"{self.label} [{bar:<30}] {100 * frac:5.1f}%  {elapsed:6.1f}s  ETA {eta:6.1f}s"
        self.stream.write(f"\r{line}" if self.interactive else f"{line}\n")
        if done >= total:
            self.finished = True
            if self.interactive:
                self.stream.write("\n")
        self.stream.flush()


def _render_command(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if not out.name or out.is_dir():  # known before a render, unlike an unwritable folder or format
        raise SceneError("output", f"must name an image file, got {args.output!r}")
    scene = load_scene(args.scene)
    camera = scene.get("camera")
    if camera is None:
        raise SceneError("camera", "the scene has no camera")
    if not isinstance(camera, dict):
        raise SceneTypeError("camera", f"must be an object, got {type(camera).__name__}")
    for name in ("width", "height"):
        if getattr(args, name) is not None:
            camera[name] = getattr(args, name)
    passes = ["combined"] + ([p for p in PASSES if p != "combined"] if args.all_passes else [])
    label = f"{Path(args.scene).stem} {camera.get('width')}x{camera.get('height')}"
    try:
        result = render(
            scene,
            method=args.method,
            tolerance=args.tolerance,
            step=args.step,
            samples=args.samples,
            passes=passes,
            sampling=args.sampling,
            map_tolerance=args.map_tolerance,
            fields=args.fields,
            fallback=not args.no_fallback,
            progress=None if args.quiet else ProgressBar(label, sys.stderr),
        )
    except ImportError as e:  # only a neural render imports anything
        raise SceneError("method", f"'neural' is not available here: {e}") from None
    except SceneError as e:
        if e.field:
            raise
        raise SceneError("scene", e.message) from None  # the core names no field when the whole scene is at fault
    except ValueError as e:  # the neural module's own: a damaged fields file, fields for another scene
        if args.fields is None:
            raise
        raise SceneError("fields", str(e)) from None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        save_image(out, result["combined"])
        for name in passes[1:]:
            save_image(out.with_name(f"{out.stem}_{name}.exr"), result[name])
    except OSError as e:
        raise SceneError("output", f"cannot create the folder {str(out.parent)!r}: {e.strerror or e}") from None
    except SceneError as e:  # save_image names its path argument: here that is --output
        raise SceneError("output", e.message) from None
    s = result.stats
    print(
        f"{out}: {s['rays']} rays in {s['seconds']:.2f} s, {s.get('traced', s['rays'])} traced "
        f"({s.get('sampling', 'full')} sampling), {s['escaped']} sky, {s['captured']} captured, {s['failed']} failed, "
        f"{s['evaluations'] / max(s.get('traced', s['rays']), 1):.0f} evaluations per traced ray ({s['method']})"
    )
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse, with a bad command line reported as all bad input is: a
    SceneError whose field is the flag ("--width"), or the command
    ("gravlensx render") when no one flag is at fault."""

    def error(self, message: str) -> NoReturn:
        self.print_usage(sys.stderr)
        field, sep, text = message.partition(": ")
        if field.startswith("argument ") and sep:
            raise SceneError(field.removeprefix("argument "), text)
        raise SceneError(self.prog, message)


def _report(field: str, message: str) -> int:
    """The one way the command line reports bad input: ``error: field: message`` on stderr, exit status 2."""
    print(f"error: {field}: {message}" if field else f"error: {message}", file=sys.stderr)
    return 2


def build_parser() -> argparse.ArgumentParser:
    """Every subcommand and flag (the module docstring and docs/cli.md list them).
    A bad command line raises SceneError naming the flag (``main`` reports it)."""
    parser = _Parser(prog="gravlensx", description="Lensed renders of spinning black holes.")
    sub = parser.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a scene file to an image (.png, .exr, .jpg, .tif)")
    r.add_argument("scene", help="scene JSON file")
    r.add_argument("-o", "--output", required=True, help="output image; .exr keeps linear floats")
    r.add_argument("--width", type=int, help="override the camera's width in pixels")
    r.add_argument("--height", type=int, help="override the camera's height in pixels")
    r.add_argument("--method", default="adaptive", choices=[*_core.METHODS, "neural"])
    r.add_argument("--fields", help="neural: a fields file saved by gravlensx.neural (Fields.save)")
    r.add_argument("--no-fallback", action="store_true", help="neural: do not trace flagged rays classically")
    r.add_argument("--tolerance", type=float, help="adaptive: per-step position tolerance in M")
    r.add_argument("--step", type=float, help="rk4/euler: fixed step in M")
    r.add_argument("--samples", type=int, default=1, help="rays per pixel along each axis")
    r.add_argument(
        "--sampling",
        default="map",
        choices=["map", "full"],
        help="map: trace the lensing map and interpolate where it is smooth (default); full: trace every ray",
    )
    r.add_argument(
        "--map-tolerance",
        type=float,
        help=f"map: largest exit-direction error of an interpolated ray, rad (default {DEFAULT_MAP_TOLERANCE:g})",
    )
    r.add_argument("--all-passes", action="store_true", help="also write every pass as OUT_<pass>.exr")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_render_command)

    b = sub.add_parser("bench", help="time against error for every method on the two-hole paper scene")
    bench.add_arguments(b)
    b.set_defaults(func=bench.run)

    b2 = sub.add_parser(
        "bench-neural", help="neural fields against classical and euler: PSNR/SSIM/FLIP, training and render time"
    )
    bench_neural.add_arguments(b2)
    b2.set_defaults(func=bench_neural.run)

    b3 = sub.add_parser("bench-memory", help="peak memory of renders with every pass at 1080p, 4K and 8K")
    bench_memory.add_arguments(b3)
    b3.set_defaults(func=bench_memory.run)

    st = sub.add_parser(
        "stress", help="the numerical stress suite: failures, NaNs, steps and invariant drifts per case"
    )
    stress.add_arguments(st)
    st.set_defaults(func=stress.run)
    return parser


@functools.cache
def _parser() -> argparse.ArgumentParser:
    """``build_parser()``, built once per process (it parses any number of command lines)."""
    return build_parser()


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status. Every bad input, in
    the arguments or in the files they name, is reported here and only here
    (``_report``): 2, with ``error: field: message`` on stderr; a cancel is
    130; ``--help`` is 0."""
    command = "gravlensx"
    try:
        args = _parser().parse_args(argv)
        command = f"gravlensx {args.command}"
        return args.func(args)
    except SceneError as e:
        return _report(e.field, e.message)
    except ValueError as e:  # the tools' own refusals, whose messages name what is at fault
        return _report("", str(e))
    except ImportError as e:  # a package that an optional part needs (torch, matplotlib, flip-evaluator)
        return _report(command, str(e))
    except (Cancelled, KeyboardInterrupt):
        print("\ncancelled", file=sys.stderr)
        return 130
    except SystemExit as e:  # --help: argparse has printed it
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)


if __name__ == "__main__":
    sys.exit(main())
