"""``gravlensx bench-neural``: neural fields against the classical tracer, in
the paper's table layout (disk + sky, sky only, disk only): PSNR, SSIM and
FLIP against a converged classical reference and against the paper's Euler
baseline (dτ 0.01), training time and compute, and render times of neural
(with and without fallback), euler and adaptive at equal resolution, all in
one process on the same machine."""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .. import SceneError, _optional, load_scene, render, save_image
from .metrics import COLUMNS, image_metrics, psnr
from .report import provenance

# The paper's training cost (GravLensX, Sun et al., ICCV 2025): per near field
# about 13.8 GPU-hours and for the far field 33.5, on RTX 3090s (35.6 TFLOP/s
# fp32 peak); and its PSNR against its Euler baseline (dτ 0.01).
PAPER_GPU_HOURS = {"two_black_holes": 2 * 13.8 + 33.5, "three_black_holes": 3 * 13.8 + 33.5}
RTX3090_PEAK_FLOPS = 35.6e12
PAPER_PSNR_VS_EULER = {
    "two_black_holes": {"disk + sky": 19.47, "sky only": 24.65, "disk only": 20.12},
    "three_black_holes": {"disk + sky": 20.52, "sky only": 24.98, "disk only": 21.70},
}
# Scales of the trust thresholds in the calibration table (1 = the defaults).
TRUST_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)
# Settings the calibration keeps at their defaults: the spot checks' tile
# size sets their density (cost), not a tolerance.
TRUST_FIXED = ("spot_spacing",)
# (coarse, fine) network samples per segment of the comparison renders:
# more than the fast preset's 6 and 4.
MANY_SEGMENT_SAMPLES = (16, 10)
# The checks each ray makes of itself (the spot checks compare with the classical tracer).
SELF_CHECKS = ("invariant_tolerance", "speed_tolerance", "critical_band", "flow_tolerance")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenes", nargs="+", default=["two_black_holes", "three_black_holes"])
    p.add_argument("--examples", default="examples", help="folder of the scene files (<scene>.json)")
    p.add_argument("--preset", default="fast", help="paper, fast or test (gravlensx.neural.PRESETS)")
    p.add_argument("--device", default="auto")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=180)
    p.add_argument("--out", default="benchmarks/neural", help="output stem (.md, .json, _<scene>.png)")
    p.add_argument("--fields-dir", default="build/fields", help="where trained fields are kept and reused")
    p.add_argument(
        "--keep-other-scenes",
        action="store_true",
        help="keep the sections of scenes not run from the existing <out>.json (each section names its own run)",
    )


# A region's row of the report; shared_with names the region whose network it uses.
REGION_KEYS = ("region", "position_rms", "velocity_rms", "data_seconds", "train_seconds", "shared_with")


def spot_trust_cases(defaults: dict[str, float]) -> list[tuple[str, dict[str, float]]]:
    """Trust settings that scale the self-checks (or turn them off) and keep
    or move the spot checks' tolerance (in pixels): (label, settings)."""
    inf = float("inf")

    def scaled(k: float) -> dict[str, float]:
        return {**defaults, **{s: defaults[s] * k for s in SELF_CHECKS}}

    off = {**defaults, "invariant_tolerance": inf, "speed_tolerance": inf, "flow_tolerance": inf, "critical_band": 0.0}
    return [
        ("self-checks ×2", scaled(2.0)),
        ("self-checks ×4", scaled(4.0)),
        ("self-checks off", off),
        ("self-checks ×4, spot tolerance 0.5 px", {**scaled(4.0), "spot_tolerance": 0.5}),
        ("self-checks ×4, spot tolerance 2 px", {**scaled(4.0), "spot_tolerance": 2.0}),
    ]


