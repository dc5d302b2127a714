"""Render integration: before each frame is rendered (F12, animation, or
``blender -b file.blend -a`` on a farm), trace the lensed background for that
frame's camera and holes, write it into an image, and composite the scene's
own render over it through the compositor (``scene.compositing_node_group``),
keeping whatever compositing the user already has. A frame whose holes,
camera and settings did not change reuses the previous result."""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import export

IMAGE_NAME = export.OWN_IMAGE_PREFIX + "Background"
# Passes kept as Blender images for compositors (colour space per pass).
PASS_IMAGES = {
    "sky": ("Sky", "Linear Rec.709"),
    "disk": ("Disk", "Linear Rec.709"),
    "alpha": ("Alpha", "Non-Color"),
    "direction": ("Direction", "Non-Color"),
}
ENV_IMAGE_NAME = export.OWN_IMAGE_PREFIX + "Environment"
GROUP_NAME = "GravLensX Composite"
USER_TREE_KEY = "gravlensx_user_tree"

_last: dict = {"key": None, "stats": None, "error": None}
ERROR_COLOUR = (1.0, 0.0, 1.0, 1.0)  # what a frame that could not be traced shows


def result_image(name: str, width: int, height: int, colorspace: str = "Linear Rec.709") -> bpy.types.Image:
    """A float RGBA image of this size and colour space. The colour space is
    set before pixels are written: changing it regenerates a generated image."""
    img = bpy.data.images.get(name)
    if img is not None and (tuple(img.size) != (width, height) or img.colorspace_settings.name != colorspace):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, width, height, alpha=True, float_buffer=True)
        img.colorspace_settings.name = colorspace
    return img


def as_rgba(pixels: np.ndarray) -> np.ndarray:
    """(H, W, 1|3|4) → (H, W, 4), opaque where there was no alpha."""
    h, w, c = pixels.shape
    if c == 4:
        return pixels
    out = np.ones((h, w, 4), dtype=np.float32)
    out[..., :3] = pixels if c == 3 else pixels[..., :1]
    return out


def write_pixels(img: bpy.types.Image, pixels: np.ndarray) -> None:
    # Our row 0 is the top; Blender's is the bottom.
    img.pixels.foreach_set(np.ascontiguousarray(as_rgba(pixels)[::-1], dtype=np.float32).ravel())
    img.update()


def ensure_compositor(scene: bpy.types.Scene) -> bpy.types.NodeTree:
    """Our compositor tree: the scene's render (or the user's own compositor
    tree, wrapped as a group) alpha-over the lensed background."""
    tree = scene.compositing_node_group
    if tree is not None and tree.name.startswith(GROUP_NAME):
        return tree
    user_tree = tree
    ng = bpy.data.node_groups.new(GROUP_NAME, "CompositorNodeTree")
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    if user_tree is not None:
        ng[USER_TREE_KEY] = user_tree.name  # restored when the background is switched off
    if user_tree is None or not any(i.in_out == "OUTPUT" for i in user_tree.interface.items_tree if i.item_type == "SOCKET"):
        fg = ng.nodes.new("CompositorNodeRLayers").outputs["Image"]
    else:
        group = ng.nodes.new("CompositorNodeGroup")
        group.node_tree = user_tree
        fg = group.outputs[0]
    bg = ng.nodes.new("CompositorNodeImage")
    bg.name = "GravLensX Background"
    bg.image = result_image(IMAGE_NAME, *export.resolution(scene))
    over = ng.nodes.new("CompositorNodeAlphaOver")
    out = ng.nodes.new("NodeGroupOutput")
    ng.links.new(bg.outputs["Image"], over.inputs["Background"])
    ng.links.new(fg, over.inputs["Foreground"])
    ng.links.new(over.outputs["Image"], out.inputs["Image"])
    for i, node in enumerate((bg, over, out)):
        node.location = (300 * i, 0)
    scene.compositing_node_group = ng
    return ng


def restore_compositor(scene: bpy.types.Scene) -> None:
    """Put the user's compositor tree back (when the lensed background is turned off)."""
    tree = scene.compositing_node_group
    if tree is None or not tree.name.startswith(GROUP_NAME):
        return
    user = bpy.data.node_groups.get(tree.get(USER_TREE_KEY, ""))
    scene.compositing_node_group = user


FILM_KEY = "gravlensx_user_film_transparent"


