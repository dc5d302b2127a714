"""The benchmark and stress command lines, and the Pareto-front helper."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

import gravlensx
from gravlensx import cli
from gravlensx.tools.metrics import pareto_front, psnr, to_srgb

ROOT = Path(__file__).resolve().parent.parent
CLI_DOC = ROOT / "docs" / "cli.md"


def test_pareto_front_keeps_exactly_the_undominated_points():
    pts = [(1.0, 40.0), (2.0, 100.0), (3.0, 90.0), (0.5, 30.0), (2.0, 80.0), (10.0, 150.0)]
    assert pareto_front(pts) == [3, 0, 1, 5]


def test_bench_writes_table_json_and_plot(tmp_path):
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "gravlensx",
            "bench",
            "--width",
            "16",
            "--height",
            "9",
            "--quick",
            "--plot",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    meta = json.loads((tmp_path / "two_black_holes_16x9.json").read_text())
    settings = [r["setting"] for r in meta["rows"]]
    assert settings[0].startswith("euler dτ=0.01") and any("(default)" in s for s in settings)
    for r in meta["rows"]:
        assert r["seconds"] > 0 and r["evaluations_per_ray"] > 0 and r["failed_rays"] == 0
    default = next(r for r in meta["rows"] if "(default)" in r["setting"])
    assert default["psnr_db"] > 40
    # Among the rows that trace every ray, the default integrator sits on the
    # work-against-PSNR Pareto front (at 16×9 the lensing map has nothing to skip).
    # Work is derivative evaluations per ray: at this size the wall-clock times are
    # a few milliseconds each and their order is noise on a shared machine.
    full = [r for r in meta["rows"] if r["sampling"] == "full"]
    front = pareto_front([(r["evaluations_per_ray"], r["psnr_db"]) for r in full])
    assert any(full[i]["setting"].startswith("adaptive tol=1e-06") for i in front)
    assert default["traced_share"] <= 1.0
    assert (tmp_path / "two_black_holes_16x9.png").stat().st_size > 10_000
    assert "| setting |" in (tmp_path / "two_black_holes_16x9.md").read_text()


def test_bench_pairs_marks_the_fastest_pair_that_meets_the_bar(tmp_path):
    args = ["--width", "24", "--height", "14", "--pairs", "--reference-tolerance", "1e-7", "--out", str(tmp_path)]
    run = subprocess.run([sys.executable, "-m", "gravlensx", "bench", *args], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    meta = json.loads((tmp_path / "map_tolerance.json").read_text())
    rows = meta["rows"]
    assert rows[0]["sampling"] == "full" and len(rows) == 13
    for r in rows:
        assert r["meets_bar"] == (r["psnr_db"] >= meta["bar_db"] and r["status_differences"] == 0)
    passing = [r for r in rows[1:] if r["meets_bar"]]
    best = min(passing, key=lambda r: r["seconds"])
    assert best["setting"] in meta["verdict"]
    assert f"| **{best['setting']}** |" in (tmp_path / "map_tolerance.md").read_text()


def test_stress_command_prints_and_writes_its_table(tmp_path):
    # The fast subset itself runs in `cargo test` (rust/core/tests/components.rs); here one
    # cheap case checks the command's table, summary and files.
    run = subprocess.run(
        [sys.executable, "-m", "gravlensx", "stress", "--fast", "--only", "spin a = m exactly", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    reports = json.loads((tmp_path / "stress.json").read_text())
    assert len(reports) >= 1 and all("spin a = m exactly" in r["name"] for r in reports)
    assert all(r["failed"] == 0 and r["non_finite"] == 0 and r["wrong"] == 0 for r in reports)
    assert "no failures, no non-finite values" in run.stdout
    md = (tmp_path / "stress.md").read_text()
    assert "| case |" in md and "spin a = m exactly" in md


def test_to_srgb_is_the_core_transfer_function():
    x = np.array([-1.0, 0.0, 0.0031308, 0.18, 0.5, 1.0, 2.0], dtype=np.float32)
    expected = np.where(
        np.clip(x, 0, 1) <= 0.0031308, 12.92 * np.clip(x, 0, 1), 1.055 * np.power(np.clip(x, 0, 1), 1 / 2.4) - 0.055
    )
    assert np.allclose(to_srgb(x), expected, atol=1e-6)
    assert to_srgb(np.zeros((2, 3, 4))).shape == (2, 3, 4)
    assert abs(psnr(np.zeros((2, 2, 3)), np.full((2, 2, 3), 0.1)) - 20.0) < 1e-9


def _options() -> dict[str, list[str]]:
    """Every subcommand's option strings, from the argparse parser itself."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {
        name: [o for a in p._actions for o in a.option_strings if o not in ("-h", "--help")]
        for name, p in sub.choices.items()
    }


