"""Viewport overlay for black holes: horizon, photon orbits, disk annulus and
spin axis, drawn with the gpu module. The handler is never added in
background mode (gpu calls fail there); the geometry is plain Python, and
tests run the draw code against a recording stand-in for gpu."""

from __future__ import annotations

import math

import bpy
import gpu
from gpu_extras.batch import batch_for_shader
from mathutils import Matrix, Vector

import gravlensx

from .errors import guarded

_handle = None

COLOURS = {
    "horizon": (0.0, 0.0, 0.0, 1.0),
    "photon": (1.0, 0.75, 0.2, 0.9),
    "disk": (1.0, 0.45, 0.1, 0.8),
    "axis": (0.3, 0.7, 1.0, 1.0),
}


def circle(frame: Matrix, radius: float, segments: int = 64) -> list[Vector]:
    """Line-list vertices of a circle of `radius` in the frame's local XY plane."""
    angles = [2 * math.pi * i / segments for i in range(segments + 1)]
    pts = [frame @ Vector((radius * math.cos(t), radius * math.sin(t), 0.0)) for t in angles]
    # Consecutive pairs: pts[1:] is one shorter, so zip stops at the last point.
    return [p for a, b in zip(pts, pts[1:], strict=False) for p in (a, b)]


def hole_lines(obj, units_per_mass: float) -> dict[str, list[Vector]]:
    """World-space line lists for one black hole. Kerr–Schild r maps to the
    Euclidean radius √(r² + a²) in the equatorial plane."""
    p = obj.gravlensx
    m, chi = p.mass, p.spin
    a = abs(chi) * m
    radii = gravlensx.kerr_radii(m, a)
    frame = obj.matrix_world.normalized()
    scale = units_per_mass

    def euclid(r: float) -> float:
        return math.sqrt(r * r + a * a) * scale

    r_plus = radii["horizon"]
    lines: dict[str, list[Vector]] = {"horizon": [], "photon": [], "disk": [], "axis": []}
    for rot in (Matrix.Identity(4), Matrix.Rotation(math.pi / 2, 4, "X"), Matrix.Rotation(math.pi / 2, 4, "Y")):
        lines["horizon"] += circle(frame @ rot, euclid(r_plus))
    for r in (radii["photon_prograde"], radii["photon_retrograde"]):
        lines["photon"] += circle(frame, euclid(r))
    if p.disk_enabled:
        inner = p.disk_inner_radius if p.disk_inner_radius > 0 else radii["isco_prograde"]
        lines["disk"] += circle(frame, inner * scale) + circle(frame, p.disk_outer_radius * scale)
    tip = 2.5 * euclid(r_plus) * (1 if chi >= 0 else -1)
    lines["axis"] += [frame @ Vector((0, 0, 0)), frame @ Vector((0, 0, tip))]
    return lines


LINE_WIDTH = 1.5  # pixels


def draw():
    """POST_VIEW draw handler. Wide lines need the polyline shader (plain
    line widths are not supported on Metal and Vulkan)."""
    with guarded("overlay drawing"):
        _draw_holes()


def _draw_holes():
    scene = bpy.context.scene
    shader = gpu.shader.from_builtin("POLYLINE_UNIFORM_COLOR")
    shader.uniform_float("viewportSize", gpu.state.viewport_get()[2:])
    shader.uniform_float("lineWidth", LINE_WIDTH)
    gpu.state.blend_set("ALPHA")
    try:
        for obj in scene.objects:
            if not obj.gravlensx.is_black_hole or not obj.visible_get():
                continue
            for kind, verts in hole_lines(obj, scene.gravlensx.units_per_mass).items():
                if verts:
                    batch = batch_for_shader(shader, "LINES", {"pos": [tuple(v) for v in verts]})
                    shader.uniform_float("color", COLOURS[kind])
                    batch.draw(shader)
    finally:
        gpu.state.blend_set("NONE")  # whatever draws next starts from the default


def attach():
    global _handle
    if bpy.app.background or _handle is not None:
        return
    _handle = bpy.types.SpaceView3D.draw_handler_add(draw, (), "WINDOW", "POST_VIEW")


def detach():
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
