"""Operators: add a black hole (an empty whose display size is its horizon),
trace the current frame or render it with a progress bar (Esc cancels),
switch the live preview, train neural fields, install torch."""

import math
import os
from typing import TYPE_CHECKING

import bpy
from bpy.props import FloatProperty, FloatVectorProperty

import gravlensx

from . import export, frame, jobs, neural_setup, orbit, plan, preview, ui
from .state import SESSION


class GRAVLENSX_OT_black_hole_add(bpy.types.Operator):
    """Add a black hole at the 3D cursor"""

    bl_idname = "gravlensx.black_hole_add"
    bl_label = "Black Hole"
    bl_options = {"REGISTER", "UNDO"}

    # No hard limits here: out-of-range values are refused with a message
    # instead of being clamped silently.
    location: FloatVectorProperty(name="Location", subtype="TRANSLATION", size=3)
    mass: FloatProperty(name="Mass", default=1.0)
    spin: FloatProperty(name="Spin a/M", default=0.0)

    def execute(self, context):
        if not (self.mass > 0 and math.isfinite(self.mass)):
            self.report({"ERROR"}, f"mass: must be positive, got {self.mass}")
            return {"CANCELLED"}
        if not (abs(self.spin) <= 1.0):
            self.report({"ERROR"}, f"spin: |a/M| must be at most 1, got {self.spin}")
            return {"CANCELLED"}

        units = context.scene.gravlensx.units_per_mass
        obj = bpy.data.objects.new("Black Hole", None)
        obj.empty_display_type = "SPHERE"
        # The horizon's Euclidean extent in the equatorial plane, √(r₊² + a²).
        a = abs(self.spin) * self.mass
        obj.empty_display_size = math.hypot(gravlensx.kerr_radii(self.mass, a)["horizon"], a) * units
        obj.location = self.location
        obj.gravlensx.is_black_hole = True
        obj.gravlensx.mass = self.mass
        obj.gravlensx.spin = self.spin
        context.collection.objects.link(obj)
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        return {"FINISHED"}

    def invoke(self, context, event):
        self.location = context.scene.cursor.location
        return self.execute(context)


class JobModal:
    """What a modal operator running one jobs.TraceJob needs: start it with a
    progress bar and a timer, drain its events, cancel on Esc, clean up.
    Subclasses say how far the job is (`job_fraction`) and what to do with
    its outcome (`job_finished`)."""

    _job = None
    _timer = None
    timer_interval = 0.1

    if TYPE_CHECKING:
        # Provided by bpy.types.Operator, which every subclass also derives from.
        def report(self, type: set[str], message: str) -> None: ...

    def start_job(self, context, work):
        try:
            self._job = jobs.TraceJob(work).start()
        except jobs.JobBusy as e:
            self.report({"WARNING"}, str(e))
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(self.timer_interval, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        assert job is not None, "modal handler added only by start_job, after the job started"
        if event.type == "ESC":
            job.cancel()
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        finished = job.poll()
        context.window_manager.progress_update(int(1000 * self.job_fraction(context, job.progress)))
        if not finished:
            return {"RUNNING_MODAL"}
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        return self.job_finished(context, job)

    def job_fraction(self, context, progress: tuple) -> float:
        raise NotImplementedError

    def job_finished(self, context, job):
        raise NotImplementedError


class TraceFrame(JobModal):
    """Trace the current frame (a job with progress when interactive), then
    render it when `render_after`. Shared by two operators that do not
    subclass each other: Blender binds a registered operator's callbacks to
    its class, and registering a subclass of it rebinds them."""

    if TYPE_CHECKING:
        render_after: bool  # each operator declares it as a property

    def execute(self, context):
        # Without an event loop (scripts, background mode) trace in place.
        try:
            stats = frame.trace_frame(context.scene, context.evaluated_depsgraph_get())
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, "unchanged" if stats is None else frame.summary(stats))
        return {"FINISHED"}

    def invoke(self, context, event):
        try:
            work = frame.Frame(context.scene, context.evaluated_depsgraph_get())
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if not work.unchanged() and work.map is not None and work.map.on_disk():
            work.use_map(context.scene)  # Lensed Scene: this frame's map was traced before
        if work.unchanged():
            if self.render_after:
                bpy.ops.render.render("INVOKE_DEFAULT")
            return {"FINISHED"}
        return self.start_job(context, work)

    def job_fraction(self, context, progress):
        done, total = progress
        return done / max(total, 1)

    def job_finished(self, context, job):
        if job.error is not None:
            if isinstance(job.error, gravlensx.Cancelled):
                self.report({"INFO"}, "Cancelled: the previous background is unchanged")
            else:
                self.report({"ERROR"}, str(job.error))
            return {"CANCELLED"}
        job.frame.apply(context.scene, job.result)
        self.report({"INFO"}, frame.summary(job.result.stats))
        if self.render_after:
            # The frame is unchanged now, so the render's own handler reuses it.
            bpy.ops.render.render("INVOKE_DEFAULT")
        return {"FINISHED"}


