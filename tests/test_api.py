"""The Python API: shapes and conventions, analytic shadow sizes, compositing,
textures, progress, cancellation and GIL release."""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import gravlensx
from analytic import critical_coordinate_angle

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def schwarzschild_scene(distance: float = 30.0, width: int = 64, height: int = 64, vfov: float = 30.0, **hole):
    return {
        "black_holes": [{"position": [0, 0, 0], "mass": 1.0, **hole}],
        "sky": {"radius": 200},
        "camera": {
            "position": [0, -distance, 0],
            "look_at": [0, 0, 0],
            "vfov_deg": vfov,
            "width": width,
            "height": height,
        },
    }


def test_render_returns_every_pass_with_its_shape_and_dtype():
    out = gravlensx.render(schwarzschild_scene(width=40, height=30))
    channels = {
        "combined": 4,
        "sky": 3,
        "disk": 3,
        "alpha": 1,
        "transmittance": 1,
        "direction": 3,
        "position": 3,
        "steps": 1,
        "evaluations": 1,
        "status": 1,
        "object": 1,
    }
    assert set(out) == set(channels)
    for name, c in channels.items():
        assert out[name].shape == (30, 40, c), name
        assert out[name].dtype == np.float32, name
        assert np.isfinite(out[name]).all(), name
    assert out.stats["rays"] == 1200 and out.stats["failed"] == 0
    # No geometry: no surface is met anywhere.
    assert (out["object"] == -1).all() and out.stats["hits"] == 0
    # Transmittance: of the sky where the ray escaped (1 − alpha), none in the
    # shadow; exactly so ray by ray, and as a mean where the map refined a
    # pixel at the shadow's edge.
    point = gravlensx.render(schwarzschild_scene(width=40, height=30), antialias=False)
    escaped = point["status"] == 0
    np.testing.assert_array_equal(point["transmittance"][escaped], 1 - point["alpha"][escaped])
    assert (point["transmittance"][~escaped] == 0).all() and (~escaped).any()
    np.testing.assert_allclose(out["transmittance"], 1 - out["alpha"], rtol=0, atol=1e-6)
    edge = (out["transmittance"] != point["transmittance"]) & ~escaped
    assert edge.any() and (out["transmittance"][edge] < 1).all()


def test_stats_say_where_the_time_went():
    """Each stage's seconds: the parallel ones summed over threads (at most
    every thread for the whole render), output on one thread, and a full
    trace checks and fills no map cells."""
    stages = ("integration", "map_checks", "fill", "shading", "film", "output")
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=160, height=90)
    for sampling in ("map", "full"):
        st = gravlensx.render(scene, sampling=sampling).stats
        spent = st["stages"]
        assert tuple(spent) == stages
        assert all(v >= 0 for v in spent.values())
        assert spent["integration"] > 0 and spent["shading"] + spent["film"] > 0
        parallel = sum(spent[name] for name in stages[:-1])
        assert parallel <= (os.cpu_count() or 1) * st["seconds"] * 1.05 + 1e-3, (parallel, st["seconds"])
        assert spent["output"] <= st["seconds"]
        if sampling == "map":
            assert spent["map_checks"] > 0 and spent["fill"] > 0
        else:
            assert spent["map_checks"] == spent["fill"] == 0


def test_shadow_edge_matches_the_analytic_critical_angle():
    distance = 30.0
    theta_c = critical_coordinate_angle(distance)
    scene = schwarzschild_scene(distance)
    lo, hi = 0.0, 0.5
    for _ in range(40):  # bisect the captured/escaped boundary with trace_rays
        mid = 0.5 * (lo + hi)
        d = [math.sin(mid), math.cos(mid), 0.0]
        st = gravlensx.trace_rays(scene, [[0, -distance, 0]], [d], tolerance=1e-10)["status"][0]
        lo, hi = (mid, hi) if st == 1 else (lo, mid)
    assert abs(0.5 * (lo + hi) - theta_c) < 1e-7, (0.5 * (lo + hi), theta_c)


def test_rendered_shadow_radius_is_within_a_pixel_and_centred():
    distance, n, vfov = 30.0, 129, 30.0
    out = gravlensx.render(schwarzschild_scene(distance, n, n, vfov), passes=["status"])
    captured = out["status"][..., 0] == 1
    rows, cols = np.nonzero(captured)
    radius_px = math.sqrt(captured.sum() / math.pi)
    theta_c = critical_coordinate_angle(distance)
    focal_px = (n / 2) / math.tan(math.radians(vfov / 2))
    expected_px = focal_px * math.tan(theta_c)
    assert abs(radius_px - expected_px) < 1.0, (radius_px, expected_px)
    assert abs(rows.mean() - (n - 1) / 2) < 0.5 and abs(cols.mean() - (n - 1) / 2) < 0.5