def set_enabled(scene: bpy.types.Scene, enabled: bool) -> None:
    """Wire (or unwire) the compositor when the lensed background is switched;
    the user's film transparency comes back when it is switched off."""
    if enabled and scene.gravlensx.output == "IMAGE":
        if FILM_KEY not in scene:
            scene[FILM_KEY] = scene.render.film_transparent
        ensure_compositor(scene)
        scene.render.film_transparent = True
    elif not enabled:
        restore_compositor(scene)
        if FILM_KEY in scene:
            scene.render.film_transparent = bool(scene[FILM_KEY])
            del scene[FILM_KEY]
    _last.update(key=None, stats=None)


def ensure_world_environment(scene: bpy.types.Scene, image: bpy.types.Image) -> None:
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    if world.node_tree is None:  # Blender < 5 only; 5.x worlds always have nodes
        world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    env = nodes.get("GravLensX Environment") or nodes.new("ShaderNodeTexEnvironment")
    env.name = "GravLensX Environment"
    env.image = image
    background = next((n for n in nodes if n.type == "BACKGROUND"), None) or nodes.new("ShaderNodeBackground")
    links.new(env.outputs["Color"], background.inputs["Color"])
    output = next((n for n in nodes if n.type == "OUTPUT_WORLD"), None) or nodes.new("ShaderNodeOutputWorld")
    if not output.inputs["Surface"].is_linked:
        links.new(background.outputs["Background"], output.inputs["Surface"])


class Frame:
    """What one frame needs traced, read from bpy on the main thread."""

    def __init__(self, scene: bpy.types.Scene, depsgraph=None):
        self.environment = scene.gravlensx.output == "ENVIRONMENT"
        height = scene.gravlensx.environment_height if self.environment else None
        self.desc, self.settings = export.render_plan(scene, depsgraph, environment=self.environment, environment_height=height)
        self.key = json.dumps([self.desc, self.settings, self.environment], sort_keys=True)

    @property
    def image_name(self) -> str:
        return ENV_IMAGE_NAME if self.environment else IMAGE_NAME

    def unchanged(self) -> bool:
        return self.key == _last["key"] and bpy.data.images.get(self.image_name) is not None

    def compute(self, progress=None):
        """Trace (any thread: touches no bpy data). Raises gravlensx.Cancelled."""
        import gravlensx

        passes = ["combined"] if self.environment else ["combined", *PASS_IMAGES]
        return gravlensx.render(self.desc, passes=passes, progress=progress, **self.settings)

    def apply(self, scene: bpy.types.Scene, result) -> dict:
        """Write a finished result into Blender (main thread only)."""
        cam = self.desc["camera"]
        img = result_image(self.image_name, cam["width"], cam["height"])
        write_pixels(img, result["combined"])
        if self.environment:
            restore_compositor(scene)
            ensure_world_environment(scene, img)
        else:
            tree = ensure_compositor(scene)
            tree.nodes["GravLensX Background"].image = img
            scene.render.film_transparent = True
            for name, (label, colorspace) in PASS_IMAGES.items():
                write_pixels(result_image(export.OWN_IMAGE_PREFIX + label, cam["width"], cam["height"], colorspace), result[name])
            if scene.gravlensx.save_passes and _rendering["active"]:
                try:
                    save_passes(scene, result)
                except OSError as e:  # a full disk or a read-only folder must not stop the render
                    print(f"GravLensX: passes of frame {scene.frame_current} not saved: {e}")
        _last.update(key=self.key, stats=result.stats)
        return result.stats


def save_passes(scene: bpy.types.Scene, result) -> list[str]:
    """Write every pass beside the frame's render output: one multilayer EXR
    <output>_gravlensx.exr (layer GravLensX, a pass each), or, where no
    OpenImageIO is available, an EXR per pass <output>_gravlensx_<pass>.exr.
    Linear floats; data passes as they are. Returns the files written."""
    import os

    import gravlensx

    from . import exr

    base = bpy.path.abspath(scene.render.frame_path(frame=scene.frame_current))
    stem = os.path.splitext(base)[0]
    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    passes = {name: result[name] for name in ("combined", *PASS_IMAGES)}
    if exr.openimageio() is not None:
        path = f"{stem}_gravlensx.exr"
        exr.write_multilayer(path, passes)
        return [path]
    written = []
    for name, pixels in passes.items():
        path = f"{stem}_gravlensx_{name}.exr"
        gravlensx.save_image(path, pixels)
        written.append(path)
    return written


