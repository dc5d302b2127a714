"""Traces on a worker thread: cancelling, and one job at a time."""

from __future__ import annotations

import threading

import bpy
import numpy as np
import pytest
from blender_helpers import add_hole, compositor, look_along_y


def test_cancelling_leaves_the_previous_background_and_scene_unchanged(scene):
    from bl_ext.user_default.gravlensx import frame, images, jobs

    import gravlensx

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    frame.trace_frame(scene)
    img = bpy.data.images[images.BACKGROUND_IMAGE]
    before = np.array(img.pixels[:])
    tree = compositor(scene)
    scene.camera.location.x += 1.0
    bpy.context.view_layer.update()
    with pytest.raises(gravlensx.Cancelled):
        frame.trace_frame(scene, progress=lambda done, total: False)
    # The same through the background job a modal operator uses.
    job = jobs.TraceJob(frame.Frame(scene)).start()
    job.cancel()
    assert job.wait()
    assert isinstance(job.error, gravlensx.Cancelled) and job.result is None
    assert np.array_equal(np.array(bpy.data.images[images.BACKGROUND_IMAGE].pixels[:]), before)
    assert compositor(scene) == tree
    # Not cancelled, the job delivers a result the main thread applies.
    job = jobs.TraceJob(frame.Frame(scene)).start()
    assert job.wait() and job.error is None
    job.frame.apply(scene, job.result)
    assert not np.array_equal(np.array(bpy.data.images[images.BACKGROUND_IMAGE].pixels[:]), before)


def test_two_traces_at_once_are_refused_not_interleaved(scene):
    from bl_ext.user_default.gravlensx import frame, jobs

    import gravlensx

    look_along_y(scene.camera, (0, -30, 0))
    add_hole((0, 0, 0))
    scene.gravlensx.enabled = True
    gate = threading.Event()

    class Held:
        """A job that runs until the test lets it go."""

        def compute(self, progress):
            gate.wait()
            return "done"

    first = jobs.TraceJob(Held()).start()
    with pytest.raises(jobs.JobBusy, match="already running"):
        jobs.TraceJob(frame.Frame(scene)).start()
    gate.set()
    assert first.wait() and first.result == "done"
    second = jobs.TraceJob(frame.Frame(scene))
    second.start().cancel()
    assert second.wait() and isinstance(second.error, gravlensx.Cancelled)
