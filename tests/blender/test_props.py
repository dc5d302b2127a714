"""Settings on objects and scenes."""

from __future__ import annotations

import bpy
import pytest
from blender_helpers import add_hole


def test_properties_survive_save_and_reload(scene, tmp_path):
    hole = add_hole((1, 0, 0), mass=2.5, spin=-0.7)
    hole.gravlensx.disk_enabled = True
    hole.gravlensx.disk_outer_radius = 22.0
    scene.gravlensx.tolerance = 1e-7
    scene.gravlensx.units_per_mass = 0.5
    scene.gravlensx.method = "RK4"
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    h = next(o for o in bpy.data.objects if o.gravlensx.is_black_hole)
    assert h.gravlensx.mass == pytest.approx(2.5) and h.gravlensx.spin == pytest.approx(-0.7)
    assert h.gravlensx.disk_enabled and h.gravlensx.disk_outer_radius == pytest.approx(22.0)
    sc = bpy.context.scene.gravlensx
    assert sc.tolerance == pytest.approx(1e-7) and sc.units_per_mass == pytest.approx(0.5) and sc.method == "RK4"


def test_the_classical_method_ids_are_the_cores_methods(installed):
    from bl_ext.user_default.gravlensx import props

    import gravlensx._core as core

    assert {item[0].lower() for item in props.METHODS} - {"auto", "neural"} == set(core.METHODS)
