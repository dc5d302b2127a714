"""``gravlensx bench``: render time against image error for every method.

Renders a paper scene (disk + sky; default the two-hole one) with the paper's
Euler baseline (dτ 0.01 and 0.05), fixed-step RK4 and the adaptive integrator
at several tolerances, each tracing every ray (sampling "full"), and the
lensing map (sampling "map") at several map tolerances, in one process,
against a converged full reference render; prints and writes a table
(Markdown and JSON) with the machine described. ``--no-slow`` leaves out
Euler, RK4 and the tolerance sweep, for production sizes such as 1920×1080.
``--pairs`` instead renders the lensing map at pairs of (map tolerance,
integrator tolerance) and marks the fastest pair that meets the bar
(``map_tolerance.md``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import DEFAULT_MAP_TOLERANCE, DEFAULT_TOLERANCE, _optional, load_scene, render
from .metrics import exit_angle_errors, exit_angles, pareto_front, psnr
from .report import machine, repository_file

PASSES = ["combined", "direction", "status", "evaluations"]
REFERENCE_TOLERANCE = 1e-11
#: The bar a (map tolerance, integrator tolerance) pair must meet against the reference.
PAIR_BAR_DB = 50.0
PAIR_MAP_TOLERANCES = [3e-3, 1e-2, 3e-2]
PAIR_TOLERANCES = [1e-6, 1e-5, 1e-4, 1e-3]
PAIR_ROUNDS = 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    default_scene = repository_file("examples/two_black_holes.json")
    p.add_argument("--scene", default=default_scene, help="scene file (default: the two-hole paper scene)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--out", default="benchmarks", help="folder for the table (Markdown + JSON)")
    p.add_argument("--quick", action="store_true", help="fewer settings (smoke test)")
    p.add_argument("--no-slow", action="store_true", help="no Euler, RK4 or tolerance sweep (for large images)")
    p.add_argument(
        "--reference-tolerance",
        type=float,
        default=REFERENCE_TOLERANCE,
        help=f"adaptive tolerance of the full reference render (default {REFERENCE_TOLERANCE:g})",
    )
    p.add_argument(
        "--pairs",
        action="store_true",
        help="instead: the lensing map at pairs of (map tolerance, integrator tolerance), fastest pair meeting "
        f"the bar (≥ {PAIR_BAR_DB:g} dB, no status differences) marked; writes map_tolerance.md",
    )
    p.add_argument("--plot", action="store_true", help="also draw time against error (PNG, Pareto front marked)")
    p.add_argument("--replot", action="store_true", help="only redraw the plot from the folder's JSON")


def plot(meta: dict[str, Any], path: Path) -> None:
    """Render time against PSNR and against mean exit-angle error for every
    setting, Pareto fronts drawn, the default highlighted."""
    plt = _optional.pyplot()
    rows = meta["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    colours = {
        "euler": "tab:red",
        "rk4": "tab:blue",
        "adaptive": "tab:green",
        "map": "tab:orange",
        "neural": "tab:purple",
    }
    # Errors at or below the reference's own accuracy are plotted at that floor.
    floor = max(meta.get("reference_self_error_rad", 0.0), 1e-13)
    panels = [
        ("psnr_db", "PSNR of combined vs reference (dB, higher is better)", False, lambda v: v),
        ("mean_exit_angle_error", "mean exit-angle error (rad, lower is better)", True, lambda v: max(v, floor)),
    ]
    for ax, (key, label, log, clamp) in zip(axes, panels, strict=True):
        pts = [(r["seconds"], clamp(r[key]) if not log else -clamp(r[key])) for r in rows]
        front = pareto_front(pts)
        for r in rows:
            y = clamp(r[key])
            kind = "map" if r.get("sampling") == "map" else r["method"]
            ax.scatter(r["seconds"], y, color=colours.get(kind, "gray"), s=36, zorder=3)
            ax.annotate(
                r["setting"].replace(" (paper)", "").replace(" (default)", ""),
                (r["seconds"], y),
                textcoords="offset points",
                xytext=(5, 4),
                fontsize=7,
            )
        ax.plot(
            [rows[i]["seconds"] for i in front],
            [clamp(rows[i][key]) for i in front],
            "k--",
            lw=1,
            label="Pareto front",
            zorder=2,
        )
        d = next(r for r in rows if "(default)" in r["setting"])
        ax.scatter(
            d["seconds"], clamp(d[key]), marker="*", s=320, facecolor="gold", edgecolor="k", zorder=4, label="default"
        )
        ax.set_xscale("log")
        if log:
            ax.set_yscale("log")
        ax.set_xlabel(f"render time (s), {meta['width']}×{meta['height']}, {meta['machine'].split(',')[1].strip()}")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        for m, c in colours.items():
            if any(("map" if r.get("sampling") == "map" else r["method"]) == m for r in rows):
                ax.scatter([], [], color=c, label=m)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Run time against error, {meta['scene']} (disk + sky), every method in one process")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# The map point sampled, as the full trace is, so its PSNR here measures its
# interpolation ray for ray (its antialiasing is benchmarks/film_quality.md's).
POINT_SAMPLED_MAP = {"antialias": False}


def settings(quick: bool, slow: bool = True) -> list[tuple[str, dict[str, Any]]]:
    """(label, render arguments) of every row; the full rows first, Euler dτ=0.01 first of all when run."""
    full = {"sampling": "full"}
    s: list[tuple[str, dict[str, Any]]] = []
    if slow:
        s += [
            ("euler dτ=0.01 (paper)", {"method": "euler", "step": 0.01, **full}),
            ("euler dτ=0.05", {"method": "euler", "step": 0.05, **full}),
        ]
        rk4 = [0.4, 0.2] if quick else [0.8, 0.4, 0.2, 0.1]
        s += [(f"rk4 h={h}", {"method": "rk4", "step": h, **full}) for h in rk4]
    tols = [DEFAULT_TOLERANCE] if quick or not slow else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]
    s += [(f"adaptive tol={t:g} full", {"method": "adaptive", "tolerance": t, **full}) for t in tols]
    maps = [DEFAULT_MAP_TOLERANCE] if quick else sorted({1e-3, 3e-3, 1e-2, 3e-2, DEFAULT_MAP_TOLERANCE})
    s += [
        (
            f"map tol={m:g}" + (" (default)" if m == DEFAULT_MAP_TOLERANCE else ""),
            {"method": "adaptive", "sampling": "map", "map_tolerance": m, **POINT_SAMPLED_MAP},
        )
        for m in maps
    ]
    return s


def run_record(
    name: str,
    args: argparse.Namespace,
    ref_tol: float,
    ref: Any,
    rows: list[dict[str, Any]],
    verdict: str,
    **extra: Any,
) -> dict[str, Any]:
    """What a benchmark run writes to its JSON: the scene, size, machine,
    reference, rows and verdict (plus `extra`), dated."""
    return {
        "scene": name,
        "width": args.width,
        "height": args.height,
        "machine": machine(),
        "reference_tolerance": ref_tol,
        "reference_seconds": ref.stats["seconds"],
        **extra,
        "rows": rows,
        "verdict": verdict,
        "date": time.strftime("%Y-%m-%d"),
    }


def run(args: argparse.Namespace) -> int:
    name = Path(args.scene).stem
    if args.replot:
        meta = json.loads((Path(args.out) / f"{name}.json").read_text())
        plot(meta, Path(args.out) / f"{name}.png")
        print(f"wrote {Path(args.out) / (name + '.png')}")
        return 0
    scene = load_scene(args.scene)
    scene["camera"]["width"], scene["camera"]["height"] = args.width, args.height
    if args.pairs:
        return run_pairs(args, scene, name)
    slow = not args.no_slow
    ref_tol = args.reference_tolerance
    print(f"# {name}, {args.width}x{args.height}, 1 ray per pixel; {machine()}")
    ref = render(scene, method="adaptive", tolerance=ref_tol, passes=PASSES, sampling="full")
    check = render(scene, method="adaptive", tolerance=ref_tol * 10, passes=PASSES, sampling="full")
    ref_self = exit_angle_errors(check, ref)
    print(
        f"reference: adaptive tol={ref_tol:g} full, {ref.stats['seconds']:.1f} s; "
        f"tol×10 differs by mean {ref_self[0]:.1e} rad, PSNR {psnr(check['combined'], ref['combined']):.1f} dB"
    )
    # One pixel's angle at the image centre, to state exit errors in pixels.
    pixel_rad = 2 * math.tan(math.radians(scene["camera"].get("vfov_deg", 60)) / 2) / args.height
    rows = []
    header = (
        f"{'setting':<28} {'time s':>8} {'traced':>7} {'evals/ray':>10} {'mean err rad':>13} {'p99.9 px':>9} "
        f"{'max px':>8} {'status diff':>11} {'PSNR dB':>8} {'vs full':>8} {'vs euler':>9}"
    )
    print(header)
    euler_time = None
    full_time = None
    for label, kw in settings(args.quick, slow):
        t0 = time.perf_counter()
        out = render(scene, passes=PASSES, **kw)
        wall = time.perf_counter() - t0
        mean_err, max_err, mismatch = exit_angle_errors(out, ref)
        ang = exit_angles(out, ref)
        traced = out.stats["traced"]
        row = {
            "setting": label,
            **kw,
            "seconds": wall,
            "rays_per_second": out.stats["rays"] / wall,
            "traced_share": traced / out.stats["rays"],
            "evaluations_per_ray": out.stats["evaluations"] / max(traced, 1),
            "mean_exit_angle_error": mean_err,
            "max_exit_angle_error": max_err,
            "p999_exit_error_px": float(np.quantile(ang, 0.999)) / pixel_rad if ang.size else 0.0,
            "max_exit_error_px": max_err / pixel_rad,
            "status_mismatch": mismatch,
            "psnr_db": psnr(out["combined"], ref["combined"]),
            "failed_rays": out.stats["failed"],
        }
        if label.startswith("euler dτ=0.01"):
            euler_time = wall
        if kw.get("sampling") == "full" and kw.get("tolerance") == DEFAULT_TOLERANCE:
            full_time = wall
        row["speedup_vs_euler_0.01"] = euler_time / wall if euler_time else None
        row["speedup_vs_full"] = full_time / wall if full_time else None
        rows.append(row)
        vs_euler = f"{row['speedup_vs_euler_0.01']:9.1f}" if euler_time else f"{'-':>9}"
        vs_full = f"{row['speedup_vs_full']:8.1f}" if full_time else f"{'-':>8}"
        print(
            f"{label:<28} {wall:8.2f} {100 * row['traced_share']:6.1f}% {row['evaluations_per_ray']:10.0f} "
            f"{mean_err:13.2e} {row['p999_exit_error_px']:9.4f} {row['max_exit_error_px']:8.4f} {mismatch:11.5f} "
            f"{row['psnr_db']:8.2f} {vs_full} {vs_euler}"
        )
    default = next(r for r in rows if "(default)" in r["setting"])
    verdict = (
        f"default (map tol={DEFAULT_MAP_TOLERANCE:g}, adaptive tol={DEFAULT_TOLERANCE:g}): "
        f"{default['psnr_db']:.1f} dB against the full reference, {default['speedup_vs_full']:.1f}× faster than "
        "the full trace"
        + (f", {default['speedup_vs_euler_0.01']:.0f}× faster than euler dτ=0.01" if euler_time else "")
    )
    print(verdict)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = run_record(name, args, ref_tol, ref, rows, verdict, reference_self_error_rad=ref_self[0])
    stem = name if (args.width, args.height) == (320, 180) else f"{name}_{args.width}x{args.height}"
    (out_dir / f"{stem}.json").write_text(json.dumps(meta, indent=2))
    md = [
        f"# Benchmark: {name}, {args.width}×{args.height}, disk + sky",
        "",
        f"Machine: {meta['machine']}. Date: {meta['date']}. "
        f"Command: `gravlensx bench --scene examples/{name}.json --width {args.width} --height {args.height}"
        + (" --no-slow" if not slow else "")
        + (f" --reference-tolerance {ref_tol:g}" if ref_tol != REFERENCE_TOLERANCE else "")
        + "`.",
        "",
        f"Reference: adaptive, tolerance {ref_tol:g}, every ray traced ({ref.stats['seconds']:.1f} s); "
        "the same at ×10 tolerance differs from it by "
        f"{ref_self[0]:.1e} rad on average. "
        "'full' rows trace every ray; 'map' rows trace the lensing map (adaptive tolerance "
        f"{DEFAULT_TOLERANCE:g}) and interpolate where it is smooth. 'traced' is the share of rays integrated. "
        "Errors are exit-direction angles over pixels where both rays reached the sky, in radians and in "
        f"pixels ({pixel_rad:.2e} rad at the centre); "
        "'status diff' is the share of pixels whose ray status (sky, captured) differs; "
        "PSNR is of `combined` (clipped to [0, 1]). Speed-ups are wall-clock ratios in this process.",
        "",
        "| setting | time (s) | traced | evaluations/traced ray | mean exit-angle error (rad) | p99.9 (px) "
        "| max (px) | status diff | PSNR (dB) | speed-up vs full | speed-up vs euler dτ=0.01 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def ratio(v: float | None) -> str:
        return "–" if v is None else f"{v:.1f}"

    for r in rows:
        md.append(
            f"| {r['setting']} | {r['seconds']:.2f} | {100 * r['traced_share']:.1f} % | "
            f"{r['evaluations_per_ray']:.0f} | "
            f"{r['mean_exit_angle_error']:.2e} | {r['p999_exit_error_px']:.4f} | {r['max_exit_error_px']:.4f} | "
            f"{r['status_mismatch']:.5f} | {r['psnr_db']:.2f} | {ratio(r['speedup_vs_full'])} | "
            f"{ratio(r['speedup_vs_euler_0.01'])} |"
        )
    md += ["", verdict, ""]
    if args.plot:
        plot(meta, out_dir / f"{stem}.png")
        md += [f"![time against error](./{stem}.png)", ""]
    (out_dir / f"{stem}.md").write_text("\n".join(md))
    print(f"wrote {out_dir / (stem + '.md')} and .json" + (" and .png" if args.plot else ""))
    return 0


def run_pairs(args: argparse.Namespace, scene: dict[str, Any], name: str) -> int:
    """The lensing map at every (map tolerance, integrator tolerance) pair of
    PAIR_MAP_TOLERANCES × PAIR_TOLERANCES against a full reference, each
    timed in this process beside the full trace and the default pair."""
    ref_tol = args.reference_tolerance
    print(f"# {name}, {args.width}x{args.height}, map tolerance pairs; {machine()}")
    ref = render(scene, method="adaptive", tolerance=ref_tol, passes=PASSES, sampling="full")
    print(f"reference: adaptive tol={ref_tol:g} full, {ref.stats['seconds']:.1f} s")
    pixel_rad = 2 * math.tan(math.radians(scene["camera"].get("vfov_deg", 60)) / 2) / args.height
    runs: list[tuple[str, dict[str, Any]]] = [
        (f"full, tol={DEFAULT_TOLERANCE:g}", {"sampling": "full", "tolerance": DEFAULT_TOLERANCE})
    ]
    runs += [
        (f"map {m:g}, tol={t:g}", {"sampling": "map", "map_tolerance": m, "tolerance": t, **POINT_SAMPLED_MAP})
        for m in PAIR_MAP_TOLERANCES
        for t in PAIR_TOLERANCES
    ]
    # Rounds over every setting, each timed as its fastest round, so a load
    # change on a shared machine does not favour the settings run last.
    walls: dict[str, float] = {}
    outs: dict[str, Any] = {}
    for _ in range(PAIR_ROUNDS):
        for label, kw in runs:
            t0 = time.perf_counter()
            outs[label] = render(scene, method="adaptive", passes=PASSES, **kw)
            walls[label] = min(walls.get(label, math.inf), time.perf_counter() - t0)
    rows = []
    for label, kw in runs:
        out, wall = outs[label], walls[label]
        ang = exit_angles(out, ref)
        row = {
            "setting": label,
            **kw,
            "seconds": wall,
            "evaluations": out.stats["evaluations"],
            "traced_share": out.stats["traced"] / out.stats["rays"],
            "evaluations_per_ray": out.stats["evaluations"] / max(out.stats["traced"], 1),
            "p999_exit_error_px": float(np.quantile(ang, 0.999)) / pixel_rad if ang.size else 0.0,
            "max_exit_error_px": float(ang.max()) / pixel_rad if ang.size else 0.0,
            "status_differences": int(np.sum(out["status"][..., 0] != ref["status"][..., 0])),
            "psnr_db": psnr(out["combined"], ref["combined"]),
        }
        row["meets_bar"] = row["psnr_db"] >= PAIR_BAR_DB and row["status_differences"] == 0
        rows.append(row)
        print(
            f"{label:<24} {wall:8.2f} s {100 * row['traced_share']:5.1f}% {row['evaluations'] / 1e6:6.1f} M ev "
            f"{row['evaluations_per_ray']:5.0f} ev/ray "
            f"p99.9 {row['p999_exit_error_px']:.4f} px max {row['max_exit_error_px']:.3f} px "
            f"status diff {row['status_differences']} {row['psnr_db']:6.2f} dB"
        )
    full = rows[0]
    default = next(
        r for r in rows if r.get("map_tolerance") == DEFAULT_MAP_TOLERANCE and r["tolerance"] == DEFAULT_TOLERANCE
    )
    passing = [r for r in rows[1:] if r["meets_bar"]]
    best = min(passing, key=lambda r: r["seconds"]) if passing else None
    verdict = (
        f"fastest pair meeting the bar: {best['setting']} ({best['seconds']:.2f} s, {best['psnr_db']:.1f} dB, "
        f"{full['seconds'] / best['seconds']:.1f}× the full trace, {default['seconds'] / best['seconds']:.2f}× "
        f"the default pair)"
        if best
        else "no pair meets the bar"
    )
    print(verdict)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = run_record(name, args, ref_tol, ref, rows, verdict, bar_db=PAIR_BAR_DB)
    (out_dir / "map_tolerance.json").write_text(json.dumps(meta, indent=2))
    md = [
        f"# Lensing map: map tolerance against integrator tolerance, {name}, {args.width}×{args.height}",
        "",
        f"Machine: {meta['machine']}. Date: {meta['date']}. Command: `gravlensx bench --pairs --scene "
        f"examples/{name}.json --width {args.width} --height {args.height}"
        + (f" --reference-tolerance {ref_tol:g}" if ref_tol != REFERENCE_TOLERANCE else "")
        + "`.",
        "",
        f"Reference: adaptive, tolerance {ref_tol:g}, every ray traced ({ref.stats['seconds']:.1f} s). Each row "
        "renders disk + sky with the lensing map at a map tolerance (exit direction, radians) and the adaptive "
        f"integrator's tolerance, all in this process, in {PAIR_ROUNDS} rounds over every row; the time is a "
        "row's fastest round. 'evaluations' (derivative evaluations, all rays) is the work, free of the "
        "machine's load. Bar: PSNR of `combined` (clipped to [0, 1]) "
        f"≥ {PAIR_BAR_DB:g} dB and no pixel whose ray status differs from the reference's. Exit errors in pixels "
        f"({pixel_rad:.2e} rad at the centre), over pixels where both rays reached the sky.",
        "",
        "| setting | time (s) | traced | evaluations (10⁶) | evaluations/traced ray | p99.9 (px) | max (px) "
        "| status diff (px) | PSNR (dB) | meets bar | speed-up vs full |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|:---:|---:|",
    ]
    for r in rows:
        mark = "**" if r is best else ""
        md.append(
            f"| {mark}{r['setting']}{mark} | {r['seconds']:.2f} | {100 * r['traced_share']:.1f} % | "
            f"{r['evaluations'] / 1e6:.1f} | {r['evaluations_per_ray']:.0f} | "
            f"{r['p999_exit_error_px']:.4f} | {r['max_exit_error_px']:.3f} | "
            f"{r['status_differences']} | {r['psnr_db']:.2f} | {'yes' if r['meets_bar'] else 'no'} | "
            f"{full['seconds'] / r['seconds']:.1f} |"
        )
    md += ["", verdict, ""]
    (out_dir / "map_tolerance.md").write_text("\n".join(md))
    print(f"wrote {out_dir / 'map_tolerance.md'} and .json")
    return 0
