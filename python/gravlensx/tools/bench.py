"""``gravlensx bench``: render time against image error for every method.

Renders the two-hole paper scene (disk + sky) with the paper's Euler baseline
(dτ 0.01 and 0.05), fixed-step RK4 and the adaptive default at several
tolerances, in one process, against a converged reference render; prints and
writes a table (Markdown and JSON) with the machine described.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from .. import DEFAULT_TOLERANCE, load_scene, render
from .metrics import exit_angle_errors, pareto_front, psnr
from .report import machine

PASSES = ["combined", "direction", "status", "evaluations"]
REFERENCE_TOLERANCE = 1e-11


def add_arguments(p: argparse.ArgumentParser) -> None:
    here = Path(__file__).resolve()
    default_scene = next(
        (
            str(c / "examples" / "two_black_holes.json")
            for c in [Path.cwd(), *here.parents]
            if (c / "examples" / "two_black_holes.json").exists()
        ),
        "examples/two_black_holes.json",
    )
    p.add_argument("--scene", default=default_scene, help="scene file (default: the two-hole paper scene)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--out", default="benchmarks", help="folder for the table (Markdown + JSON)")
    p.add_argument("--quick", action="store_true", help="fewer settings (smoke test)")
    p.add_argument("--plot", action="store_true", help="also draw time against error (PNG, Pareto front marked)")
    p.add_argument("--replot", action="store_true", help="only redraw the plot from the folder's JSON")


def plot(meta: dict[str, Any], path: Path) -> None:
    """Render time against PSNR and against mean exit-angle error for every
    setting, Pareto fronts drawn, the default highlighted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = meta["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    colours = {"euler": "tab:red", "rk4": "tab:blue", "adaptive": "tab:green", "neural": "tab:purple"}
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
            ax.scatter(r["seconds"], y, color=colours.get(r["method"], "gray"), s=36, zorder=3)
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
            if any(r["method"] == m for r in rows):
                ax.scatter([], [], color=c, label=m)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(f"Run time against error, {meta['scene']} (disk + sky), every method in one process")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def settings(quick: bool) -> list[tuple[str, dict[str, Any]]]:
    s: list[tuple[str, dict[str, Any]]] = [
        ("euler dτ=0.01 (paper)", {"method": "euler", "step": 0.01}),
        ("euler dτ=0.05", {"method": "euler", "step": 0.05}),
    ]
    rk4 = [0.4, 0.2] if quick else [0.8, 0.4, 0.2, 0.1]
    s += [(f"rk4 h={h}", {"method": "rk4", "step": h}) for h in rk4]
    tols = [1e-4, 1e-6] if quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8]
    s += [
        (
            f"adaptive tol={t:g}" + (" (default)" if t == DEFAULT_TOLERANCE else ""),
            {"method": "adaptive", "tolerance": t},
        )
        for t in tols
    ]
    return s


