"""Live lensed preview in the 3D viewport: while it is on, a timer watches the
view and the holes; when either changes it traces a low-resolution lensed
image of the current view on a worker thread (jobs.TraceJob), coarse first
and then at full preview size once the view holds still, and the viewport
draws each. Nothing is drawn or timed in background mode (no gpu there);
tests drive the timer and the draw code with a stand-in view and gpu."""

from __future__ import annotations

import json
import math

import bpy
import gpu
import numpy as np
from mathutils import Matrix

import gravlensx
from gravlensx import _core

from . import compat, export, jobs, plan
from .errors import SceneError, guarded
from .state import SESSION

PREVIEW_WIDTH = 480  # pixels across; the height follows the view's aspect (the lensing map keeps it interactive)
# A changed view is traced this many pixels across first (a sixteenth of the
# rays: a picture within a frame of the hand), then at PREVIEW_WIDTH once
# the view holds still for that long.
PREVIEW_COARSE_WIDTH = 120
# How often the timer looks while a trace runs or the full frame is still to
# come, and while the preview is up to date (seconds).
BUSY_INTERVAL = 0.01
IDLE_INTERVAL = 0.1
# A preview's accuracy, looser than a render's for speed: the adaptive
# integrator's tolerance floor, the map's exit-direction (rad) and disk-hit
# (M) tolerances.
PREVIEW_TOLERANCE = 1e-4
PREVIEW_MAP_TOLERANCE = 3e-2
PREVIEW_DISK_TOLERANCE = 0.5
# No rays inside samples at edges: a preview keeps up with the hand, the
# final render antialiases the photon rings.
PREVIEW_REFINE = 1


def camera_from_matrices(view_matrix: Matrix, projection_matrix: Matrix, width: int, height: int, units: float) -> dict:
    """The core camera that sees what an OpenGL-style perspective projection
    and view matrix show: position and rotation from the inverse view matrix,
    field of view, off-centre shift and pixel aspect from the projection."""
    p = projection_matrix
    if abs(p[3][3]) > 1e-9:
        raise SceneError("view", "orthographic views have no lensed preview; switch to perspective")
    inv = view_matrix.inverted()
    half_w, half_h = 1.0 / p[0][0], 1.0 / p[1][1]
    # At depth −1 the view's centre sits at (p02·half_w, p12·half_h) on the image plane.
    span = 2.0 * max(half_w, half_h)
    return {
        "position": list(inv.translation / units),
        "rotation": [list(row) for row in inv.to_3x3().normalized()],
        "vfov_deg": math.degrees(2.0 * math.atan(half_h)),
        "width": width,
        "height": height,
        "shift": [p[0][2] * half_w / span, p[1][2] * half_h / span],
        "pixel_aspect": (half_w / half_h) / (width / height),
    }


class PreviewFrame:
    """A Frame-like job description for jobs.TraceJob (no bpy access in compute)."""

    def __init__(self, desc: dict, settings: dict):
        self.desc, self.settings = desc, settings
        self.key = json.dumps([desc, settings], sort_keys=True)

    def compute(self, progress=None):
        return gravlensx.render(self.desc, passes=["combined"], progress=progress, **self.settings)


