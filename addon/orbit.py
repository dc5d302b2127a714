"""An orbiting camera without keyframes.

Camera Motion Orbit gives the camera a circular orbit's velocity; this
carries the camera object along that orbit over the frames. The camera is
parented to a pivot empty at the orbited hole, and the pivot's axis-angle
rotation about the hole's spin axis is a driver: (frame − start) × Ω ×
time per frame, Ω the orbit's Kepler rate. A driver of plain arithmetic is
evaluated without Python (Blender's simple expressions), so it works with
auto-run scripts off and on render farms; Cycles, the overlay and every
GravLensX output see the same moving camera.
"""

from __future__ import annotations

import math

import bpy
from mathutils import Matrix, Vector

from . import export
from .errors import SceneError

PIVOT_NAME = "GravLensX Orbit"
# Custom properties on the pivot that its driver reads.
OMEGA_KEY = "gravlensx_omega"  # radians per M of coordinate time
START_KEY = "gravlensx_start_frame"
# The core's own test of a circular orbit's plane (observer.rs): within
# 0.06° of the hole's equatorial plane.
PLANE_TOLERANCE = 1e-3


def spin_axis(hole: bpy.types.Object) -> Vector:
    """The axis the core's orbit turns about (counter-clockwise, prograde):
    the direction of the hole's spin vector, world Z for a hole that does not
    spin (as the core takes it)."""
    p = hole.gravlensx
    if p.spin == 0.0:
        return Vector((0.0, 0.0, 1.0))
    axis = export.local_z(hole)
    return axis if p.spin > 0.0 else -axis


def kepler_rate(mass: float, a: float, r: float) -> float:
    """Ω = dφ/dt of a prograde circular equatorial Kerr orbit of Boyer–Lindquist
    radius r (in M; the Kerr–Schild distance in the plane is √(r² + a²))."""
    return math.sqrt(mass) / (r**1.5 + a * math.sqrt(mass))


def is_pivot(obj: bpy.types.Object | None) -> bool:
    return obj is not None and OMEGA_KEY in obj.keys()


def animate(scene: bpy.types.Scene) -> bpy.types.Object:
    """Carry the scene camera along its orbit from the current frame on;
    returns the pivot. Run again after moving the camera or the hole: the
    orbit restarts from where the camera is."""
    camera = scene.camera
    if camera is None:
        raise SceneError("camera", "the scene has no camera")
    if scene.gravlensx.camera_motion != "ORBIT":
        raise SceneError("camera motion", "set Camera Motion to Orbit first")
    hole = export.orbited_hole(scene)
    held = camera.matrix_world.copy()
    old = camera.parent if is_pivot(camera.parent) else None
    camera.parent = None
    camera.matrix_world = held
    if old is not None and not old.children:
        bpy.data.objects.remove(old)

    units = scene.gravlensx.units_per_mass
    centre = hole.matrix_world.translation.copy()
    axis = spin_axis(hole)
    offset = (held.translation - centre) / units
    if offset.length == 0.0:
        raise SceneError("camera", f"the camera sits at the centre of {hole.name}")
    tilt = math.degrees(math.asin(min(1.0, abs(offset.normalized().dot(axis)))))
    if tilt > math.degrees(PLANE_TOLERANCE):
        why = f"an orbit needs the camera in {hole.name}'s equatorial plane (it is {tilt:.3f}° off)"
        raise SceneError("camera motion", why)
    p = hole.gravlensx
    a = abs(p.spin) * p.mass
    r = math.sqrt(max(offset.length_squared - a * a, 0.0))

    pivot = bpy.data.objects.new(f"{PIVOT_NAME} {hole.name}", None)
    pivot.empty_display_type = "CIRCLE"
    pivot.empty_display_size = offset.length * units
    scene.collection.objects.link(pivot)
    pivot.location = centre
    pivot.rotation_mode = "AXIS_ANGLE"
    pivot.rotation_axis_angle = (0.0, axis.x, axis.y, axis.z)
    pivot[OMEGA_KEY] = kepler_rate(p.mass, a, r)
    pivot[START_KEY] = float(scene.frame_current)
    camera.parent = pivot
    camera.matrix_parent_inverse = Matrix.Translation(centre).inverted()

    driver = pivot.driver_add("rotation_axis_angle", 0).driver
    driver.type = "SCRIPTED"
    for name, id_type, owner, path in (
        ("start", "OBJECT", pivot, f'["{START_KEY}"]'),
        ("omega", "OBJECT", pivot, f'["{OMEGA_KEY}"]'),
        ("dt", "SCENE", scene, "gravlensx.orbit_time_scale"),
    ):
        var = driver.variables.new()
        var.name, var.type = name, "SINGLE_PROP"
        target = var.targets[0]
        target.id_type, target.id, target.data_path = id_type, owner, path
    driver.expression = "(frame - start) * omega * dt"
    return pivot
