"""``gravlensx stress``: the numerical stress suite, as a table.

Each case prints rays traced, failed rays, non-finite values (must be 0), rays
contradicting an analytic expectation, chaotic rays (exit changes by O(1)
under a 1e-12 perturbation: honest physics near critical curves), the most
steps any ray took, time, and invariant drifts.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from .. import _core
from . import stress_neural
from .report import machine, markdown_table, text_header, text_row

COLUMNS = [
    ("case", 40),
    ("rays", 7),
    ("failed", 6),
    ("non-finite", 10),
    ("wrong", 5),
    ("chaotic", 7),
    ("max steps", 9),
    ("time s", 7),
    ("null drift", 10),
    ("E drift", 9),
    ("Lz drift", 9),
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fast", action="store_true", help="only the fast subset (what the tests run)")
    p.add_argument("--only", help="run cases whose name contains this text")
    p.add_argument("--out", help="write the table (Markdown) and JSON into this folder")
    p.add_argument("--neural", action="store_true", help="the neural fields' cases instead (needs gravlensx.neural)")
    p.add_argument("--examples", default="examples", help="folder of the example scenes (--neural)")


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.1e}"
    return str(v)


def row(r: dict[str, Any]) -> list[str]:
    return [
        r["name"],
        str(r["rays"]),
        str(r["failed"]),
        str(r["non_finite"]),
        str(r["wrong"]),
        str(r["chaotic"]),
        str(r["max_steps"]),
        f"{r['seconds']:.2f}",
        _fmt(r["null_drift"]),
        _fmt(r["energy_drift"]),
        _fmt(r["lz_drift"]),
    ]


def note(r: dict[str, Any]) -> str:
    """The case's note, with the determinism and memory checks where it has them."""
    extra = [r["note"]]
    if r["identical"] is not None:
        extra.append("bit-identical across thread counts and runs: " + ("yes" if r["identical"] else "NO"))
    if r["peak_band_bytes"] is not None:
        extra.append(f"peak sample memory {r['peak_band_bytes'] / 2**20:.1f} MiB")
    return "; ".join(extra)


def run(args: argparse.Namespace) -> int:
    if args.neural:
        return stress_neural.run(fast=args.fast, only=args.only, out=args.out, examples=args.examples)
    print(text_header(COLUMNS))

    def show(r: dict[str, Any]) -> None:
        print(text_row(row(r), COLUMNS), flush=True)
        print(f"    {note(r)}")

    reports = _core.stress(fast=args.fast, only=args.only, on_case=show)
    bad = [r["name"] for r in reports if r["failed"] or r["non_finite"] or r["wrong"] or r["identical"] is False]
    print(
        f"{len(reports)} cases, {sum(r['rays'] for r in reports)} rays; "
        + (f"problems in: {', '.join(bad)}" if bad else "no failures, no non-finite values")
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "stress.json").write_text(json.dumps(reports, indent=2))
        lines = [
            f"# Stress suite ({'fast subset' if args.fast else 'all cases'})",
            "",
            f"Machine: {machine()}. Date: {time.strftime('%Y-%m-%d')}. "
            f"Command: `gravlensx stress{' --fast' if args.fast else ''}`. "
            "Default adaptive integrator unless a case says otherwise. "
            "Drifts: null constraint |H|/|p|², energy and L_z "
            "(single holes) relative to the momentum's size; chaotic: exit changes by O(1) under a 1e-12 perturbation.",
            "",
        ]
        lines += markdown_table([n for n, _ in COLUMNS] + ["note"], [row(r) + [note(r)] for r in reports])
        (out / "stress.md").write_text("\n".join(lines) + "\n")
        print(f"wrote {out / 'stress.md'}")
    return 1 if bad else 0
