"""``gravlensx stress --neural``: neural fields where they are most likely to
break, each case trained with the ``test`` preset (seconds) and rendered
alone and with fallback against the classical render.

Per case: rays, failed rays of the fields alone (status 2), non-finite pixel
values (must be 0), the share the trust checks flagged, PSNR of the fields
alone and with fallback against the classical render, and "worse": 1 when
fallback made the image further from the classical one (must be 0: flagged
pixels are replaced by classical ones, so it can only get closer).
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import _optional, load_scene, render
from .metrics import psnr
from .report import machine, markdown_table, text_header, text_row

COLUMNS = [
    ("case", 44),
    ("rays", 6),
    ("failed", 6),
    ("non-finite", 10),
    ("flagged", 8),
    ("PSNR alone", 10),
    ("PSNR fallback", 13),
    ("worse", 5),
    ("time s", 6),
]


def _two_holes(examples: Path) -> dict:
    path = examples / "two_black_holes.json"
    if not path.exists():
        raise ValueError(
            f"examples: {path} not found (the neural stress cases use the repository's examples; see --examples)"
        )
    return load_scene(path)


def _single(spin: float, sky: float = 100.0) -> dict:
    """One hole at the origin with a disk (needs no example file)."""
    return {
        "black_holes": [
            {
                "position": [0, 0, 0],
                "mass": 1.0,
                "spin": [0, 0, spin],
                "capture_radius": 1.6,
                "disk": {"inner_radius": 3, "outer_radius": 12},
            }
        ],
        "sky": {"radius": sky, "center": [0, 0, 0]},
        "camera": {
            "position": [0, 40, 3],
            "look_at": [0, 0, 0],
            "up": [0, 0, 1],
            "vfov_deg": 40,
            "width": 48,
            "height": 27,
        },
    }


def _with_camera(scene: dict, **camera: Any) -> dict:
    s = copy.deepcopy(scene)
    s["camera"] = {**s["camera"], **camera}
    if s["camera"].get("type") == "equirectangular":
        s["camera"].pop("vfov_deg", None)  # a panorama sees the full sphere: no field of view
    return s


# (name, scene builder from the examples folder, camera size, note, in the fast subset)
CASES: list[tuple[str, Callable[[Path], dict], tuple[int, int], str, bool]] = [
    ("two holes, paper camera", _two_holes, (64, 36), "the fields' home ground", True),
    (
        "two holes, camera inside a near field",
        lambda ex: _with_camera(_two_holes(ex), position=[-30, 12, 2], look_at=[-30, 0, 0]),
        (48, 32),
        "rays start in a near region",
        True,
    ),
    (
        "two holes, camera at the sky's edge",
        lambda ex: _with_camera(_two_holes(ex), position=[0, 97, 10]),
        (48, 27),
        "far segments of ~130 M straight into the balls",
        False,
    ),
    (
        "two holes, panorama from the origin",
        lambda ex: _with_camera(_two_holes(ex), position=[0, 0, 0], look_at=[0, -1, 0], type="equirectangular"),
        (64, 32),
        "every direction, rays leaving straight for the sky",
        True,
    ),
    (
        "two holes, looking at a hole's centre",
        lambda ex: _with_camera(_two_holes(ex), position=[-30, 50, 0], look_at=[-30, 0, 0], vfov_deg=8),
        (32, 32),
        "most rays captured",
        False,
    ),
    (
        "single Kerr a = 0.999, disk in its plane",
        lambda ex: _with_camera(_single(0.999), position=[0, 40, 0.0]),
        (48, 27),
        "camera in the disk plane of a near-extremal hole",
        True,
    ),
    ("single Kerr a = −0.999 (spin flipped)", lambda ex: _single(-0.999), (48, 27), "retrograde disk side", False),
    (
        "single hole, sky just outside its near field",
        lambda ex: _with_camera(_single(0.5, sky=24.0), position=[0, 22, 2]),
        (48, 27),
        "near radius capped by the sky sphere",
        False,
    ),
]


def run_case(name: str, scene: dict, size: tuple[int, int], note: str, cache: dict) -> dict[str, Any]:
    """One case; `cache` keeps trained fields by spacetime hash across cases."""
    neural = _optional.neural()
    cam = dict(scene["camera"], width=size[0], height=size[1])
    t = time.perf_counter()
    key = neural.spacetime_hash(scene, "test")
    if key not in cache:
        cache[key] = neural.train(scene, preset="test", device="cpu")
    fields = cache[key]
    passes = ["combined", "status"]
    classical = render(scene, cam, passes=passes, sampling="full")
    alone = render(scene, cam, method="neural", fields=fields, fallback=False, passes=passes)
    fixed = render(scene, cam, method="neural", fields=fields, fallback=True, passes=passes)
    p_alone, p_fixed = psnr(alone["combined"], classical["combined"]), psnr(fixed["combined"], classical["combined"])
    return {
        "name": name,
        "note": note,
        "rays": int(alone.stats["rays"]),
        "failed": int(np.sum(alone["status"] == 2)),
        "non_finite": int(sum(np.sum(~np.isfinite(r["combined"])) for r in (alone, fixed))),
        "flagged_share": alone.stats["flagged"] / max(alone.stats["traced"], 1),
        "psnr_alone": p_alone,
        "psnr_fallback": p_fixed,
        "worse": int(p_fixed < p_alone - 1e-9),
        "seconds": time.perf_counter() - t,
    }


def row(r: dict[str, Any]) -> list[str]:
    return [
        r["name"],
        str(r["rays"]),
        str(r["failed"]),
        str(r["non_finite"]),
        f"{100 * r['flagged_share']:.1f} %",
        f"{r['psnr_alone']:.1f}",
        f"{r['psnr_fallback']:.1f}",
        str(r["worse"]),
        f"{r['seconds']:.1f}",
    ]


def run(fast: bool = False, only: str | None = None, out: str | None = None, examples: str = "examples") -> int:
    """Run the cases, print the table; 1 if any case has non-finite values or got worse with fallback."""
    print(text_header(COLUMNS))
    cache: dict = {}
    reports = []
    for name, build, size, note, in_fast in CASES:
        if (fast and not in_fast) or (only and only not in name):
            continue
        r = run_case(name, build(Path(examples)), size, note, cache)
        reports.append(r)
        print(text_row(row(r), COLUMNS) + f"  ({note})", flush=True)
    bad = [r["name"] for r in reports if r["non_finite"] or r["worse"]]
    print(
        f"{len(reports)} neural cases; "
        + (f"problems in: {', '.join(bad)}" if bad else "no non-finite values, fallback never worse")
    )
    if out:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "stress_neural.json").write_text(json.dumps(reports, indent=2))
        lines = [
            "# Neural stress cases (`gravlensx stress --neural`)",
            "",
            f"Machine: {machine()}. Fields trained per case with the `test` preset on the CPU; PSNR against the "
            "classical render of the same camera. Failed: status 2 from the fields alone (fallback traces them).",
            "",
        ]
        lines += markdown_table([n for n, _ in COLUMNS] + ["note"], [row(r) + [r["note"]] for r in reports])
        (folder / "stress_neural.md").write_text("\n".join(lines) + "\n")
        print(f"wrote {folder / 'stress_neural.md'}")
    return 1 if bad else 0