def bench_scene(name: str, args: argparse.Namespace) -> dict[str, Any]:
    neural = _optional.neural()
    scene = load_scene(Path(args.examples) / f"{name}.json")
    cam = dict(scene["camera"], width=args.width, height=args.height)
    passes = ["combined", "sky", "disk", "status"]
    print(f"[{name}] reference (adaptive tol 1e-10) …", flush=True)
    ref = render(scene, cam, tolerance=1e-10, passes=passes, sampling="full")
    print(f"[{name}] adaptive (default tol) and euler dτ 0.01 (paper baseline) …", flush=True)
    adaptive = render(scene, cam, passes=passes, sampling="full")
    adaptive_map = render(scene, cam, passes=passes)
    euler = render(scene, cam, method="euler", step=0.01, passes=passes, sampling="full")
    fields_path = Path(args.fields_dir) / f"{name}.{args.preset}{neural.FILE_SUFFIX}"
    fields = None
    if fields_path.exists():
        fields = neural.load(fields_path, device=args.device)
        # Kept fields serve only if trained for this scene with the preset as it is now.
        if not fields.matches(scene) or fields.hash != neural.spacetime_hash(scene, args.preset):
            fields = None
    if fields is None:
        print(f"[{name}] training the {args.preset} preset …", flush=True)
        last = [0.0]

        def progress(s: dict) -> None:
            if time.time() - last[0] > 30:
                last[0] = time.time()
                print(
                    f"    {s['phase']}: {100 * s['fraction']:.0f}%, loss {s['loss']:.4g}, "
                    f"{s['rays_per_second']:,.0f} rays/s, ETA {s['eta_seconds']:.0f} s",
                    flush=True,
                )

        fields = neural.train(scene, preset=args.preset, device=args.device, progress=progress)
        fields_path.parent.mkdir(parents=True, exist_ok=True)
        fields.save(fields_path)
    rec = fields.record
    runs = {}
    many = MANY_SEGMENT_SAMPLES
    for label, fb, sampling, preset, segment_samples in (
        ("neural", False, "full", "strict", None),
        ("neural + fallback", True, "full", "strict", None),
        ("neural, map", False, "map", "strict", None),
        ("neural + fallback, map", True, "map", "strict", None),
        # The preset that traces fewer rays classically, for less accuracy.
        ("neural + fallback, lean", True, "full", "lean", None),
        ("neural + fallback, lean, map", True, "map", "lean", None),
        # More network samples per segment than the preset's.
        (f"neural, {many[0]}+{many[1]} samples", False, "full", "strict", many),
        (f"neural + fallback, map, {many[0]}+{many[1]} samples", True, "map", "strict", many),
    ):
        t = time.perf_counter()
        out = render(
            scene,
            cam,
            method="neural",
            fields=fields,
            fallback=fb,
            passes=passes,
            sampling=sampling,
            trust=preset,
            segment_samples=segment_samples,
            # Point sampled, as the reference is: the map's interpolation alone.
            antialias=False if sampling == "map" else None,
        )
        out.stats["seconds"] = time.perf_counter() - t
        runs[label] = out
    # Calibration: the trust thresholds scaled together (the spot tile size
    # kept), flagged share against the quality that fallback then gives (and its time).
    calibration: list[dict[str, Any]] = []
    defaults = neural.trust_defaults()
    for scale in TRUST_SCALES:
        trust = {k: v if k in TRUST_FIXED else v * scale for k, v in defaults.items()}
        if scale == 1.0:  # the defaults: the fallback render above
            out = runs["neural + fallback"]
        else:
            t = time.perf_counter()
            out = render(
                scene, cam, method="neural", fields=fields, fallback=True, passes=passes, trust=trust, sampling="full"
            )
            out.stats["seconds"] = time.perf_counter() - t
        calibration.append(
            {
                "scale": scale,
                "trust": trust,
                "flagged_share": out.stats["flagged"] / out.stats["traced"],
                "psnr": {col: psnr(out[p], ref[p]) for col, p in COLUMNS.items()},
                "seconds": out.stats["seconds"],
            }
        )
        print(
            f"    trust ×{scale}: {100 * calibration[-1]['flagged_share']:.1f} % flagged, "
            f"{calibration[-1]['psnr']['disk + sky']:.2f} dB",
            flush=True,
        )
    # The same trade with the spot checks kept at their defaults: which share
    # of the flagging is the self-checks' (conservation, speed, critical
    # band, flow), and what the spot checks alone hold up.
    spot_calibration: list[dict[str, Any]] = []
    for label, trust in spot_trust_cases(defaults):
        t = time.perf_counter()
        out = render(
            scene, cam, method="neural", fields=fields, fallback=True, passes=passes, trust=trust, sampling="full"
        )
        spot_calibration.append(
            {
                "setting": label,
                "trust": trust,
                "flagged_share": out.stats["flagged"] / out.stats["traced"],
                "flagged_spot_share": out.stats["flagged_spot"] / out.stats["traced"],
                "psnr": {col: psnr(out[p], ref[p]) for col, p in COLUMNS.items()},
                "seconds": time.perf_counter() - t,
            }
        )
        print(
            f"    {label}: {100 * spot_calibration[-1]['flagged_share']:.1f} % flagged, "
            f"{spot_calibration[-1]['psnr']['disk + sky']:.2f} dB",
            flush=True,
        )
    timings = {
        "adaptive": adaptive.stats["seconds"],
        "adaptive, map": adaptive_map.stats["seconds"],
        "euler dτ=0.01": euler.stats["seconds"],
    }
    timings.update({k: v.stats["seconds"] for k, v in runs.items()})
    flops = sum(r["train_flops"] for r in rec["regions"])
    paper_flops = PAPER_GPU_HOURS[name] * 3600 * RTX3090_PEAK_FLOPS
    result = {
        "scene": name,
        # Taken before the first scene wrote its image, so every scene names the commit run.
        "measured": getattr(args, "measured", None) or provenance(),
        "resolution": [args.width, args.height],
        "preset": args.preset,
        "device": rec["device"],
        "train_seconds": rec["seconds"],
        "train_flops": flops,
        "paper_gpu_hours": PAPER_GPU_HOURS[name],
        "paper_flops_at_peak": paper_flops,
        "flagged_share": runs["neural + fallback"].stats["flagged"] / runs["neural + fallback"].stats["traced"],
        # Per trust preset (full sampling): flagged rays and spot checks, shares of the rays.
        "classical_shares": {
            preset: {
                "flagged": runs[label].stats["flagged"] / runs[label].stats["traced"],
                "spot_checks": runs[label].stats["spot_checks"] / runs[label].stats["traced"],
            }
            for preset, label in (("strict", "neural + fallback"), ("lean", "neural + fallback, lean"))
        },
        # Where the neural renders' time goes (seconds summed over threads).
        "breakdown": {
            k: {
                s: v.stats[s]
                for s in (
                    "traced",
                    "flagged",
                    "spot_checks",
                    "classical_direct",
                    "network_samples",
                    "network_seconds",
                    "march_seconds",
                    "fallback_seconds",
                )
            }
            for k, v in runs.items()
        },
        "flagged": {k: v for k, v in runs["neural"].stats.items() if k.startswith("flagged")},
        "regions": [{k: r.get(k) for k in REGION_KEYS} for r in rec["regions"]],
        "timings": timings,
        "vs_reference": {k: image_metrics(v, ref) for k, v in list(runs.items()) + [("euler dτ=0.01", euler)]},
        "vs_euler": {k: image_metrics(v, euler) for k, v in runs.items()},
        "calibration": calibration,
        "spot_calibration": spot_calibration,
    }
    strip = np.concatenate(
        [ref["combined"][..., :3], runs["neural"]["combined"][..., :3], runs["neural + fallback"]["combined"][..., :3]],
        axis=1,
    )
    save_image(f"{args.out}_{name}.png", strip)
    return result


