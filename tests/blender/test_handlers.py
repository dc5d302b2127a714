"""Every callback Blender makes into the add-on (app handlers, timers, draw
callbacks, property updates), forced to fail: no traceback on the console,
the message in the panel (errors.last_error) and the status bar line."""

from __future__ import annotations

import bpy
import pytest
from blender_helpers import add_hole, look_along_y


def boom(*_args, **_kwargs):
    raise RuntimeError("forced failure")


def _addon():
    from bl_ext.user_default import gravlensx

    return gravlensx


def render_pre(monkeypatch, scene):
    monkeypatch.setattr(_addon().frame, "trace_frame", boom)
    _addon().handlers.on_render_pre(scene)


def frame_change_post(monkeypatch, scene):
    monkeypatch.setattr(_addon().frame, "trace_frame", boom)
    monkeypatch.setattr(_addon().state.SESSION, "rendering", True)
    _addon().handlers.on_frame_change_post(scene, None)


def render_pre_marking(monkeypatch, scene):
    # Even the magenta marking of a failed frame fails.
    frame = _addon().frame
    monkeypatch.setattr(frame, "trace_frame", boom)
    monkeypatch.setattr(frame, "mark_failed", boom)
    _addon().handlers.on_render_pre(scene)


def load_post(monkeypatch, scene):
    monkeypatch.setattr(_addon().preview, "stop", boom)
    _addon().handlers.on_load_post(None)


def status_timer(monkeypatch, scene):
    handlers = _addon().handlers
    monkeypatch.setattr(handlers, "set_status", boom)
    monkeypatch.setattr(_addon().state.SESSION, "progress_shown", "GravLensX: tracing")  # so it changes
    assert handlers.show_progress() == 0.25  # the timer keeps running


def preview_timer(monkeypatch, scene):
    preview = _addon().preview
    monkeypatch.setattr(preview, "_find_view", boom)
    monkeypatch.setattr(_addon().state.SESSION.preview, "on", True)
    assert preview._tick() == 0.5
    assert "forced failure" in _addon().state.SESSION.preview.error


def preview_draw(monkeypatch, scene):
    monkeypatch.setattr(_addon().preview, "_draw_pixels", boom)
    _addon().preview._draw()


def overlay_draw(monkeypatch, scene):
    from gpu_standin import Recorder

    Recorder(viewport=(0, 0, 100, 100)).install(monkeypatch)
    monkeypatch.setattr(_addon().overlay, "hole_lines", boom)
    _addon().overlay.draw()


def property_update(monkeypatch, scene):
    monkeypatch.setattr(_addon().frame, "sync", boom)
    scene.gravlensx.enabled = True  # Blender would print an update callback's traceback


CALLBACKS = [
    render_pre,
    frame_change_post,
    render_pre_marking,
    load_post,
    status_timer,
    preview_timer,
    preview_draw,
    overlay_draw,
    property_update,
]


@pytest.mark.parametrize("callback", CALLBACKS, ids=[c.__name__ for c in CALLBACKS])
def test_an_error_in_a_callback_is_a_message_not_a_traceback(scene, monkeypatch, capfd, callback):
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.output = "IMAGE"
    if callback is not property_update:
        scene.gravlensx.enabled = True
    capfd.readouterr()
    callback(monkeypatch, scene)  # must not raise
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err, out + err
    errors, handlers = _addon().errors, _addon().handlers
    assert "forced failure" in errors.last_error()
    assert "forced failure" in out  # one line for the console and farm logs
    assert handlers.status_line() == f"GravLensX: {errors.last_error()}"


def test_a_failed_frame_is_marked_magenta_and_the_next_good_one_clears_the_message(scene, monkeypatch):
    frame, errors, handlers = _addon().frame, _addon().errors, _addon().handlers
    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    monkeypatch.setattr(frame, "trace_frame", boom)
    handlers.on_render_pre(scene)
    img = bpy.data.images[_addon().images.BACKGROUND_IMAGE]
    assert tuple(img.pixels[:4]) == pytest.approx(frame.ERROR_COLOUR)
    assert errors.last_error() == "frame 1 not traced: RuntimeError: forced failure"
    monkeypatch.undo()
    handlers.on_render_pre(scene)
    assert errors.last_error() is None and handlers.status_line() is None


def test_the_panel_shows_a_scene_errors_field_and_message_as_recorded(scene):
    """A SceneError, from the core or from the add-on's own checks, reaches the
    panel as (what: field, message), read from the exception, not split out of its text."""
    from bl_ext.user_default.gravlensx import errors

    import gravlensx

    errors.report("frame 3 not traced", gravlensx.SceneError("black_holes[0].mass", "must be > 0: got -1"))
    assert errors.last_error_lines() == ("frame 3 not traced: black_holes[0].mass", "must be > 0: got -1")
    assert errors.last_error() == "frame 3 not traced: black_holes[0].mass: must be > 0: got -1"
    errors.report("render", errors.SceneError("camera", "the scene has no camera"))
    assert errors.last_error_lines() == ("render: camera", "the scene has no camera")
    errors.report("render", RuntimeError("a: b"))
    assert errors.last_error_lines() == ("render", "RuntimeError: a: b")