def test_row_zero_is_the_top_of_the_image():
    # A hole above the line of sight shows its shadow in the upper half.
    scene = schwarzschild_scene(width=48, height=48, vfov=40)
    scene["black_holes"][0]["position"] = [0, 0, 6.0]
    status = gravlensx.render(scene, passes=["status"])["status"][..., 0]
    rows = np.nonzero(status == 1)[0]
    assert rows.size > 0 and rows.max() < 24


def test_combined_is_disk_plus_transmitted_sky():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=64, height=36)
    out = gravlensx.render(scene)
    recombined = out["disk"] + (1 - out["alpha"]) * out["sky"]
    assert np.abs(recombined - out["combined"][..., :3]).max() < 1e-5
    assert (out["combined"][..., 3] == 1).all()
    assert out["alpha"].max() > 0.5  # disks and shadows are there


def test_point_stars_join_the_sky_behind_the_disks_and_only_the_asked_passes_return():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=96, height=54)
    plain = gravlensx.render(scene, passes=["combined", "sky", "disk", "alpha"])
    scene["sky"]["stars"] = {"density": 2.0, "brightness": 20.0, "seed": 7}
    out = gravlensx.render(scene, passes=["combined", "sky", "disk", "alpha"])
    assert sorted(out) == ["alpha", "combined", "disk", "sky"]
    assert out.stats["star_images"] > 50 and plain.stats["star_images"] == 0
    stars = out["sky"] - plain["sky"]
    assert stars.min() > -1e-6 and (stars.max(axis=-1) > 0.05).sum() > 20
    recombined = out["disk"] + (1 - out["alpha"]) * out["sky"]
    assert np.abs(recombined - out["combined"][..., :3]).max() < 1e-4
    assert np.isfinite(out["combined"]).all()
    # The same field every time; a different seed, another.
    assert np.array_equal(gravlensx.render(scene, passes=["sky"])["sky"], out["sky"])
    scene["sky"]["stars"]["seed"] = 8
    assert not np.array_equal(gravlensx.render(scene, passes=["sky"])["sky"], out["sky"])


def test_single_crossing_of_a_uniform_disk_gives_the_paper_compositing(tmp_path):
    colour = np.array([0.2, 0.1, 0.05], dtype=np.float32)
    tex = np.broadcast_to(colour, (8, 8, 3)).copy()
    gravlensx.save_image(tmp_path / "disk.exr", tex)
    scene = {
        "black_holes": [
            {
                "position": [0, 0, 0],
                "mass": 1.0,
                "disk": {"inner_radius": 10, "outer_radius": 14, "texture": str(tmp_path / "disk.exr")},
            }
        ],
        "sky": {"radius": 200},
        # Face-on from far above: the outer annulus is crossed once on its way out.
        "camera": {
            "position": [0, 0, 150],
            "look_at": [0, 0, 0],
            "up": [0, 1, 0],
            "vfov_deg": 12,
            "width": 65,
            "height": 65,
        },
    }
    out = gravlensx.render(scene)
    sigma = float(np.linalg.norm(colour))
    once = np.abs(out["alpha"][..., 0] - (1 - math.exp(-sigma))) < 1e-4
    assert once.sum() > 100
    np.testing.assert_allclose(out["disk"][once], np.broadcast_to(colour * sigma, (once.sum(), 3)), atol=1e-5)


def test_flat_space_panorama_reproduces_the_sky_texture(tmp_path):
    rng = np.random.default_rng(3)
    tex = rng.random((32, 64, 3), dtype=np.float32)
    gravlensx.save_image(tmp_path / "sky.exr", tex)
    scene = {
        "black_holes": [],
        "sky": {"radius": 50, "texture": str(tmp_path / "sky.exr")},
        "camera": {
            "type": "equirectangular",
            "position": [0, 0, 0],
            "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            "width": 64,
            "height": 32,
        },
    }
    out = gravlensx.render(scene, passes=["sky"])
    np.testing.assert_allclose(out["sky"], tex, atol=2e-5)


