"""Rays meeting the scene's triangles through the Python API: the geometry
argument and its checks, the hit passes, and an Einstein ring against the
exact Schwarzschild lens equation (tests/analytic.py, by quadrature)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gravlensx
from analytic import critical_coordinate_angle, einstein_ring_edges


def sphere(center, radius, rings=32, segments=64):
    """A UV sphere: vertices (N, 3) float32, triangles (K, 3) uint32."""
    theta = np.pi * np.arange(rings + 1) / rings
    phi = 2 * np.pi * np.arange(segments) / segments
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    v = (np.asarray(center) + radius * v).astype(np.float32)
    at = lambda i, j: i * segments + j % segments  # noqa: E731
    tris = []
    for i in range(rings):
        for j in range(segments):
            tris += [(at(i, j), at(i + 1, j), at(i + 1, j + 1)), (at(i, j), at(i + 1, j + 1), at(i, j + 1))]
    return v, np.array(tris, dtype=np.uint32)


FLAT = {"black_holes": [], "sky": {"radius": 50}}
PLATE: dict[str, Any] = {
    "vertices": np.array([[-2, 5, -2], [2, 5, -2], [2, 5, 2], [-2, 5, 2]], dtype=np.float32),
    "triangles": np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32),
    "index": 4,
}


def looking_along_y(width: int, height: int) -> dict[str, Any]:
    """Flat space, a 60° camera at the origin looking along +y."""
    camera = {"position": [0, 0, 0], "look_at": [0, 1, 0], "up": [0, 0, 1], "vfov_deg": 60}
    return dict(FLAT, camera=dict(camera, width=width, height=height))


def schwarzschild(camera_y=-40.0, width=128, height=128, vfov=40.0, sky=100.0):
    return {
        "black_holes": [{"position": [0, 0, 0], "mass": 1}],
        "sky": {"radius": sky},
        "camera": {
            "position": [0, camera_y, 0],
            "look_at": [0, 0, 0],
            "up": [0, 0, 1],
            "vfov_deg": vfov,
            "width": width,
            "height": height,
        },
    }


def test_a_ray_ends_on_the_first_surface_with_its_point_tangent_and_object():
    far = dict(PLATE, index=9, vertices=PLATE["vertices"] + np.array([0, 5, 0], np.float32))
    r = gravlensx.trace_rays(FLAT, [[0, 0, 0], [0, 0, 0]], [[0.1, 1, 0.05], [1, 0, 0]], geometry=[PLATE, far])
    assert r["status"].tolist() == [3, 0]
    assert r["object"].tolist() == [4, -1]
    d = np.array([0.1, 1, 0.05]) / np.linalg.norm([0.1, 1, 0.05])
    np.testing.assert_allclose(r["position"][0], 5 / d[1] * d, atol=1e-12)
    np.testing.assert_allclose(r["direction"][0], d, atol=1e-12)


def test_render_passes_of_hit_pixels():
    scene = looking_along_y(32, 24)
    out = gravlensx.render(scene, geometry=[gravlensx.Mesh(**PLATE)], sampling="full")
    hit = out["status"][..., 0] == 3
    # The plate (±2 M at 5 M) covers 43.6° of the 60° field: the middle of the image.
    assert hit[12, 16] and not hit[0, 0] and 200 < hit.sum() < 24 * 32
    assert out.stats["hits"] == hit.sum()
    assert (out["object"][..., 0][hit] == 4).all() and (out["object"][..., 0][~hit] == -1).all()
    assert (out["alpha"][..., 0][hit] == 1).all() and (out["combined"][hit][:, :3] == 0).all()
    # Position is the origin of a ray to the hit, 1e-3 M before it along Direction.
    hit_points = out["position"][hit] + 1e-3 * out["direction"][hit]
    np.testing.assert_allclose(hit_points[:, 1], 5.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(out["direction"][hit], axis=-1), 1.0, atol=1e-6)


def test_a_disk_in_front_of_a_surface_sets_its_transmittance():
    """The disks' transmittance in front of a hit is what a renderer shades
    the surface through: combined there is the disk alone, and disk +
    transmittance·(surface) is the picture."""
    scene = looking_along_y(48, 32)
    # A light hole far off to the side whose disk (facing the camera) covers part of the plate.
    scene["black_holes"] = [
        {"position": [0.6, 3, 0], "mass": 0.01, "disk": {"outer_radius": 1.0, "normal": [0, 1, 0], "brightness": 0.5}}
    ]
    out = gravlensx.render(scene, geometry=[PLATE], sampling="full")
    hit = out["status"][..., 0] == 3
    t, alpha = out["transmittance"][..., 0], out["alpha"][..., 0]
    behind_disk = hit & (out["disk"].max(-1) > 0)
    clear = hit & (out["disk"].max(-1) == 0)
    assert behind_disk.sum() > 20 and clear.sum() > 20
    assert (t[behind_disk] < 1).all() and (t[behind_disk] > 0).all()
    assert (t[clear] == 1).all() and (alpha[hit] == 1).all()
    np.testing.assert_array_equal(out["combined"][hit][:, :3], out["disk"][hit])


def test_without_geometry_nothing_changes():
    scene = schwarzschild(width=48, height=32)
    a = gravlensx.render(scene)
    b = gravlensx.render(scene, geometry=None)
    c = gravlensx.render(scene, geometry=[])
    for name in gravlensx.PASSES:
        assert np.array_equal(a[name], b[name]) and np.array_equal(a[name], c[name]), name
    assert (a["object"] == -1).all()


def _vertices(n=3):
    return np.zeros((n, 3), dtype=np.float32) + np.arange(n, dtype=np.float32)[:, None] * [1, 0, 0] + [0, 0, 0]


BAD = [
    ({"vertices": PLATE["vertices"], "triangles": [[0, 1, 4]], "index": 0}, "geometry[0].triangles[0]", False),
    ({"vertices": PLATE["vertices"], "triangles": [[0, 1, -1]], "index": 0}, "geometry[0].triangles[0]", False),
    ({"vertices": PLATE["vertices"], "triangles": [[0.0, 1.0, 2.0]], "index": 0}, "geometry[0].triangles", True),
    ({"vertices": PLATE["vertices"], "triangles": [[0, 1]], "index": 0}, "geometry[0].triangles", False),
    ({"vertices": [[0, 0]], "triangles": [[0, 0, 0]], "index": 0}, "geometry[0].vertices", False),
    ({"vertices": [["a", "b", "c"]], "triangles": [[0, 0, 0]], "index": 0}, "geometry[0].vertices", True),
    (
        {"vertices": [[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], "triangles": [[0, 1, 2]], "index": 0},
        "geometry[0].vertices[0]",
        False,
    ),
    (
        {"vertices": [[0, 0, 1e39], [1, 0, 0], [0, 1, 0]], "triangles": [[0, 1, 2]], "index": 0},
        "geometry[0].vertices[0]",
        False,
    ),
    ({"vertices": np.zeros((0, 3)), "triangles": np.zeros((0, 3), int), "index": 0}, "geometry[0].vertices", False),
    ({"vertices": PLATE["vertices"], "triangles": np.zeros((0, 3), int), "index": 0}, "geometry[0].triangles", False),
    ({"vertices": PLATE["vertices"], "triangles": PLATE["triangles"], "index": -1}, "geometry[0].index", False),
    ({"vertices": PLATE["vertices"], "triangles": PLATE["triangles"], "index": 2**24}, "geometry[0].index", False),
    ({"vertices": PLATE["vertices"], "triangles": PLATE["triangles"], "index": 1.0}, "geometry[0].index", True),
    ({"vertices": PLATE["vertices"], "triangles": PLATE["triangles"]}, "geometry[0].index", False),
    (dict(PLATE, colour=1), "geometry[0].colour", False),
    ("plate", "geometry[0]", True),
]


@pytest.mark.parametrize(("obj", "field", "type_error"), BAD)
def test_bad_geometry_names_its_field(obj, field, type_error):
    for call in (
        lambda g: gravlensx.render(schwarzschild(width=8, height=8), geometry=g),
        lambda g: gravlensx.trace_rays(FLAT, [[0, 0, 0]], [[0, 1, 0]], geometry=g),
    ):
        with pytest.raises(gravlensx.SceneError) as e:
            call([obj])
        assert e.value.field == field, e.value
        assert isinstance(e.value, TypeError) == type_error, e.value


def test_geometry_as_a_whole_is_checked():
    with pytest.raises(gravlensx.SceneError) as e:
        gravlensx.render(schwarzschild(width=8, height=8), geometry=[PLATE, dict(PLATE)])
    assert e.value.field == "geometry[1].index"
    with pytest.raises(TypeError) as not_a_list:
        gravlensx.render(schwarzschild(width=8, height=8), geometry=PLATE)  # type: ignore[arg-type]
    assert getattr(not_a_list.value, "field", None) == "geometry"
    with pytest.raises(gravlensx.SceneError) as e:
        gravlensx.render(schwarzschild(width=8, height=8), method="neural", geometry=[PLATE])
    assert e.value.field == "geometry"


def test_einstein_ring_radius_matches_the_schwarzschild_lens_equation():
    # A ball of 1 M, 20 M behind a Schwarzschild hole, seen from 40 M in
    # front: its primary images form a ring between the angles at which the
    # exact orbit (by quadrature) passes the ball's surface.
    camera, target, radius, size, vfov = 40.0, 20.0, 1.0, 128, 40.0
    v, t = sphere([0, target, 0], radius, rings=96, segments=192)
    out = gravlensx.render(
        schwarzschild(-camera, size, size, vfov),
        geometry=[{"vertices": v, "triangles": t, "index": 0}],
        passes=["status", "object"],
        sampling="full",
    )
    inner, outer = einstein_ring_edges(camera, target, radius)
    half = math.tan(math.radians(vfov / 2))
    to_px = lambda angle: math.tan(angle) / half * size / 2  # noqa: E731
    rho_in, rho_out = to_px(inner), to_px(outer)
    predicted = 2 / 3 * (rho_out**3 - rho_in**3) / (rho_out**2 - rho_in**2)
    rows, cols = np.nonzero((out["status"][..., 0] == 3) & (out["object"][..., 0] == 0))
    rho = np.hypot(cols + 0.5 - size / 2, rows + 0.5 - size / 2)
    # Beyond the photon ring's images of the ball (just outside the shadow).
    shadow = to_px(critical_coordinate_angle(camera))
    primary = rho[rho > shadow + 3]
    assert len(primary) > 200, len(primary)
    assert primary.min() > rho_in - 1 and primary.max() < rho_out + 1, (primary.min(), primary.max(), rho_in, rho_out)
    assert abs(primary.mean() - predicted) < 1.0, (primary.mean(), predicted)
    print(f"ring: mean radius {primary.mean():.3f} px, predicted {predicted:.3f} px ({rho_in:.2f} … {rho_out:.2f})")
    # The lensing map finds the same ring, and the thin photon-ring images, pixel for pixel.
    fast = gravlensx.render(
        schwarzschild(-camera, size, size, vfov),
        geometry=[{"vertices": v, "triangles": t, "index": 0}],
        passes=["status", "object"],
    )
    assert np.array_equal(fast["status"], out["status"]) and np.array_equal(fast["object"], out["object"])
    assert fast.stats["traced"] < out.stats["traced"] / 2


def test_map_and_full_agree_on_what_is_hit():
    v, t = sphere([0, 20, 0], 2.0)
    scene = schwarzschild(width=96, height=64)
    g = [
        {"vertices": v, "triangles": t, "index": 1},
        PLATE | {"vertices": PLATE["vertices"] + np.array([6, -25, 0], np.float32)},
    ]
    full = gravlensx.render(scene, geometry=g, sampling="full", passes=["status", "object"])
    fast = gravlensx.render(scene, geometry=g, passes=["status", "object"])
    assert full.stats["hits"] > 300
    assert np.array_equal(full["status"], fast["status"]) and np.array_equal(full["object"], fast["object"])
    assert fast.stats["traced"] < full.stats["traced"]


def test_supersampled_hit_pixels_average_their_hits_only():
    scene = looking_along_y(24, 16)
    one = gravlensx.render(scene, geometry=[PLATE], sampling="full")
    four = gravlensx.render(scene, geometry=[PLATE], sampling="full", samples=2)
    hit = four["status"][..., 0] == 3
    assert four.stats["hits"] > 4 * 100 and (four["object"][..., 0][hit] == 4).all()
    # Every hit pixel's averaged origin still lies 1e-3 M before the plate along its direction.
    np.testing.assert_allclose((four["position"][hit] + 1e-3 * four["direction"][hit])[:, 1], 5.0, atol=2e-4)
    # Silhouette pixels are partly covered: alpha between the sky's 0 and the plate's 1.
    alpha = four["alpha"][..., 0]
    assert ((alpha > 0) & (alpha < 1)).any() and (one["alpha"][..., 0] % 1 == 0).all()


coordinate = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 1.0, -3.0, 5.0, 1e-30, 3e38, 1e16]),
)
vertex_index = st.one_of(st.integers(min_value=-2, max_value=8), st.sampled_from([2**32, 2**40]))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.lists(coordinate, min_size=3, max_size=3), min_size=0, max_size=8),
    st.lists(st.lists(vertex_index, min_size=3, max_size=3), min_size=0, max_size=8),
    st.one_of(st.integers(min_value=-3, max_value=3), st.just(2**24), st.just(2**70)),
)
def test_arbitrary_meshes_raise_a_named_error_or_render_finite_passes(vertices, triangles, index):
    """Whatever the arrays hold: a SceneError naming a field of geometry[0],
    or finite passes, statuses 0…3 and object −1 or the index."""
    big = any(v >= 2**62 for t in triangles for v in t)  # beyond int64: an object array
    mesh = {
        "vertices": np.array(vertices, dtype=np.float64).reshape(-1, 3),
        "triangles": np.array(triangles, dtype=object if big else np.int64).reshape(-1, 3),
        "index": index,
    }
    scene = schwarzschild(-20.0, 6, 4, 60.0)
    try:
        out = gravlensx.render(scene, geometry=[mesh], sampling="full")
    except gravlensx.SceneError as e:
        assert e.field.startswith("geometry[0]"), e
        return
    for name, arr in out.items():
        assert np.isfinite(arr).all(), name
    assert set(np.unique(out["status"])) <= {0.0, 1.0, 3.0}
    assert set(np.unique(out["object"])) <= {-1.0, float(index)}