def trace_frame(scene: bpy.types.Scene, depsgraph=None, progress=None) -> dict | None:
    """Trace this frame's lensed background into its image and wait for it.
    Returns the core's stats, or None when nothing changed since the last
    traced frame. A cancelled trace (progress returning False) raises
    gravlensx.Cancelled and leaves every image and setting as it was; while
    another trace runs (a background job) this one waits for it first."""
    from . import jobs

    frame = Frame(scene, depsgraph)
    if frame.unchanged():
        return None
    running = jobs.running()
    if running is not None:
        running.wait()
    return frame.apply(scene, frame.compute(progress))


# Blender calls render_pre before it evaluates an animation frame, then
# frame_change_post with the render's evaluated depsgraph: a still is traced in
# render_pre, every animation frame again (when it changed) in frame_change_post.
_rendering = {"active": False}


@persistent
def on_render_init(scene, *_args):
    _rendering["active"] = True


@persistent
def on_render_end(scene, *_args):
    _rendering["active"] = False


def last_error() -> str | None:
    """The message of the last frame that could not be traced (for the UI)."""
    return _last["error"]


# A frame of an F12 or animation render is traced in Blender's render thread,
# which must not touch the UI; the main thread's event loop keeps running, and
# a timer there shows the latest progress in the status bar.
_progress: dict = {"text": None, "shown": None}


def set_status(text: str | None) -> None:
    workspace = bpy.context.workspace
    if workspace is not None:
        workspace.status_text_set(text)  # None restores the normal status bar


def show_progress() -> float:
    """Timer (main thread): put the render thread's trace progress in the status bar."""
    text = _progress["text"]
    if text != _progress["shown"]:
        set_status(text)
        _progress["shown"] = text
    return 0.25


def trace_for_render(scene: bpy.types.Scene, depsgraph=None) -> None:
    """trace_frame for handlers: a bad scene gives a message (console and
    panel) and a magenta background, never a traceback or a stale image."""
    step = {"next": 0.25}
    frame_no = scene.frame_current

    def report(done: int, total: int) -> None:
        if total:
            _progress["text"] = f"GravLensX: tracing the lensed background of frame {frame_no}: {100 * done // total}%"
        # Farm logs and the console see long traces advance.
        if total and done / total >= step["next"] and done < total:
            print(f"GravLensX: frame {frame_no}: {100 * done // total}% traced")
            step["next"] += 0.25

    try:
        stats = trace_frame(scene, depsgraph, progress=report)
        if stats is not None:
            print(f"GravLensX: frame {scene.frame_current}: {stats['rays']} rays in {stats['seconds']:.1f} s, "
                  f"{stats['failed']} failed")
        _last["error"] = None
    except ValueError as e:
        _last.update(error=str(e), key=None)
        print(f"GravLensX: frame {scene.frame_current} not traced: {e}")
        w, h = export.resolution(scene)
        img = result_image(IMAGE_NAME, w, h)
        write_pixels(img, np.broadcast_to(np.array(ERROR_COLOUR, np.float32), (h, w, 4)))
        if scene.gravlensx.output == "IMAGE":
            ensure_compositor(scene).nodes["GravLensX Background"].image = img
    finally:
        _progress["text"] = None


@persistent
def on_render_pre(scene, *_args):
    if not scene.gravlensx.enabled:
        return
    # Scripts (and farms) render synchronously on the main thread, perhaps
    # right after moving things: evaluate there. An interactive F12 calls this
    # from its render thread, where the objects' matrices are already current
    # and evaluating a depsgraph is not safe.
    import threading

    on_main = threading.current_thread() is threading.main_thread()
    trace_for_render(scene, bpy.context.evaluated_depsgraph_get() if on_main and bpy.context.view_layer else None)


@persistent
def on_frame_change_post(scene, depsgraph=None):
    if _rendering["active"] and scene.gravlensx.enabled:
        trace_for_render(scene, depsgraph)


@persistent
def on_load_post(*_args):
    _last.update(key=None, stats=None, error=None)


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
        handlers = getattr(bpy.app.handlers, name)
        while fn in handlers:
            handlers.remove(fn)
    if bpy.app.timers.is_registered(show_progress):
        bpy.app.timers.unregister(show_progress)
