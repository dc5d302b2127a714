"""Every callback Blender makes into the add-on on its own: the app handlers
(render, frame change, file load), the status-bar timer and the property
updates that rewire the scene. Each body runs under errors.guarded, so
nothing here lets a traceback reach the console.

Blender calls render_pre before it evaluates an animation frame, then
frame_change_post with the render's evaluated depsgraph: a still is traced in
render_pre, every animation frame again (when it changed) in frame_change_post.
A frame of an F12 or animation render is traced in Blender's render thread,
which must not touch the UI; the main thread's event loop keeps running, and
a timer there shows the latest progress (or the last error) in the status bar."""

from __future__ import annotations

import threading

import bpy
from bpy.app.handlers import persistent

from . import frame, preview
from .errors import guarded
from .state import SESSION


def reset() -> None:
    """Stop the preview and forget everything traced, keeping a job whose
    thread still runs (it is cancelled; `jobs.running` sees it until it ends)."""
    preview.stop()
    if SESSION.job is not None:
        SESSION.job.cancel()
    SESSION.forget_all()


def settings_changed(scene: bpy.types.Scene) -> None:
    """Property update (enabled, output): rewire, and trace the next frame anew."""
    with guarded("settings"):
        frame.sync(scene)
        SESSION.forget_frames()


@persistent
def on_load_post(*_args) -> None:
    with guarded("opening the file"):
        reset()


@persistent
def on_render_init(scene, *_args):
    SESSION.rendering = True


@persistent
def on_render_end(scene, *_args):
    SESSION.rendering = False


@persistent
def on_render_pre(scene, *_args):
    with guarded("render"):
        if not scene.gravlensx.enabled:
            return
        # A file saved by another Blender version may be wired its way.
        frame.sync(scene)
        # Scripts (and farms) render synchronously on the main thread, perhaps
        # right after moving things: evaluate there. An interactive F12 calls this
        # from its render thread, where the objects' matrices are already current
        # and evaluating a depsgraph is not safe.
        on_main = threading.current_thread() is threading.main_thread()
        depsgraph = bpy.context.evaluated_depsgraph_get() if on_main and bpy.context.view_layer else None
        frame.trace_for_render(scene, depsgraph)


@persistent
def on_frame_change_post(scene, depsgraph=None):
    with guarded("render"):
        if SESSION.rendering and scene.gravlensx.enabled:
            frame.trace_for_render(scene, depsgraph)


def set_status(text: str | None) -> None:
    workspace = bpy.context.workspace
    if workspace is not None:
        workspace.status_text_set(text)  # None restores the normal status bar


def status_line() -> str | None:
    if SESSION.progress_text is not None:
        return SESSION.progress_text
    return f"GravLensX: {SESSION.last_error}" if SESSION.last_error else None


def show_progress() -> float:
    """Timer (main thread): put the render thread's trace progress in the status bar."""
    with guarded("status bar"):
        text = status_line()
        if text != SESSION.progress_shown:
            SESSION.progress_shown = text
            set_status(text)
    return 0.25


HANDLERS = (
    ("render_init", on_render_init),
    ("render_complete", on_render_end),
    ("render_cancel", on_render_end),
    ("render_pre", on_render_pre),
    ("frame_change_post", on_frame_change_post),
    ("load_post", on_load_post),
)


def attach():
    for name, fn in HANDLERS:
        getattr(bpy.app.handlers, name).append(fn)
    if not bpy.app.background:
        bpy.app.timers.register(show_progress, first_interval=1.0, persistent=True)


def detach():
    for name, fn in HANDLERS:
        registered = getattr(bpy.app.handlers, name)
        while fn in registered:
            registered.remove(fn)
    if bpy.app.timers.is_registered(show_progress):
        bpy.app.timers.unregister(show_progress)
    reset()