def _calibration_row(first: list[str], c: dict[str, Any]) -> str:
    """A calibration table's row: its first cells, then PSNR per column and the render time."""
    cells = [*first, *(f"{v:.2f}" for v in c["psnr"].values()), f"{c['seconds']:.1f}"]
    return "| " + " | ".join(cells) + " |"


def write_markdown(results: list[dict], path: Path) -> None:
    lines = [
        "# Neural fields against the classical tracer",
        "",
        "Written by `gravlensx bench-neural` (python/gravlensx/tools/bench_neural.py); every number in a section",
        "comes from one process, on the machine the section names.",
        "",
    ]
    for r in results:
        w, h = r["resolution"]
        lines += [f"## {r['scene']} ({w}×{h}, preset `{r['preset']}`, device {r['device']})", ""]
        m = r.get("measured", {})
        lines += [f"Measured on {m.get('date', '?')} at commit {m.get('commit', '?')}, {m.get('machine', '?')}.", ""]
        lines += [
            f"![reference | neural | neural + fallback](neural_{r['scene']}.png)",
            "",
            "*Left: converged classical reference; middle: neural fields alone; "
            "right: with classical fallback for flagged rays.*",
            "",
        ]
        ratio = r["paper_flops_at_peak"] / max(r["train_flops"], 1.0)
        lines += [
            f"Training: {r['train_seconds'] / 60:.1f} min on {r['device']}, {r['train_flops']:.3g} FLOP "
            f"(paper: {r['paper_gpu_hours']:.1f} GPU-hours on RTX 3090s, "
            f"≤ {r['paper_flops_at_peak']:.3g} FLOP at peak: "
            f"{ratio:,.0f}× ours; {r['paper_gpu_hours'] * 60 / (r['train_seconds'] / 60):,.0f}× our wall-clock).",
            "",
        ]
        lines += ["| region | position RMS (M) | velocity RMS | data s | train s |", "|---|---|---|---|---|"]
        for g in r["regions"]:
            # A region whose network another trained: its own rays' errors, no training of its own.
            shared = g.get("shared_with")
            train = f"(in {shared})" if shared else f"{g['train_seconds']:.1f}"
            lines.append(
                f"| {g['region']} | {g['position_rms']:.3f} | {g['velocity_rms']:.4f} | {g['data_seconds']:.1f} "
                f"| {train} |"
            )
        lines += ["", f"Flagged by the trust checks: {100 * r['flagged_share']:.1f} % of rays ({r['flagged']}).", ""]
        if r.get("classical_shares"):
            by_preset = "; ".join(
                f"`{p}` {100 * c['flagged']:.1f} % flagged + {100 * c['spot_checks']:.1f} % spot checks"
                for p, c in r["classical_shares"].items()
            )
            lines += [
                f"Rays traced classically with fallback, by trust preset (every sample marched): {by_preset}.",
                "",
            ]
        for title, table, ref_name in (
            ("against the converged reference", r["vs_reference"], "reference"),
            ("against the Euler baseline (the paper's comparison)", r["vs_euler"], "euler"),
        ):
            lines += [
                f"PSNR (dB) / SSIM / FLIP {title}:",
                "",
                "| render | disk + sky | sky only | disk only |",
                "|---|---|---|---|",
            ]
            for label, cols in table.items():
                cells = [f"{c['psnr']:.2f} / {c['ssim']:.3f} / {c['flip']:.3f}" for c in cols.values()]
                lines.append(f"| {label} | " + " | ".join(cells) + " |")
            if ref_name == "euler":
                p = PAPER_PSNR_VS_EULER[r["scene"]]
                lines.append("| paper (PSNR only) | " + " | ".join(f"{v:.2f}" for v in p.values()) + " |")
            lines.append("")
        lines += [
            "Trust calibration (all thresholds scaled together, the spot tile size kept; PSNR against the "
            "reference, with fallback):",
            "",
            "| thresholds | flagged | disk + sky | sky only | disk only | render s |",
            "|---|---|---|---|---|---|",
        ]
        for c in r["calibration"]:
            lines.append(_calibration_row([f"×{c['scale']:g}", f"{100 * c['flagged_share']:.1f} %"], c))
        if r.get("spot_calibration"):
            lines += [
                "",
                "The same with the spot checks at their defaults (tolerance 1 px, tiles of 4 px) unless named; "
                "*spot* is the share the spot checks flagged:",
                "",
                "| setting | flagged | spot | disk + sky | sky only | disk only | render s |",
                "|---|---|---|---|---|---|---|",
            ]
            for c in r["spot_calibration"]:
                shares = [f"{100 * c['flagged_share']:.1f} %", f"{100 * c['flagged_spot_share']:.1f} %"]
                lines.append(_calibration_row([c["setting"], *shares], c))
        names = list(r["timings"])
        lines += [
            "",
            "Render time at this resolution (s; adaptive and neural trace every sample unless marked map):",
            "",
            "| " + " | ".join(names) + " |",
            "|" + "---|" * len(names),
            "| " + " | ".join(f"{r['timings'][k]:.2f}" for k in names) + " |",
            "",
            "Where the neural renders' time goes (seconds summed over both threads). Rays traced: the "
            "map's nodes or every sample; with fallback the flagged ones, the spot checks and (through the "
            "map) the rays between flagged corners, *at once*, are traced classically, the last without "
            "the network:",
            "",
            "| render | rays traced | flagged / spot checks / at once | network samples "
            "| network s | march s (network included) | fallback s |",
            "|---|---|---|---|---|---|---|",
        ]
        for k, b in r["breakdown"].items():
            classical = " / ".join(str(b.get(s, 0)) for s in ("flagged", "spot_checks", "classical_direct"))
            lines.append(
                f"| {k} | {b['traced']} | {classical} | {b['network_samples']:,} | {b['network_seconds']:.2f} "
                f"| {b['march_seconds']:.2f} | {b['fallback_seconds']:.2f} |"
            )
        lines.append("")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    # FLIP is computed last, after minutes of training and rendering: check first.
    if importlib.util.find_spec("flip_evaluator") is None:
        print(
            "error: bench-neural needs the flip-evaluator package (NVIDIA FLIP): "
            "pip install 'gravlensx[bench]' (or: pip install flip-evaluator)",
            file=sys.stderr,
        )
        return 2
    neural = _optional.neural()
    if args.preset not in neural.PRESETS:
        raise SceneError("preset", f"must be one of {', '.join(neural.PRESETS)}, got {args.preset!r}")
    out = Path(args.out)
    old: list[dict] = []
    if args.keep_other_scenes and out.with_suffix(".json").exists():
        old = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    args.measured = provenance()
    fresh = {s: bench_scene(s, args) for s in args.scenes}
    # The old sections in their order, the scenes run replacing theirs; new scenes last.
    results = [fresh.pop(r["scene"], r) for r in old] + list(fresh.values())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(results, indent=1), encoding="utf-8")
    write_markdown(results, out.with_suffix(".md"))
    print(out.with_suffix(".md").read_text(encoding="utf-8"))
    return 0
