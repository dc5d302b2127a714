"""One frame, from bpy to Blender's images: before each frame is rendered
(F12, animation, or ``blender -b file.blend -a`` on a farm) the frame's plan
is read on the main thread (`Frame`), traced anywhere (`Frame.compute`) and
applied on the main thread (`Frame.apply`): Output Image writes the lensed
background and composites the scene's own render over it, Environment puts
it in the World, Lensed Scene writes the lensing map that the custom camera
follows and adds the disks' emission over the render. A frame whose holes,
camera and settings did not change reuses the previous result; a Lensed
Scene map found on disk (another session, a farm node) is used as it is."""

from __future__ import annotations

import json
import os

import bpy
import numpy as np

import gravlensx

from . import compositor, errors, export, geometry, images, jobs, lensed, plan
from .errors import SceneError
from .geometry import SceneGeometry
from .images import BACKGROUND_IMAGE, ENVIRONMENT_IMAGE, PASS_IMAGES, result_image, write_pixels
from .state import SESSION

# What the add-on changed and puts back when the background is switched off
# (a custom property, so it survives saving the .blend).
FILM_KEY = "gravlensx_user_film_transparent"
ERROR_COLOUR = (1.0, 0.0, 1.0, 1.0)  # what a frame that could not be traced shows


def composite(scene: bpy.types.Scene, on_top: bool = False) -> bpy.types.Node:
    """The compositor wired for the output (compositor.ensure_compositor).
    Returns the node showing our image."""
    return compositor.ensure_compositor(scene, on_top)


def sync(scene: bpy.types.Scene) -> None:
    """Set the scene up for its GravLensX settings, whatever they were before:
    enabled with Output Image, the compositor wired and the film transparent;
    with Output Lensed Scene (where this Blender has custom cameras), the
    camera lensing and the disks' emission added in the compositor;
    otherwise the user's compositing, film transparency and cameras, and
    (unless the output is Environment) the user's World background."""
    s = scene.gravlensx
    image = s.enabled and s.output == "IMAGE"
    lensing = s.enabled and s.output == "SCENE" and lensed.unsupported(scene) is None
    if image or lensing:
        composite(scene, on_top=lensing)
    else:
        compositor.restore_compositor(scene)
    if image:
        if FILM_KEY not in scene:
            scene[FILM_KEY] = scene.render.film_transparent
        scene.render.film_transparent = True
    elif FILM_KEY in scene:
        scene.render.film_transparent = bool(scene[FILM_KEY])
        del scene[FILM_KEY]
    if lensing and scene.camera is not None and scene.camera.type == "CAMERA":
        lensed.ensure_camera(scene.camera.data)
        lensed.remove_near_scene(scene)
    elif not lensing:
        lensed.restore(scene)
    if not (s.enabled and s.output == "ENVIRONMENT"):
        compositor.restore_world_environment(scene)