class GRAVLENSX_OT_trace_background(TraceFrame, bpy.types.Operator):
    """Trace the lensed background of the current frame in the background, with progress (Esc cancels)"""

    bl_idname = "gravlensx.trace_background"
    bl_label = "Trace Lensed Background"

    render_after: bpy.props.BoolProperty(
        name="Render After", default=False, description="Render the image (F12) once the background is traced"
    )


class GRAVLENSX_OT_render_lensed(TraceFrame, bpy.types.Operator):
    """Trace the lensed background with a progress bar (Esc cancels), then render the image"""

    bl_idname = "gravlensx.render_lensed"
    bl_label = "Render Lensed Image"

    render_after: bpy.props.BoolProperty(default=True, options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        # Bound to F12 (ui.KEYMAP): with GravLensX off, F12 falls through to Blender's own render.
        return context.scene is not None and context.scene.gravlensx.enabled

    def execute(self, context):
        # Scripts: trace in place, then a blocking render (its handler reuses the trace).
        result = super().execute(context)
        if result == {"FINISHED"}:
            bpy.ops.render.render()
        return result


class GRAVLENSX_OT_animate_orbit(bpy.types.Operator):
    """Carry the camera round its orbit over the frames at the hole's Kepler speed"""

    bl_description = (
        "Carry the camera round its orbit over the frames at the hole's Kepler speed, from this frame on, "
        "with no keyframes (a driven pivot at the hole; run again after moving the camera)"
    )
    bl_idname = "gravlensx.animate_orbit"
    bl_label = "Animate Orbit"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.scene.gravlensx.camera_motion == "ORBIT"

    def execute(self, context):
        try:
            pivot = orbit.animate(context.scene)
        except ValueError as e:  # SceneError: names the setting at fault
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{context.scene.camera.name} orbits with {pivot.name}")
        return {"FINISHED"}


class GRAVLENSX_OT_preview_toggle(bpy.types.Operator):
    # Blender shows the docstring verbatim as the tooltip: the backslash keeps it one line.
    """Show a live low-resolution lensed image of the 3D view, refreshed in the background when holes or \
the view change"""

    bl_idname = "gravlensx.preview_toggle"
    bl_label = "Lensed Preview"

    def execute(self, context):
        if bpy.app.background:
            self.report({"ERROR"}, "The lensed preview needs a viewport (not available in background mode)")
            return {"CANCELLED"}
        if preview.running():
            preview.stop()
        else:
            preview.start()
        for area in context.screen.areas if context.screen else ():
            area.tag_redraw()
        return {"FINISHED"}


class TrainWork:
    """Training neural fields for the current frame's spacetime. Built on the
    main thread (reads bpy); `compute` runs on the worker thread."""

    def __init__(self, scene, depsgraph=None):
        self.desc = export.scene_to_dict(scene, depsgraph, sky_at_origin=True)
        self.preset = plan.neural_preset(scene)
        self.path = plan.fields_path(scene, self.desc)

    def compute(self, progress=None):
        return plan.train_fields(self.desc, self.preset, self.path, progress)


def _train_summary(fields, path) -> str:
    rec = fields.record
    return f"Fields trained in {rec['seconds'] / 60:.1f} min ({rec['device']}), saved as {os.path.basename(path)}"


class GRAVLENSX_OT_train_fields(JobModal, bpy.types.Operator):
    # Blender shows the docstring verbatim as the tooltip: the backslash keeps it one line.
    """Train neural geodesic fields for this spacetime (holes and sky of the current frame) and save them in \
the fields folder; Esc cancels"""

    bl_idname = "gravlensx.train_fields"
    bl_label = "Train Fields"
    timer_interval = 0.25

    def _work(self, context):
        try:
            plan.neural()
        except ImportError as e:
            self.report({"ERROR"}, neural_setup.missing_message() or str(e))
            return None
        try:
            # The scene as it is now (its own values): what trace_frame and the
            # render handlers export for this frame too, so the hashes agree.
            return TrainWork(context.scene)
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return None

    def execute(self, context):
        # Scripts and background mode: train in place.
        work = self._work(context)
        if work is None:
            return {"CANCELLED"}
        try:
            fields = work.compute()
        except ValueError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, _train_summary(fields, work.path))
        return {"FINISHED"}

    def invoke(self, context, event):
        work = self._work(context)
        if work is None:
            return {"CANCELLED"}
        return self.start_job(context, work)

    def job_fraction(self, context, progress):
        status = progress[0] if progress and isinstance(progress[0], dict) else None
        if status is None:
            return 0.0
        context.workspace.status_text_set(
            f"GravLensX: {status['phase']} — {100 * status['fraction']:.0f}%, loss {status['loss']:.4g}, "
            f"{status['rays_per_second']:,.0f} rays/s, ETA {status['eta_seconds']:.0f} s (Esc cancels)"
        )
        return status["fraction"]

    def job_finished(self, context, job):
        context.workspace.status_text_set(None)
        if job.error is not None:
            self.report({"ERROR"}, str(job.error))
            return {"CANCELLED"}
        if not job.result.complete:
            self.report({"INFO"}, "Training cancelled: nothing was saved")
            return {"CANCELLED"}
        self.report({"INFO"}, _train_summary(job.result, job.frame.path))
        return {"FINISHED"}


