"""Operators: adding holes, refusing bad values, F12, the preview toggle."""

from __future__ import annotations

import math

import bpy
import pytest
from blender_helpers import add_hole, look_along_y


def test_operator_creates_a_black_hole_sized_to_its_horizon(scene):
    obj = add_hole((1, 2, 3), mass=2.0, spin=0.6)
    assert obj.gravlensx.is_black_hole and obj.type == "EMPTY"
    assert obj.gravlensx.mass == pytest.approx(2.0) and obj.gravlensx.spin == pytest.approx(0.6)
    r_plus = 2.0 * (1 + math.sqrt(1 - 0.36))
    assert obj.empty_display_size == pytest.approx(math.hypot(r_plus, 1.2))
    assert tuple(obj.location) == pytest.approx((1, 2, 3))


@pytest.mark.parametrize(
    "kwargs,field",
    [({"mass": -1.0}, "mass"), ({"mass": 0.0}, "mass"), ({"spin": 1.5}, "spin"), ({"spin": -1.01}, "spin")],
)
def test_bad_values_are_refused_with_a_message(scene, kwargs, field):
    before = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=field):
        bpy.ops.gravlensx.black_hole_add(**kwargs)
    assert len(bpy.data.objects) == before


def test_f12_traces_first_when_enabled_and_is_blenders_own_when_off(scene):
    """F12 is bound (add-on keymap, Screen) to Render Lensed Image, whose
    poll is false while GravLensX is off, so F12 then renders as always; on,
    it traces (with a progress bar and Esc when interactive) and then renders,
    the render's handler reusing that trace."""
    from bl_ext.user_default.gravlensx import frame
    from bl_ext.user_default.gravlensx.state import SESSION

    items = [
        k
        for k in bpy.context.window_manager.keyconfigs.addon.keymaps["Screen"].keymap_items
        if k.idname == "gravlensx.render_lensed"
    ]
    assert len(items) == 1 and (items[0].type, items[0].value) == ("F12", "PRESS")
    assert not bpy.ops.gravlensx.render_lensed.poll()
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    assert bpy.ops.gravlensx.render_lensed.poll()
    rendered = []

    def count(*_args):
        rendered.append(1)

    bpy.app.handlers.render_complete.append(count)
    try:
        assert bpy.ops.gravlensx.render_lensed() == {"FINISHED"}
    finally:
        bpy.app.handlers.render_complete.remove(count)
    assert rendered == [1] and SESSION.last_stats["rays"] == 64 * 48
    assert frame.Frame(scene).unchanged()  # the render reused the trace


def test_preview_toggle_refuses_background_mode_with_a_message(scene):
    with pytest.raises(RuntimeError, match="background mode"):
        bpy.ops.gravlensx.preview_toggle()


def test_trace_lensed_background_traces_from_a_script(scene):
    """The operator's own execute runs (Render Lensed Image shares it without
    subclassing it, which would rebind its callbacks)."""
    from bl_ext.user_default.gravlensx.state import SESSION

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    assert bpy.ops.gravlensx.trace_background() == {"FINISHED"}
    assert SESSION.last_stats is not None and SESSION.last_stats["rays"] == 64 * 48
