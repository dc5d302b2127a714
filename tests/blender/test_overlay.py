"""The viewport overlay: geometry against the Kerr radii, draw code against the
gpu API."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole
from mathutils import Vector


def test_overlay_geometry_matches_the_kerr_radii(scene):
    from bl_ext.user_default.gravlensx import overlay

    import gravlensx

    r = gravlensx.kerr_radii(1.0, 0.0)
    keys = ("horizon", "isco_prograde", "photon_prograde", "photon_retrograde")
    assert tuple(r[k] for k in keys) == pytest.approx((2, 6, 3, 3))
    r = gravlensx.kerr_radii(1.0, 1.0)
    assert tuple(r[k] for k in keys) == pytest.approx((1, 1, 1, 4), abs=1e-6)
    scene.gravlensx.units_per_mass = 2.0
    hole = add_hole((5, 0, 0), mass=1.0, spin=0.6)
    hole.rotation_euler = (0.4, 0.0, 0.0)
    hole.gravlensx.disk_enabled = True
    bpy.context.view_layer.update()
    lines = overlay.hole_lines(hole, 2.0)
    centre = hole.matrix_world.translation
    r_plus = 1 + math.sqrt(1 - 0.36)
    dist = {k: np.array([(v - centre).length for v in verts]) for k, verts in lines.items()}
    assert np.allclose(dist["horizon"], 2 * math.sqrt(r_plus**2 + 0.36), atol=1e-5)
    radii = gravlensx.kerr_radii(1.0, 0.6)
    inner, outer = 2 * radii["isco_prograde"], 2 * 15.0
    assert np.all(np.isclose(dist["disk"], inner, atol=1e-5) | np.isclose(dist["disk"], outer, atol=1e-5))
    assert np.isclose(dist["disk"], inner, atol=1e-5).any() and np.isclose(dist["disk"], outer, atol=1e-5).any()
    for r in (radii["photon_prograde"], radii["photon_retrograde"]):
        assert np.isclose(dist["photon"], 2 * math.sqrt(r * r + 0.36), atol=1e-5).any()
    # The spin axis is the object's local +Z.
    axis = (lines["axis"][1] - lines["axis"][0]).normalized()
    assert (axis - hole.matrix_world.to_3x3() @ Vector((0, 0, 1))).length < 1e-6


def test_overlay_draw_code_runs_against_the_gpu_api(scene, monkeypatch):
    """The overlay's draw handler, run against the gpu stand-in (names, shader,
    uniforms and attributes checked against this Blender's gpu module): one
    line batch per drawn feature of each visible hole, with its colour."""
    from bl_ext.user_default.gravlensx import overlay
    from gpu_standin import Recorder

    with_disk = add_hole((0, 0, 0), spin=0.5)
    with_disk.gravlensx.disk_enabled = True
    plain = add_hole((12, 0, 0))
    hidden = add_hole((-12, 0, 0))
    hidden.hide_set(True)
    rec = Recorder(viewport=(0, 0, 800, 450)).install(monkeypatch)
    overlay.draw()
    expected = [
        (kind, len(verts))
        for obj in (with_disk, plain)
        for kind, verts in overlay.hole_lines(obj, 1.0).items()
        if verts
    ]
    assert [kind for kind, _ in expected].count("disk") == 1 and len(expected) == 7
    assert len(rec.draws) == len(expected)
    for (shader, primitive, count, uniforms), (kind, n) in zip(rec.draws, expected, strict=True):
        assert (shader, primitive, count) == ("POLYLINE_UNIFORM_COLOR", "LINES", n)
        assert uniforms["color"] == overlay.COLOURS[kind]
        assert tuple(uniforms["viewportSize"]) == (800, 450) and uniforms["lineWidth"] == overlay.LINE_WIDTH
    assert rec.state["blend"] == "NONE"  # state restored for whatever draws next
