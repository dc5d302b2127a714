"""The published neural figures, reproduced: the `fast` preset trained on the
paper's two-hole scene and rendered at 320×180, as `gravlensx bench-neural`
does for benchmarks/neural.md (the README's row), against a converged
classical reference. Each bar is the published figure less a few dB, so a
change that costs the fields or the trust checks real quality fails here.
Training is seeded and takes about 12 minutes on two CPU cores, once for
the module. Skipped like tests/test_neural.py where the neural module is
not installed and GRAVLENSX_REQUIRE_NEURAL is unset."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

import gravlensx
from gravlensx.tools.metrics import psnr

if os.environ.get("GRAVLENSX_REQUIRE_NEURAL"):
    import gravlensx.neural as gn
else:
    gn = pytest.importorskip("gravlensx.neural")

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
PASSES = ["combined", "sky", "disk", "status"]
#: benchmarks/neural.md, two_black_holes, disk + sky against the converged reference (dB).
PUBLISHED = {
    "neural": 33.88,
    "neural + fallback": 60.04,
    "neural, map": 33.81,
    "neural + fallback, map": 44.61,
    "neural + fallback, lean": 55.27,
}
#: How far below its published figure a render may land (dB).
SLACK_DB = 3.0


@pytest.fixture(scope="module")
def bench():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    camera = dict(scene["camera"], width=320, height=180)
    reference = gravlensx.render(scene, camera, tolerance=1e-10, passes=PASSES, sampling="full")
    fields = gn.train(scene, preset="fast", device="cpu")
    assert fields.complete

    def neural(fallback: bool, sampling: str, trust: str = "strict"):
        return gravlensx.render(
            scene,
            camera,
            method="neural",
            fields=fields,
            fallback=fallback,
            passes=PASSES,
            sampling=sampling,
            trust=trust,
            antialias=False if sampling == "map" else None,
        )

    runs = {
        "neural": neural(False, "full"),
        "neural + fallback": neural(True, "full"),
        "neural, map": neural(False, "map"),
        "neural + fallback, map": neural(True, "map"),
        "neural + fallback, lean": neural(True, "full", "lean"),
    }
    return reference, runs


@pytest.mark.parametrize("name", list(PUBLISHED))
def test_each_neural_render_is_within_a_few_db_of_its_published_figure(bench, name):
    reference, runs = bench
    got = psnr(runs[name]["combined"], reference["combined"])
    assert got >= PUBLISHED[name] - SLACK_DB, f"{name}: {got:.2f} dB, published {PUBLISHED[name]} dB"


def test_the_map_gives_the_full_neural_image_and_the_shadow_is_the_classical_one(bench):
    reference, runs = bench
    # The map interpolates what the networks give: against the full neural
    # render it must be far closer than either is to the reference.
    alone = psnr(runs["neural"]["combined"], reference["combined"])
    assert psnr(runs["neural, map"]["combined"], runs["neural"]["combined"]) >= alone + 10.0
    # Measured: 52.9 dB map against full, 33.9 dB full against the reference.
    # The shadow: captured pixels within 4 % of the classical count alone
    # (measured 814 of 835), and pixel for pixel with fallback, which traces
    # the rays at its edge (measured: no pixel differs).
    captured = int((reference["status"] == 1).sum())
    assert captured > 500
    assert abs(int((runs["neural"]["status"] == 1).sum()) - captured) <= 0.04 * captured
    mismatched = int((runs["neural + fallback"]["status"] != reference["status"]).sum())
    assert mismatched <= 0.001 * reference["status"].size, mismatched


def test_lean_trust_flags_no_more_rays_than_strict_and_costs_accuracy(bench):
    reference, runs = bench
    strict, lean = runs["neural + fallback"], runs["neural + fallback, lean"]
    # Published: strict 13.2 % flagged, lean 12.6 %; strict 60.04 dB, lean 55.27 dB.
    assert lean.stats["flagged"] / lean.stats["traced"] <= strict.stats["flagged"] / strict.stats["traced"]
    assert psnr(lean["combined"], reference["combined"]) < psnr(strict["combined"], reference["combined"])
