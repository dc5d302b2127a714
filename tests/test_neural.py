"""Neural fields from Python: the test preset trains in seconds and renders
close to the classical image; hashing, save/load, damaged files, fallback,
cancel and bad input. Skipped only where the neural module is not installed
and GRAVLENSX_REQUIRE_NEURAL is unset (scripts/test.sh, the README's test command, sets it)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import gravlensx

if os.environ.get("GRAVLENSX_REQUIRE_NEURAL"):
    import gravlensx.neural as gn
else:
    gn = pytest.importorskip("gravlensx.neural")

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    a = np.clip(a[..., :3], 0, 1)
    b = np.clip(b[..., :3], 0, 1)
    return float(10 * np.log10(1.0 / max(np.mean((a - b) ** 2), 1e-20)))


@pytest.fixture(scope="module")
def scene():
    return gravlensx.load_scene(EXAMPLES / "two_black_holes.json")


@pytest.fixture(scope="module")
def fields(scene):
    seen: list[dict[str, Any]] = []
    f = gn.train(scene, preset="test", device="cpu", progress=seen.append)
    assert f.complete
    assert seen and {"phase", "fraction", "loss", "rays_per_second", "samples_per_second", "eta_seconds"} <= set(
        seen[-1]
    )
    trained = [s for s in seen if s["phase"].startswith("training") and s["rays_per_second"] > 0]
    assert trained and all(s["samples_per_second"] > s["rays_per_second"] for s in trained)
    return f


def small(scene, w=64, h=36):
    return dict(scene["camera"], width=w, height=h)


def test_test_preset_reaches_its_stated_psnr_and_fallback_never_hurts(scene, fields):
    cam = small(scene)
    passes = ["combined", "status", "direction"]
    ref = gravlensx.render(scene, cam, passes=passes, sampling="full")
    kw: dict[str, Any] = dict(method="neural", fields=fields, passes=passes, sampling="full")
    plain = gravlensx.render(scene, cam, fallback=False, **kw)
    fixed = gravlensx.render(scene, cam, **kw)
    p_plain, p_fixed = psnr(plain["combined"], ref["combined"]), psnr(fixed["combined"], ref["combined"])
    # Stated in docs/neural_fields.md (Presets): the test preset alone ≥ 13 dB; with fallback ≥ 20 dB.
    assert p_plain >= 13.0, p_plain
    assert p_fixed >= 20.0 and p_fixed >= p_plain, (p_plain, p_fixed)
    st = fixed.stats
    assert st["method"] == "neural" and 0 < st["flagged"] < st["rays"]
    assert (
        st["flagged"]
        == st["flagged_conservation"]
        + st["flagged_speed"]
        + st["flagged_critical"]
        + st["flagged_budget"]
        + st["flagged_flow"]
        + st["flagged_spot"]
    )
    assert 0 < st["spot_checks"] < st["traced"]
    # Under fallback a flagged ray's march stops at its flag (it is traced
    # classically whatever its network record says).
    assert st["network_samples"] < plain.stats["network_samples"]
    # Flagged pixels are exactly the classical ones; the rest are neural, or
    # neural sky exits turned by their spots' measured error (at most
    # SPOT_CORRECTION_LIMIT = 8 spot tolerances, in pixels of this view).
    same_as_ref = np.all(fixed["combined"] == ref["combined"], axis=-1)
    same_as_plain = np.all(fixed["combined"] == plain["combined"], axis=-1)
    sky = (fixed["status"][..., 0] == 0) & (plain["status"][..., 0] == 0)
    a, b = fixed["direction"].astype(np.float64), plain["direction"].astype(np.float64)
    turn = 2 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=-1) / 2, 0, 1))
    pixel = 2 * np.tan(np.radians(cam["vfov_deg"]) / 2) / cam["height"]  # the largest: the centre's
    corrected = sky & (turn <= 8 * gn.trust_defaults()["spot_tolerance"] * pixel * 1.01)
    assert np.all(same_as_ref | same_as_plain | corrected)
    assert np.mean(corrected & ~same_as_plain) > 0
    assert np.isfinite(fixed["combined"]).all() and np.isfinite(plain["combined"]).all()
    assert set(np.unique(plain["status"])) <= {0.0, 1.0, 2.0}
    # Far-field rays reach the sky instead of creeping towards it (36 % failed
    # before the straight last stretch) or bouncing between the balls after
    # an exit found a hair outside the sky sphere (5 % with the fast preset).
    assert np.mean(plain["status"] == 2) < 0.01


def test_neural_renders_through_the_lensing_map(scene, fields):
    cam = small(scene, 192, 108)
    # The test preset's small non-smooth errors make the map refine more than
    # on classical rays (about 54 % traced alone, 27 % with fallback, here).
    for fallback in (False, True):
        kw: dict[str, Any] = dict(method="neural", fields=fields, passes=["combined"], fallback=fallback)
        full = gravlensx.render(scene, cam, sampling="full", **kw)
        mapped = gravlensx.render(scene, cam, antialias=False, **kw)
        assert mapped.stats["traced"] < 0.7 * mapped.stats["rays"], mapped.stats
        assert mapped.stats["network_samples"] < 0.75 * full.stats["network_samples"]
        assert 0 < mapped.stats["flagged"] < mapped.stats["traced"]
        assert psnr(mapped["combined"], full["combined"]) > 25.0, fallback
        for key in ("network_seconds", "march_seconds", "fallback_seconds", "spot_seconds"):
            assert mapped.stats[key] >= 0.0
        assert (mapped.stats["fallback_seconds"] > 0) == fallback


def test_neural_renders_draw_point_stars_through_a_moving_camera(scene, fields):
    # Stars are splatted from a render's own passes, and a moving camera
    # aberrates its rays before the fields see them. The test preset is a few
    # pixels off at this size, so its spot checks flag most rays and the
    # fallback traces them (rust/neural/tests/neural/render.rs checks the
    # trusted ones ray by ray with the camera's Doppler factor): with
    # fallback, a fly-by with stars matches the classical one, star flux
    # included; alone, the fields keep their stated floor (13 dB).
    starry = dict(scene, sky=dict(scene["sky"], stars={"density": 2.0, "brightness": 20.0, "seed": 7}))
    still = small(scene, 96, 54)
    cam = dict(still, motion={"type": "velocity", "velocity": [0.3, 0.0, 0.0]})
    kw: dict[str, Any] = dict(passes=["combined"], sampling="full")
    neural = {
        s: gravlensx.render(sky, cam, method="neural", fields=fields, **kw)
        for s, sky in (("stars", starry), ("none", scene))
    }
    classical = {s: gravlensx.render(sky, cam, **kw) for s, sky in (("stars", starry), ("none", scene))}
    assert psnr(neural["stars"]["combined"], classical["stars"]["combined"]) > 30.0
    n, c = neural["stars"].stats["star_images"], classical["stars"].stats["star_images"]
    assert c > 1000 and abs(n - c) <= 0.01 * c, (n, c)
    star_flux = {
        k: float((r["stars"]["combined"] - r["none"]["combined"])[..., :3].sum())
        for k, r in (("n", neural), ("c", classical))
    }
    assert abs(star_flux["n"] / star_flux["c"] - 1) < 0.01, star_flux
    alone = gravlensx.render(starry, cam, method="neural", fields=fields, fallback=False, **kw)
    assert psnr(alone["combined"], classical["stars"]["combined"]) >= 13.0
    # The motion shows: aberration and Doppler change the picture.
    assert psnr(classical["stars"]["combined"], gravlensx.render(starry, still, **kw)["combined"]) < 20.0
    assert np.isfinite(neural["stars"]["combined"]).all()


def test_every_pass_and_the_panorama_camera_render(scene, fields):
    cam = dict(small(scene, 48, 24), type="equirectangular")
    cam.pop("vfov_deg", None)
    out = gravlensx.render(scene, cam, method="neural", fields=fields)
    assert set(out) == set(gravlensx.PASSES)
    assert out["combined"].shape == (24, 48, 4)
    ref = gravlensx.render(scene, cam, passes=["combined"], sampling="full")
    assert psnr(out["combined"], ref["combined"]) > 15.0


def test_hash_keys_the_spacetime_not_the_camera(scene, fields):
    assert gn.spacetime_hash(scene, "test") == fields.hash
    moved_camera = dict(scene, camera=dict(scene["camera"], position=[5, 50, 10]))
    assert gn.spacetime_hash(moved_camera, "test") == fields.hash
    assert fields.matches(moved_camera)
    holes = [dict(h) for h in scene["black_holes"]]
    holes[1] = dict(holes[1], mass=0.6)
    changed = dict(scene, black_holes=holes)
    assert gn.spacetime_hash(changed, "test") != fields.hash
    assert not fields.matches(changed)
    with pytest.raises(gn.FieldsMismatch, match="another spacetime"):
        gravlensx.render(changed, small(scene), method="neural", fields=fields)
    assert gn.spacetime_hash(scene, "fast") != fields.hash


def test_save_load_round_trip_and_damaged_files(scene, fields, tmp_path):
    path = tmp_path / "f.glxfields"
    fields.save(path)
    again = gn.load(path, device="cpu")
    assert again.hash == fields.hash and again.metadata == fields.metadata
    path2 = tmp_path / "g.glxfields"
    again.save(path2)
    assert path.read_bytes() == path2.read_bytes()
    cam = small(scene, 32, 18)
    a = gravlensx.render(scene, cam, method="neural", fields=fields, fallback=False, passes=["combined"])["combined"]
    b = gravlensx.render(scene, cam, method="neural", fields=str(path), fallback=False, passes=["combined"])["combined"]
    assert np.array_equal(a, b)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    bad = tmp_path / "bad.glxfields"
    bad.write_bytes(bytes(raw))
    with pytest.raises(gn.FieldsFileError, match="checksum.*retrain"):
        gn.load(bad)
    bad.write_bytes(b"hello")
    with pytest.raises(gn.FieldsFileError, match="not a GravLensX fields file"):
        gn.load(bad)
    with pytest.raises(OSError, match="path"):
        gn.load(tmp_path / "missing.glxfields")


def test_record_reports_training_cost_and_validation(fields):
    rec = fields.record
    assert [r["region"] for r in rec["regions"]] == ["near0", "near1", "far"]
    for r in rec["regions"]:
        assert r["completed"] and r["train_flops"] > 0 and r["samples_seen"] > 0
        assert (
            0 < r["position_rms"] < 20
            and len(r["curve"]) == fields.config[("far" if r["region"] == "far" else "near")]["epochs"]
        )
        assert r["curve"][-1][1] < r["curve"][0][1], "training loss fell"
    # How long training takes is a benchmark's (docs/benchmarks.md); here, that it is recorded.
    assert rec["seconds"] > 0 and np.isfinite(rec["seconds"])


def test_cancel_keeps_best_weights_and_refuses_to_render(scene):
    calls = []

    def stop(status):
        calls.append(status)
        return not status["phase"].startswith("training")

    with pytest.warns(RuntimeWarning, match="cancelled"):
        f = gn.train(scene, preset="test", device="cpu", progress=stop, overrides={"near": {"epochs": 50}})
    assert not f.complete
    with pytest.raises(gn.FieldsMismatch, match="cancelled"):
        f.render(scene, small(scene, 8, 4))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(preset="huge"), "preset"),
        (dict(device="tpu"), "device"),
        (dict(overrides={"near": {"width": 0}}), "overrides.near"),
        (dict(overrides={"colour": 3}), "overrides.colour"),
        (dict(threads=0), "threads"),
    ],
)
def test_bad_training_arguments_name_the_field(scene, kwargs, field):
    with pytest.raises(gravlensx.SceneError) as info:
        gn.train(scene, **kwargs)
    assert info.value.field == field, str(info.value)


def test_constants_come_from_the_neural_crate():
    assert gn.PRESETS == ("paper", "fast", "test")
    assert gn.FILE_SUFFIX == ".glxfields"
    assert (
        tuple(gn.trust_defaults())
        == gn.TRUST_KEYS
        == (
            "invariant_tolerance",
            "speed_tolerance",
            "critical_band",
            "flow_tolerance",
            "spot_tolerance",
            "spot_spacing",
        )
    )
    assert all(v > 0 for v in gn.trust_defaults().values())


def test_neural_needs_fields_and_fields_need_neural(scene, fields):
    with pytest.raises(ValueError, match="fields"):
        gravlensx.render(scene, small(scene), method="neural")
    with pytest.raises(ValueError, match="fields"):
        gravlensx.render(scene, small(scene), method="adaptive", fields=fields)


def test_trust_thresholds_trade_flagged_rays_for_quality_and_bad_ones_are_named(scene, fields):
    cam = small(scene)
    ref = gravlensx.render(scene, cam, passes=["combined"], sampling="full")
    defaults = gn.trust_defaults()
    assert set(defaults) == set(gn.TRUST_KEYS) and all(v > 0 for v in defaults.values())
    runs = {}
    for scale in (0.25, 1.0, 4.0):
        out = gravlensx.render(
            scene,
            cam,
            method="neural",
            fields=fields,
            passes=["combined"],
            # The spot tile size sets the spot checks' density, not a tolerance: kept.
            trust={k: v if k == "spot_spacing" else v * scale for k, v in defaults.items()},
        )
        # Through the map, rays between flagged corners are traced classically without being marched.
        classical = out.stats["flagged"] + out.stats["classical_direct"]
        runs[scale] = (classical / out.stats["traced"], psnr(out["combined"], ref["combined"]))
    # Stricter thresholds send more rays to the classical tracer, and the image comes closer.
    assert runs[0.25][0] > runs[1.0][0] > runs[4.0][0], runs
    assert runs[0.25][1] >= runs[4.0][1], runs
    # Zero tolerance for drift and speed flags every ray that crossed a near field or moved.
    everything = gravlensx.render(
        scene,
        cam,
        method="neural",
        fields=fields,
        passes=["combined"],
        trust={"invariant_tolerance": 0.0, "speed_tolerance": 0.0},
    )
    # Under the map every traced ray is then classical: the classical map render. Only the
    # rays of the map's edge rows are marched; the rest lie between flagged corners.
    # A far node the map traced loosely and again at the tolerance is one sample, two traces.
    st = everything.stats
    traces = st["traced"] + st["retraced"]
    assert st["flagged"] + st["classical_direct"] == traces and st["classical_direct"] > 0.8 * st["traced"], st
    classical_map = gravlensx.render(scene, cam, passes=["combined"])
    assert np.array_equal(everything["combined"], classical_map["combined"])
    bad: list[tuple[dict[str, Any], str]] = [
        ({"invariant": 1.0}, "trust.invariant"),
        ({"speed_tolerance": -1.0}, "trust.speed_tolerance"),
        ({"critical_band": "wide"}, "trust.critical_band"),
        ({"critical_band": float("nan")}, "trust.critical_band"),
        ({"spot_spacing": 0.5}, "trust.spot_spacing"),
    ]
    for trust, field in bad:
        with pytest.raises(gravlensx.SceneError, match=re.escape(field)) as info:
            gravlensx.render(scene, cam, method="neural", fields=fields, trust=trust)
        assert info.value.field == field


def test_the_lean_trust_preset_flags_fewer_rays_and_overrides_apply_on_top(scene, fields):
    assert gn.TRUST_PRESETS == ("strict", "lean")
    assert gn.trust_defaults("strict") == gn.trust_defaults()
    lean = gn.trust_defaults("lean")
    strict = gn.trust_defaults()
    # Lean drops the conservation check and widens the spot tolerance; the rest is strict's.
    assert lean["invariant_tolerance"] == float("inf") and lean["spot_tolerance"] > strict["spot_tolerance"]
    assert {k: v for k, v in lean.items() if k not in ("invariant_tolerance", "spot_tolerance")} == {
        k: v for k, v in strict.items() if k not in ("invariant_tolerance", "spot_tolerance")
    }
    cam = small(scene)
    ref = gravlensx.render(scene, cam, passes=["combined"], sampling="full")
    kw: dict[str, Any] = dict(method="neural", fields=fields, passes=["combined"], sampling="full")
    alone = gravlensx.render(scene, cam, fallback=False, **kw)
    runs = {name: gravlensx.render(scene, cam, trust=name, **kw) for name in ("strict", "lean")}
    share = {n: r.stats["flagged"] / r.stats["traced"] for n, r in runs.items()}
    quality = {n: psnr(r["combined"], ref["combined"]) for n, r in runs.items()}
    assert share["lean"] < share["strict"], share
    # Fewer classical rays, still better than the fields alone.
    assert quality["lean"] > psnr(alone["combined"], ref["combined"]) + 3, quality
    # A mapping names the preset and replaces some of its thresholds: strict
    # spot tolerance on top of lean flags at least what lean alone does.
    mixed = gravlensx.render(scene, cam, trust={"spot_tolerance": strict["spot_tolerance"], "preset": "lean"}, **kw)
    assert mixed.stats["flagged"] >= runs["lean"].stats["flagged"]
    for trust, field in (("loose", "trust.preset"), ({"preset": 3}, "trust.preset")):
        with pytest.raises(gravlensx.SceneError, match=re.escape(field)) as info:
            gravlensx.render(scene, cam, trust=trust, **kw)
        assert info.value.field == field
    with pytest.raises(gravlensx.SceneError, match="trust.preset"):
        gn.trust_defaults("loose")
    with pytest.raises(TypeError, match="trust"):
        gravlensx.render(scene, cam, trust=3, **kw)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="trust"):
        gravlensx.render(scene, cam, trust={"critical_band": 0.1})


def test_a_classical_render_never_loads_torch():
    import subprocess
    import sys

    code = (
        "import sys, gravlensx\n"
        f"s = gravlensx.load_scene({str(EXAMPLES / 'two_black_holes.json')!r})\n"
        "gravlensx.render(s, dict(s['camera'], width=8, height=4), passes=['combined'])\n"
        "print(sorted(m for m in ('torch', 'gravlensx_neural', 'gravlensx.neural') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_papers_euler_generator_is_an_option(scene):
    small_run = {"generator": "euler", "near": {"rays": 64, "epochs": 1}, "far": {"rays": 64, "epochs": 1}}
    f = gn.train(scene, preset="test", device="cpu", overrides=small_run)
    assert f.config["generator"] == "euler" and f.complete
    assert f.hash != gn.spacetime_hash(scene, "test"), "the generator is part of the key"
    assert all(r["rays"] > 32 for r in f.record["regions"])


def test_command_line_renders_with_saved_fields_and_refuses_damaged_ones(fields, tmp_path, capsys):
    from gravlensx.cli import main

    path = tmp_path / "two.glxfields"
    fields.save(path)
    scene_file = str(EXAMPLES / "two_black_holes.json")
    args = [
        "render",
        scene_file,
        "-o",
        str(tmp_path / "n.png"),
        "--width",
        "16",
        "--height",
        "9",
        "-q",
        "--method",
        "neural",
    ]
    assert main(args + ["--fields", str(path)]) == 0
    assert "(neural)" in capsys.readouterr().out and (tmp_path / "n.png").stat().st_size > 0
    path.write_bytes(path.read_bytes()[:-7])
    assert main(args + ["--fields", str(path)]) == 2
    assert "checksum" in capsys.readouterr().err


def test_neural_stress_fast_subset_has_no_nans_and_fallback_never_hurts(tmp_path):
    """`gravlensx stress --neural --fast`: fields of the test preset where they
    are most likely to break (camera inside a near field, a full panorama, a
    near-extremal hole seen in its disk plane)."""
    import json
    import subprocess
    import sys

    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "gravlensx",
            "stress",
            "--neural",
            "--fast",
            "--out",
            str(tmp_path),
            "--examples",
            str(EXAMPLES),
        ],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    reports = json.loads((tmp_path / "stress_neural.json").read_text())
    assert len(reports) == 4 and "camera inside a near field" in run.stdout and "panorama" in run.stdout
    for r in reports:
        assert r["non_finite"] == 0 and r["worse"] == 0, r
        assert r["psnr_fallback"] >= r["psnr_alone"] and r["psnr_fallback"] > 20.0, r
        assert r["failed"] <= 0.02 * r["rays"], r


def test_bench_neural_writes_its_tables_on_the_test_preset(tmp_path):
    # The whole command at a tiny size: training, every render, the metrics
    # (FLIP included) and both calibration tables reach the report.
    import json
    import subprocess
    import sys

    out = tmp_path / "neural"
    args = ["--scenes", "two_black_holes", "--preset", "test", "--width", "32", "--height", "18"]
    args += ["--examples", str(EXAMPLES), "--out", str(out), "--fields-dir", str(tmp_path / "fields")]
    run = subprocess.run([sys.executable, "-m", "gravlensx", "bench-neural", *args], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    (r,) = json.loads(out.with_suffix(".json").read_text())
    assert r["scene"] == "two_black_holes" and r["preset"] == "test" and r["train_seconds"] > 0
    assert 0 < r["flagged_share"] < 1
    ref = r["vs_reference"]
    # With fallback the flagged rays are the classical ones: never worse than the fields alone.
    assert ref["neural + fallback"]["disk + sky"]["psnr"] >= ref["neural"]["disk + sky"]["psnr"]
    assert all(0 <= c["flip"] <= 1 for c in ref["neural"].values())
    assert [c["scale"] for c in r["calibration"]] == [0.25, 0.5, 1.0, 2.0, 4.0]
    spot = r["spot_calibration"]
    assert len(spot) == 5 and all(0 <= c["flagged_spot_share"] <= c["flagged_share"] <= 1 for c in spot)
    md = out.with_suffix(".md").read_text()
    assert "Trust calibration" in md and "spot checks at their defaults" in md
    # Both trust presets are rendered and their classical shares reported.
    assert {"neural + fallback, lean", "neural + fallback, lean, map"} <= set(ref)
    assert {"neural, 16+10 samples", "neural + fallback, map, 16+10 samples"} <= set(ref)
    shares = r["classical_shares"]
    assert set(shares) == {"strict", "lean"}
    assert all(0 <= c["flagged"] <= 1 and 0 <= c["spot_checks"] <= 1 for c in shares.values())
    assert "by trust preset" in md
    # Under the map with fallback, rays between flagged corners are counted apart.
    assert all(b["classical_direct"] == 0 for k, b in r["breakdown"].items() if "map" not in k or "fallback" not in k)
    assert "flagged / spot checks / at once" in md
    assert (tmp_path / "neural_two_black_holes.png").stat().st_size > 1000


def test_fewer_segment_samples_cost_fewer_network_samples_for_the_same_quality(scene, fields):
    cam = small(scene)
    ref = gravlensx.render(scene, cam, passes=["combined"], sampling="full")
    kw: dict[str, Any] = dict(method="neural", fields=fields, passes=["combined"], sampling="full", fallback=False)
    base = gravlensx.render(scene, cam, **kw)
    fewer = gravlensx.render(scene, cam, segment_samples=(6, 4), **kw)
    assert base.stats["segment_samples"] == (fields.config["coarse_samples"], fields.config["fine_samples"])
    assert fewer.stats["segment_samples"] == (6, 4)
    # The networks do not depend on the counts: the exits barely move (measured
    # 35.5 dB between the two images, 18.6 dB to the classical one for both).
    assert fewer.stats["network_samples"] < 0.7 * base.stats["network_samples"]
    assert psnr(fewer["combined"], ref["combined"]) >= psnr(base["combined"], ref["combined"]) - 0.5
    assert psnr(fewer["combined"], base["combined"]) > 25.0
    for bad in ((1, 4), (6, 65), (6,), (6.5, 4), "6,4", (True, 4), (float("inf"), 4), (float("nan"), 4), (10**30, 4)):
        with pytest.raises(gravlensx.SceneError, match="segment_samples") as info:
            gravlensx.render(scene, cam, segment_samples=bad, **kw)  # type: ignore[arg-type]
        assert info.value.field == "segment_samples"
    with pytest.raises(gravlensx.SceneError, match="segment_samples"):
        gravlensx.render(scene, cam, segment_samples=(6, 4))