def test_cli_docstring_and_cli_doc_list_every_subcommand_and_flag():
    section = CLI_DOC.read_text(encoding="utf-8")  # the command line's page, linked from the README
    assert section.startswith("# Command line")
    for name, flags in _options().items():
        for text, where in ((cli.__doc__ or "", "cli.py docstring"), (section, "docs/cli.md")):
            assert re.search(rf"gravlensx {re.escape(name)}\b", text), f"{where} lacks `gravlensx {name}`"
            missing = [f for f in flags if not re.search(rf"{re.escape(f)}\b", text)]
            assert not missing, f"{where} lacks {name} flags {missing}"


def test_constants_come_from_the_core():
    assert gravlensx.PASSES[0] == "combined" and len(gravlensx.PASSES) == 11 and "transmittance" in gravlensx.PASSES
    assert gravlensx.PASSES[-1] == "object"
    assert gravlensx._core.METHODS == ("adaptive", "rk4", "euler")
    assert 0 < gravlensx.DEFAULT_TOLERANCE < 1e-3


def test_bench_neural_without_flip_says_what_to_install_before_any_work(monkeypatch, capsys):
    import importlib.util

    from gravlensx.tools import bench_neural

    real = importlib.util.find_spec

    def find_spec(name, *rest):
        return None if name == "flip_evaluator" else real(name, *rest)

    def bench_scene(*_):
        raise AssertionError("work started before the check")

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    monkeypatch.setattr(bench_neural, "bench_scene", bench_scene)
    args = cli.build_parser().parse_args(["bench-neural", "--scenes", "two_black_holes"])
    assert bench_neural.run(args) == 2
    assert "pip install 'gravlensx[bench]'" in capsys.readouterr().err


def test_bench_neural_keeps_the_other_scenes_sections_with_their_own_provenance(monkeypatch, tmp_path):
    # A rerun of one scene (three holes train for long) replaces that scene's
    # section and keeps the others, each saying where and when it was measured.
    from gravlensx.tools import bench_neural

    old = json.loads((ROOT / "benchmarks" / "neural.json").read_text(encoding="utf-8"))
    assert [r["scene"] for r in old] == ["two_black_holes", "three_black_holes"]
    out = tmp_path / "neural"
    out.with_suffix(".json").write_text(json.dumps(old), encoding="utf-8")
    rerun = dict(old[0], measured={"machine": "test machine", "date": "2026-01-02", "commit": "abc1234"})
    monkeypatch.setattr(bench_neural, "bench_scene", lambda name, args: dict(rerun, scene=name))
    argv = ["bench-neural", "--scenes", "two_black_holes", "--out", str(out), "--keep-other-scenes"]
    assert bench_neural.run(cli.build_parser().parse_args(argv)) == 0
    new = json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))
    assert [r["scene"] for r in new] == ["two_black_holes", "three_black_holes"]
    assert new[0]["measured"]["commit"] == "abc1234" and new[1] == old[1]
    md = out.with_suffix(".md").read_text(encoding="utf-8")
    assert "Measured on 2026-01-02 at commit abc1234, test machine." in md
    assert f"Measured on {old[1]['measured']['date']} at commit {old[1]['measured']['commit']}" in md
    # Without the flag only the scenes run are written.
    assert bench_neural.run(cli.build_parser().parse_args(argv[:-1])) == 0
    assert [r["scene"] for r in json.loads(out.with_suffix(".json").read_text(encoding="utf-8"))] == ["two_black_holes"]
    # A fresh run names its own machine, date and commit.
    assert set(bench_neural.provenance()) == {"machine", "date", "commit"}