def test_a_panorama_without_orientation_is_world_aligned():
    scene = {
        "black_holes": [],
        "sky": {"radius": 10},
        "camera": {"type": "equirectangular", "position": [0, 0, 0], "width": 8, "height": 4},
    }
    d = gravlensx.render(scene, passes=["direction"])["direction"]
    # Image centre looks along +x, the top row upward (Blender's World mapping).
    assert np.allclose(
        d[1:3, 3:5].mean(axis=(0, 1)) / np.linalg.norm(d[1:3, 3:5].mean(axis=(0, 1))), [1, 0, 0], atol=0.2
    )
    assert (d[0, :, 2] > 0.7).all()


def test_trace_rays_reports_exit_points_on_the_sky_and_unit_directions():
    scene = schwarzschild_scene()
    origins = np.tile([0.0, -30.0, 0.0], (4, 1))
    dirs = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0.2], [0.05, 1, 0]], dtype=float)
    r = gravlensx.trace_rays(scene, origins, dirs)
    assert r["status"].tolist() == [1, 0, 0, 1]
    escaped = r["status"] == 0
    np.testing.assert_allclose(np.linalg.norm(r["position"][escaped], axis=1), 200.0, rtol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(r["direction"][escaped], axis=1), 1.0, rtol=1e-12)
    # A radial ray is not deflected: it leaves straight along −y.
    np.testing.assert_allclose(r["direction"][1], [0, -1, 0], atol=1e-12)
    assert r["steps"].dtype == np.uint32 and (r["steps"] > 0).all()


def test_all_methods_agree_on_a_weak_field_ray():
    scene = schwarzschild_scene()
    d = [[0.6, 0.8, 0.0]]
    exits = [
        gravlensx.trace_rays(scene, [[0, -30, 0]], d, method=m)["direction"][0] for m in ("adaptive", "rk4", "euler")
    ]
    assert np.abs(exits[0] - exits[1]).max() < 1e-6
    assert np.abs(exits[0] - exits[2]).max() < 1e-3


def test_three_hole_paper_scene_renders_without_failed_rays():
    scene = gravlensx.load_scene(EXAMPLES / "three_black_holes.json")
    scene["camera"].update(width=80, height=45)
    out = gravlensx.render(scene, passes=["combined", "status"])
    assert out.stats["failed"] == 0
    assert (out["status"] != 2).all()


def test_progress_reports_and_false_cancels():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=200, height=120)
    seen = []
    gravlensx.render(scene, passes=["combined"], progress=lambda d, t: seen.append((d, t)))
    assert seen and seen[-1] == (120, 120)
    assert all(d <= t for d, t in seen)
    with pytest.raises(gravlensx.Cancelled):
        gravlensx.render(scene, method="euler", passes=["combined"], progress=lambda d, t: False)
    # Work too short for a poll while it runs still sees the cancel: the
    # callback is asked once before the work starts.
    scene["camera"].update(width=4, height=3)
    for call in (
        lambda p: gravlensx.render(scene, passes=["combined"], progress=p),
        lambda p: gravlensx.trace_rays(scene, [[0, 60, 5]], [[0, -1, 0]], progress=p),
    ):
        asked: list[tuple[int, int]] = []

        def refuse(done: int, total: int, asked: list[tuple[int, int]] = asked) -> bool:
            asked.append((done, total))
            return False

        with pytest.raises(gravlensx.Cancelled):
            call(refuse)
        assert asked[0][0] == 0


def test_an_exception_in_the_progress_callback_cancels_and_propagates():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=120, height=60)

    def boom(done, total):
        raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        gravlensx.render(scene, method="euler", passes=["combined"], progress=boom)


def test_render_releases_the_gil():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=160, height=90)
    ticks = 0
    stop = False

    def count():
        nonlocal ticks
        while not stop:
            ticks += 1
            time.sleep(0.001)

    seen = []

    def progress(done, total):
        seen.append(ticks)  # the counter as the core hands back between chunks

    t = threading.Thread(target=count)
    t.start()
    gravlensx.render(scene, method="rk4", step=0.2, passes=["combined"], progress=progress)
    stop = True
    t.join()
    # The counter runs only while nothing holds the GIL: held by the core
    # through a chunk, the count could not move between two callbacks.
    moved = sum(b > a for a, b in zip(seen, seen[1:], strict=False))
    assert len(seen) >= 4 and moved >= 0.5 * (len(seen) - 1), seen