def encode_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear Rec.709 → sRGB-encoded values in [0, 1] (the core's transfer function)."""
    return _core.linear_to_srgb(np.ascontiguousarray(linear, dtype=np.float32))


def view_frame(scene, region, rv3d, width: int | None = None) -> PreviewFrame:
    """The trace of the view `rv3d` of `region`, `width` pixels across
    (default PREVIEW_WIDTH)."""
    width = width or PREVIEW_WIDTH
    height = max(1, round(width * region.height / max(region.width, 1)))
    cam = camera_from_matrices(rv3d.view_matrix, rv3d.window_matrix, width, height, scene.gravlensx.units_per_mass)
    # Looking through the scene camera, the preview sees with its Camera
    # Motion (aberration, Doppler); a free view has no motion of its own.
    if rv3d.view_perspective == "CAMERA":
        cam = export.with_motion(scene, cam)
    desc = {"black_holes": export.black_holes(scene), "sky": export.sky(scene, cam["position"]), "camera": cam}
    # The preview is always classical: a neural field needs its fixed sky and a trained spacetime.
    settings = plan.classical_settings(scene)
    if settings["method"] == "adaptive":
        settings["tolerance"] = max(settings["tolerance"], PREVIEW_TOLERANCE)
    settings.update(map_tolerance=PREVIEW_MAP_TOLERANCE, disk_tolerance=PREVIEW_DISK_TOLERANCE, refine=PREVIEW_REFINE)
    return PreviewFrame(desc, settings)


def _find_view():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                region = next((r for r in area.regions if r.type == "WINDOW"), None)
                if region is not None:
                    return area, region, area.spaces.active.region_3d
    return None, None, None


def _tick():
    """Timer: collect a finished job, start a new one when the view or scene changed."""
    state = SESSION.preview
    if not state.on:
        return None
    with guarded("preview"):
        return _step(state)
    state.error = SESSION.last_error
    return 0.5


def _step(state) -> float:
    """Collect a finished trace; then, with none running, trace a changed
    view coarsely, or a coarse picture's view at full size. Returns the
    delay to the next tick."""
    area, region, rv3d = _find_view()
    job = state.job
    if job is not None and job.poll():
        state.job = None
        if job.error is None:
            # Bottom row first (the texture's origin); linear, drawn through the scene's view
            # transform, where this Blender can (else sRGB-encoded here).
            rgb = job.result["combined"][..., :3]
            if not compat.draws_scene_linear():
                rgb = encode_srgb(rgb)
            rgba = np.concatenate([rgb, np.ones_like(rgb[..., :1])], axis=-1)
            state.pixels = np.ascontiguousarray(rgba[::-1], dtype=np.float32)
            state.texture = None
            state.error = None
        elif not isinstance(job.error, gravlensx.Cancelled):
            state.error = str(job.error)
        if area is not None:
            area.tag_redraw()
    if region is not None and state.job is None:
        try:
            final = view_frame(bpy.context.scene, region, rv3d)
        except ValueError as e:
            state.error = str(e)
            return 0.5
        # The view is known by its full-size frame; a new one starts coarse.
        if final.key != state.key:
            frame, coarse = view_frame(bpy.context.scene, region, rv3d, PREVIEW_COARSE_WIDTH), True
        elif state.coarse:
            frame, coarse = final, False
        else:
            frame = None
        if frame is not None:
            try:
                state.job = jobs.TraceJob(frame).start()
                state.key, state.coarse = final.key, coarse
            except jobs.JobBusy:
                pass  # a render's trace is running: try again on the next tick
    return BUSY_INTERVAL if state.job is not None or state.coarse else IDLE_INTERVAL


def _draw():
    with guarded("preview drawing"):
        _draw_pixels(SESSION.preview)


def _draw_pixels(state) -> None:
    if state.pixels is None:
        return
    if state.texture is None:
        h, w = state.pixels.shape[:2]
        buf = gpu.types.Buffer("FLOAT", w * h * 4, state.pixels.ravel())
        state.texture = gpu.types.GPUTexture((w, h), format="RGBA16F", data=buf)
    _x, _y, width, height = gpu.state.viewport_get()
    compat.draw_texture(state.texture, width, height, scene_linear=compat.draws_scene_linear())


def start() -> None:
    """Switch the preview on (not in background mode: no viewport there)."""
    if bpy.app.background:
        return
    begin()


def begin() -> None:
    state = SESSION.preview
    if state.on:
        return
    state.on, state.key, state.coarse = True, None, False
    state.handle = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW", "POST_PIXEL")
    bpy.app.timers.register(_tick, first_interval=0.1)


def stop() -> None:
    state = SESSION.preview
    state.on = False
    if state.job is not None:
        state.job.cancel()
    if state.handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(state.handle, "WINDOW")
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    state.handle = state.job = state.pixels = state.texture = None


def running() -> bool:
    return SESSION.preview.on