class Frame:
    """What one frame needs traced, read from bpy on the main thread."""

    def __init__(self, scene: bpy.types.Scene, depsgraph=None):
        s = scene.gravlensx
        self.environment = s.output == "ENVIRONMENT"
        self.lensed = s.output == "SCENE"
        if self.lensed and (why := lensed.unsupported(scene)) is not None:
            raise SceneError("output", why)
        height = s.environment_height if self.environment else None
        self.desc, self.settings = plan.render_plan(
            scene, depsgraph, environment=self.environment, environment_height=height
        )
        self.geometry: SceneGeometry | None = None
        lens = None
        if self.lensed:
            self.geometry = self._lensed_geometry(scene, depsgraph)
            g = self.geometry
            lens = [s.map_scale, s.units_per_mass, scene.camera.data.clip_start, g.digest, g.reaches_beyond]
        # Neural: the fields are loaded (or trained again) by `compute`, off the main thread.
        self.fields_preset = plan.neural_preset(scene) if self.settings["method"] == "neural" else None
        self.key = json.dumps([self.desc, self.settings, self.environment, lens], sort_keys=True)
        self.map = None
        if self.geometry is not None:
            sky_alone = not self.geometry.reaches_beyond
            self.map = lensed.LensMap(scene, depsgraph, self.desc, self.key, sky_alone)
        self.depsgraph = depsgraph

    def _lensed_geometry(self, scene: bpy.types.Scene, depsgraph) -> SceneGeometry:
        """Lensed Scene: the objects camera rays can meet, and the far
        boundary beyond which Cycles takes the rays straight. Neural fields
        do not meet geometry: a frame with objects inside the boundary is
        traced classically (with a line in the console saying so)."""
        far = geometry.far_radius(self.desc, geometry.pixel_angle(self.desc["camera"]))
        found = geometry.scene_geometry(scene, depsgraph, self.desc["camera"]["position"], far)
        if found.meshes and self.settings["method"] == "neural":
            count = f"{len(found.meshes)} object" + ("s" if len(found.meshes) != 1 else "")
            print(
                f"GravLensX: frame {scene.frame_current}: neural fields do not meet the scene's "
                f"{count}; its lensing map is traced classically"
            )
            self.desc = export.scene_to_dict(scene, depsgraph)
            self.settings = plan.classical_settings(scene)
        if self.settings["method"] != "neural":  # fields keep the sky they were trained with
            self.desc["sky"]["radius"] = far
        return found

    @property
    def image_name(self) -> str:
        return ENVIRONMENT_IMAGE if self.environment else BACKGROUND_IMAGE

    def unchanged(self) -> bool:
        if self.map is not None:
            return self.key == SESSION.last_key and self.map.on_disk()
        return self.key == SESSION.last_key and bpy.data.images.get(self.image_name) is not None

    def use_map(self, scene: bpy.types.Scene) -> None:
        """Lensed Scene: render through this frame's map (written, or found on disk)."""
        assert self.map is not None
        sync(scene)
        composite(scene, True).image = self.map.use(scene, self.depsgraph)
        SESSION.last_key = self.key

    def compute(self, progress=None):
        """Trace (any thread: touches no bpy data). Raises gravlensx.Cancelled."""
        settings = dict(self.settings)
        if self.lensed:
            passes = list(lensed.PASSES)
            # The camera samples the map at every Cycles sample, which
            # antialiases it: the map holds each pixel's own ray.
            settings["antialias"] = False
        else:
            passes = ["combined"] if self.environment else ["combined", *PASS_IMAGES]
        if self.fields_preset is not None:
            settings["fields"] = plan.usable_fields(self.desc, self.fields_preset, settings["fields"])
        if self.geometry is not None and self.geometry.meshes:
            settings["geometry"] = self.geometry.meshes
        return gravlensx.render(self.desc, passes=passes, progress=progress, **settings)

    def apply(self, scene: bpy.types.Scene, result) -> dict:
        """Write a finished result into Blender (main thread only)."""
        if self.map is not None:
            self.map.write(result)
            self.use_map(scene)
            SESSION.last_stats = result.stats
            return result.stats
        cam = self.desc["camera"]
        if not self.environment and scene.gravlensx.save_passes and SESSION.rendering:
            try:
                save_passes(scene, result)
            except OSError as e:  # a full disk or a read-only folder must not stop the render
                print(f"GravLensX: passes of frame {scene.frame_current} not saved: {e}")
        # Each pass is let go once it is in its Blender image, so the frame
        # never holds every pass twice (docs/blender.md, Memory).
        img = result_image(self.image_name, cam["width"], cam["height"])
        write_pixels(img, result.pop("combined"))
        sync(scene)
        if self.environment:
            compositor.ensure_world_environment(scene, img)
        else:
            composite(scene).image = img
            for name, (label, colorspace) in PASS_IMAGES.items():
                image = result_image(images.OWN_IMAGE_PREFIX + label, cam["width"], cam["height"], colorspace)
                write_pixels(image, result.pop(name))
        SESSION.last_key, SESSION.last_stats = self.key, result.stats
        return result.stats


