"""The benchmark and stress command lines, and the Pareto-front helper."""

from __future__ import annotations

import json
import subprocess
import sys

from gravlensx.bench import pareto_front


def test_pareto_front_keeps_exactly_the_undominated_points():
    pts = [(1.0, 40.0), (2.0, 100.0), (3.0, 90.0), (0.5, 30.0), (2.0, 80.0), (10.0, 150.0)]
    assert pareto_front(pts) == [3, 0, 1, 5]


def test_bench_writes_table_json_and_plot(tmp_path):
    run = subprocess.run([sys.executable, "-m", "gravlensx", "bench", "--width", "16", "--height", "9", "--quick", "--plot",
                          "--out", str(tmp_path)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    meta = json.loads((tmp_path / "two_black_holes.json").read_text())
    settings = [r["setting"] for r in meta["rows"]]
    assert settings[0].startswith("euler dτ=0.01") and any("(default)" in s for s in settings)
    for r in meta["rows"]:
        assert r["seconds"] > 0 and r["evaluations_per_ray"] > 0 and r["failed_rays"] == 0
    default = next(r for r in meta["rows"] if "(default)" in r["setting"])
    assert default["psnr_db"] > 40
    # The default sits on the time-against-PSNR Pareto front.
    front = pareto_front([(r["seconds"], r["psnr_db"]) for r in meta["rows"]])
    assert meta["rows"].index(default) in front
    assert (tmp_path / "two_black_holes.png").stat().st_size > 10_000
    assert "| setting |" in (tmp_path / "two_black_holes.md").read_text()


def test_stress_fast_subset_prints_every_case(tmp_path):
    run = subprocess.run([sys.executable, "-m", "gravlensx", "stress", "--fast", "--out", str(tmp_path)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    reports = json.loads((tmp_path / "stress.json").read_text())
    assert len(reports) >= 18
    assert all(r["failed"] == 0 and r["non_finite"] == 0 and r["wrong"] == 0 for r in reports)
    assert "no failures, no non-finite values" in run.stdout
    for needle in ["spin a = m exactly", "camera inside the ergosphere", "photon sphere graze", "thread counts"]:
        assert needle in run.stdout