def test_renders_are_deterministic():
    scene = gravlensx.load_scene(EXAMPLES / "two_black_holes.json")
    scene["camera"].update(width=48, height=27)
    a = gravlensx.render(scene, passes=["combined", "direction"])
    b = gravlensx.render(scene, passes=["combined", "direction"])
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_scene_as_path_json_text_and_dict_agree():
    path = EXAMPLES / "single_kerr.json"
    cam = {"position": [0, 35, 3], "look_at": [0, 0, 0], "vfov_deg": 40, "width": 24, "height": 16}
    a = gravlensx.render(path, cam, passes=["combined"])["combined"]
    b = gravlensx.render(path.read_text(), cam, passes=["combined"])["combined"]
    c = gravlensx.render(gravlensx.load_scene(path), cam, passes=["combined"])["combined"]
    assert np.array_equal(a, b) and np.array_equal(a, c)


def test_load_scene_makes_texture_paths_absolute(tmp_path, monkeypatch):
    # A sky texture beside the scene file, named relative to it, and a disk
    # texture given as an absolute path, which must stay as it is.
    folder = tmp_path / "scene"
    folder.mkdir()
    sky = np.zeros((8, 16, 3), np.float32)
    sky[:, 8:] = 1.0
    gravlensx.save_image(folder / "sky.exr", sky)
    disk_texture = str(tmp_path / "disk.exr")
    gravlensx.save_image(disk_texture, np.ones((4, 4, 3), np.float32))
    spec = {
        "black_holes": [
            {"position": [0, 0, 0], "mass": 1, "disk": {"inner_radius": 6, "outer_radius": 12, "texture": disk_texture}}
        ],
        "sky": {"radius": 500, "texture": "sky.exr"},
        "camera": {"position": [0, -30, 2], "look_at": [0, 0, 0], "vfov_deg": 40, "width": 16, "height": 9},
    }
    (folder / "scene.json").write_text(json.dumps(spec))
    monkeypatch.chdir(tmp_path)
    scene = gravlensx.load_scene("scene/scene.json")
    assert scene["sky"]["texture"] == str(folder / "sky.exr")
    assert scene["black_holes"][0]["disk"]["texture"] == disk_texture
    # The dict renders from any directory, as the file does.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    a = gravlensx.render(scene, passes=["sky"])["sky"]
    b = gravlensx.render(folder / "scene.json", passes=["sky"])["sky"]
    assert np.array_equal(a, b) and a.max() > 0.5


def test_supersampling_averages_subpixel_rays():
    scene = schwarzschild_scene(width=16, height=16)
    one = gravlensx.render(scene, passes=["status", "alpha"], samples=1)
    four = gravlensx.render(scene, passes=["status", "alpha"], samples=2)
    assert four.stats["rays"] == 4 * one.stats["rays"]
    # Edge pixels of the shadow become fractional.
    a = four["alpha"][..., 0]
    assert ((a > 0.2) & (a < 0.8)).any()


def test_sample_rays_follows_each_ray_along_its_length():
    scene = schwarzschild_scene()
    origins = np.tile([0.0, -30.0, 0.0], (3, 1))
    dirs = np.array([[0.6, 0.8, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    ends = gravlensx.trace_rays(scene, origins, dirs, tolerance=1e-10)
    taus = np.linspace(0, 400, 81)
    s = gravlensx.sample_rays(scene, origins, dirs, taus, tolerance=1e-10)
    assert s["position"].shape == (3, 81, 3) and s["valid"].shape == (3, 81)
    assert s["status"].tolist() == ends["status"].tolist() == [0, 1, 0]
    # The outward radial ray is a straight line: x(τ) = o + τ d until the sky.
    straight = s["valid"][2]
    np.testing.assert_allclose(s["position"][2][straight], origins[2] + taus[straight, None] * dirs[2], atol=1e-8)
    assert not s["valid"][2][taus > s["path_length"][2]].any()
    # Sampling at each escaped ray's own path length lands on its exit point.
    for i in (0, 2):
        at_end = gravlensx.sample_rays(
            scene, origins[i : i + 1], dirs[i : i + 1], [s["path_length"][i]], tolerance=1e-10
        )
        np.testing.assert_allclose(at_end["position"][0, 0], ends["position"][i], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(s["direction"][s["valid"]], axis=-1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match=r"taus\[2\]: must not decrease"):
        gravlensx.sample_rays(scene, origins, dirs, [0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match=r"taus\[0\]: must be finite"):
        gravlensx.sample_rays(scene, origins, dirs, [-1.0])