def run(args: argparse.Namespace) -> int:
    name = Path(args.scene).stem
    if args.replot:
        meta = json.loads((Path(args.out) / f"{name}.json").read_text())
        plot(meta, Path(args.out) / f"{name}.png")
        print(f"wrote {Path(args.out) / (name + '.png')}")
        return 0
    scene = load_scene(args.scene)
    scene["camera"]["width"], scene["camera"]["height"] = args.width, args.height
    print(f"# {name}, {args.width}x{args.height}, 1 ray per pixel; {machine()}")
    ref = render(scene, method="adaptive", tolerance=REFERENCE_TOLERANCE, passes=PASSES)
    check = render(scene, method="adaptive", tolerance=REFERENCE_TOLERANCE * 10, passes=PASSES)
    ref_self = exit_angle_errors(check, ref)
    print(
        f"reference: adaptive tol={REFERENCE_TOLERANCE:g}, {ref.stats['seconds']:.1f} s; "
        f"tol×10 differs by mean {ref_self[0]:.1e} rad, PSNR {psnr(check['combined'], ref['combined']):.1f} dB"
    )
    rows = []
    header = (
        f"{'setting':<28} {'time s':>8} {'rays/s':>10} {'evals/ray':>10} {'mean err rad':>13} {'max err rad':>12} "
        f"{'status diff':>11} {'PSNR dB':>8} {'speed-up':>9}"
    )
    print(header)
    euler_time = None
    for label, kw in settings(args.quick):
        t0 = time.perf_counter()
        out = render(scene, passes=PASSES, **kw)
        wall = time.perf_counter() - t0
        mean_err, max_err, mismatch = exit_angle_errors(out, ref)
        row = {
            "setting": label,
            **kw,
            "seconds": wall,
            "rays_per_second": out.stats["rays"] / wall,
            "evaluations_per_ray": out.stats["evaluations"] / out.stats["rays"],
            "mean_exit_angle_error": mean_err,
            "max_exit_angle_error": max_err,
            "status_mismatch": mismatch,
            "psnr_db": psnr(out["combined"], ref["combined"]),
            "failed_rays": out.stats["failed"],
        }
        if euler_time is None:
            euler_time = wall
        row["speedup_vs_euler_0.01"] = euler_time / wall
        rows.append(row)
        print(
            f"{label:<28} {wall:8.2f} {row['rays_per_second']:10.0f} {row['evaluations_per_ray']:10.0f} "
            f"{mean_err:13.2e} {max_err:12.2e} {mismatch:11.4f} {row['psnr_db']:8.2f} "
            f"{row['speedup_vs_euler_0.01']:9.1f}"
        )
    default = next(r for r in rows if "(default)" in r["setting"])
    verdict = (
        f"default: {default['psnr_db']:.1f} dB (goal ≥ 40), {default['speedup_vs_euler_0.01']:.0f}× faster than "
        f"euler dτ=0.01 (goal ≥ 50)"
    )
    print(verdict)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = {
        "scene": name,
        "width": args.width,
        "height": args.height,
        "machine": machine(),
        "reference_tolerance": REFERENCE_TOLERANCE,
        "reference_seconds": ref.stats["seconds"],
        "reference_self_error_rad": ref_self[0],
        "rows": rows,
        "verdict": verdict,
        "date": time.strftime("%Y-%m-%d"),
    }
    (out_dir / f"{name}.json").write_text(json.dumps(meta, indent=2))
    md = [
        f"# Benchmark: {name}, {args.width}×{args.height}, disk + sky",
        "",
        f"Machine: {meta['machine']}. Date: {meta['date']}. "
        f"Command: `gravlensx bench --width {args.width} --height {args.height}`.",
        "",
        f"Reference: adaptive, tolerance {REFERENCE_TOLERANCE:g} ({ref.stats['seconds']:.1f} s); "
        "the same at ×10 tolerance differs from it by "
        f"{ref_self[0]:.1e} rad on average. "
        "Errors are exit-direction angles over pixels where both rays reached the sky; "
        "'status diff' is the share of pixels whose ray status (sky, captured) differs; "
        "PSNR is of `combined` (clipped to [0, 1]).",
        "",
        "| setting | time (s) | rays/s | evaluations/ray | mean exit-angle error (rad) | max (rad) | status diff "
        "| PSNR (dB) | speed-up vs euler dτ=0.01 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(
            f"| {r['setting']} | {r['seconds']:.2f} | {r['rays_per_second']:.0f} | {r['evaluations_per_ray']:.0f} | "
            f"{r['mean_exit_angle_error']:.2e} | {r['max_exit_angle_error']:.2e} | {r['status_mismatch']:.4f} | "
            f"{r['psnr_db']:.2f} | {r['speedup_vs_euler_0.01']:.1f} |"
        )
    md += ["", verdict, ""]
    if args.plot:
        plot(meta, out_dir / f"{name}.png")
        md += [f"![time against error](./{name}.png)", ""]
    (out_dir / f"{name}.md").write_text("\n".join(md))
    print(f"wrote {out_dir / (name + '.md')} and .json" + (" and .png" if args.plot else ""))
    return 0