class GRAVLENSX_OT_install_torch(JobModal, bpy.types.Operator):
    """Install torch==2.13.0 into Blender's Python (what the neural fields are built against); Esc cancels"""

    bl_idname = "gravlensx.install_torch"
    bl_label = "Install torch"
    timer_interval = 0.25

    index_url: bpy.props.StringProperty(
        name="Index URL", default="", description="Package index to install from (empty: the Preferences' one)"
    )

    def _work(self, context):
        url = self.index_url or ui.preferences(context).torch_index_url
        return neural_setup.InstallWork(url)

    def _finish(self, message: str, error: bool):
        SESSION.install_message = ("ERROR: " if error else "") + message
        self.report({"ERROR" if error else "INFO"}, message)
        return {"CANCELLED" if error else "FINISHED"}

    def execute(self, context):
        # Scripts and background mode: install in place.
        try:
            return self._finish(self._work(context).compute(), False)
        except (OSError, RuntimeError) as e:
            return self._finish(str(e), True)

    def invoke(self, context, event):
        SESSION.install_message = None
        return self.start_job(context, self._work(context))

    def job_fraction(self, context, progress):
        status = progress[0] if progress and isinstance(progress[0], dict) else None
        if status is None:
            return 0.0
        context.workspace.status_text_set(f"GravLensX: installing torch — {status['phase']} (Esc cancels)")
        return status["fraction"]

    def job_finished(self, context, job):
        context.workspace.status_text_set(None)
        if job.error is not None:
            return self._finish(str(job.error), True)
        return self._finish(job.result, False)


CLASSES = (
    GRAVLENSX_OT_black_hole_add,
    GRAVLENSX_OT_trace_background,
    GRAVLENSX_OT_render_lensed,
    GRAVLENSX_OT_animate_orbit,
    GRAVLENSX_OT_preview_toggle,
    GRAVLENSX_OT_train_fields,
    GRAVLENSX_OT_install_torch,
)