def save_passes(scene: bpy.types.Scene, result) -> list[str]:
    """Write every pass beside the frame's render output: one multilayer EXR
    <output>_gravlensx.exr (layer GravLensX, a pass each), or, where no
    OpenImageIO is available, an EXR per pass <output>_gravlensx_<pass>.exr.
    Linear floats; data passes as they are; each file written atomically
    (a farm worker killed mid-write leaves none). Returns the files written."""
    base = bpy.path.abspath(scene.render.frame_path(frame=scene.frame_current))
    stem = os.path.splitext(base)[0]
    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    passes = {name: result[name] for name in ("combined", *PASS_IMAGES)}
    if images.openimageio() is not None:
        path = f"{stem}_gravlensx.exr"
        images.write_multilayer(path, passes)
        return [path]
    written = []
    for name, pixels in passes.items():
        path = f"{stem}_gravlensx_{name}.exr"
        images.save_image(path, pixels)
        written.append(path)
    return written


def trace_frame(scene: bpy.types.Scene, depsgraph=None, progress=None) -> dict | None:
    """Trace this frame's lensed background into its image and wait for it.
    Returns the core's stats, or None when nothing changed since the last
    traced frame. A cancelled trace (progress returning False) raises
    gravlensx.Cancelled and leaves every image and setting as it was; while
    another trace runs (a background job) this one waits for it first."""
    frame = Frame(scene, depsgraph)
    if frame.unchanged():
        return None
    if frame.map is not None and frame.map.on_disk():  # traced before (this session or another, or a farm node)
        frame.use_map(scene)
        return None
    running = jobs.running()
    if running is not None:
        running.wait()
    return frame.apply(scene, frame.compute(progress))


def summary(stats: dict) -> str:
    """One line for the status bar and the console: rays and time, and with
    neural fields and fallback the share of the traced rays the classical
    tracer took (flagged ones, and through the map the rays between them)."""
    text = f"{stats['rays']} rays in {stats['seconds']:.1f} s"
    if stats.get("method") == "neural" and stats.get("fallback"):
        classical = stats.get("flagged", 0) + stats.get("classical_direct", 0)
        # Every trace counts: a far node the map traced twice is two.
        traced = max(stats.get("traced", 0) + stats.get("retraced", 0), 1)
        text += f", {100 * classical / traced:.0f} % of {traced} traced rays classical (not trusted to the fields)"
    return text


def mark_failed(scene: bpy.types.Scene) -> None:
    """A frame that could not be traced shows magenta, never a stale
    background (Lensed Scene: no lensed rays, black)."""
    if scene.gravlensx.output == "SCENE":
        lensed.blank(scene)
        return
    w, h = export.resolution(scene)
    img = result_image(BACKGROUND_IMAGE, w, h)
    write_pixels(img, np.broadcast_to(np.array(ERROR_COLOUR, np.float32), (h, w, 4)))
    if scene.gravlensx.output == "IMAGE":
        composite(scene).image = img


def trace_for_render(scene: bpy.types.Scene, depsgraph=None) -> None:
    """trace_frame for the render handlers: progress for the status bar and
    the farm log; a frame that cannot be traced gives a message (console,
    panel, status bar) and a magenta background, never a traceback or a stale
    image."""
    step = {"next": 0.25}
    frame_no = scene.frame_current

    def report(done: int, total: int) -> None:
        if total:
            SESSION.progress_text = (
                f"GravLensX: tracing the lensed background of frame {frame_no}: {100 * done // total}%"
            )
        # Farm logs and the console see long traces advance.
        if total and done / total >= step["next"] and done < total:
            print(f"GravLensX: frame {frame_no}: {100 * done // total}% traced")
            step["next"] += 0.25

    try:
        stats = trace_frame(scene, depsgraph, progress=report)
        if stats is not None:
            print(f"GravLensX: frame {frame_no}: {summary(stats)}, {stats['failed']} failed")
        SESSION.last_error = None
    except Exception as e:
        SESSION.last_key = None
        errors.report(f"frame {frame_no} not traced", e)
        with errors.guarded(f"frame {frame_no} not traced"):
            mark_failed(scene)
    finally:
        SESSION.progress_text = None
