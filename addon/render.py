"""Render integration: before each frame is rendered (F12, animation, or
``blender -b file.blend -a`` on a farm), trace the lensed background for that
frame's camera and holes, write it into an image, and composite the scene's
own render over it through the compositor, keeping whatever compositing the
user already has (compat.py says how each Blender version composites). A
frame whose holes, camera and settings did not change reuses the previous
result. Output Lensed Scene (lensed.py) traces a lensing map instead, which a
custom camera follows, and adds the disks' emission over the render."""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import compat, export, handlers, lensed
from .session import SESSION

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
BACKGROUND_NODE = "GravLensX Background"
OVER_NODE = "GravLensX Alpha Over"
# Lensed Scene: the near scene's render (inside the lensing sphere) over the rest.
NEAR_LAYERS_NODE = "GravLensX Near Layers"
NEAR_OVER_NODE = "GravLensX Near Over"
ENV_NODE = "GravLensX Environment"
# What the add-on changed and puts back when the background is switched off
# (custom properties, so they survive saving the .blend).
USER_TREE_KEY = "gravlensx_user_tree"
USE_NODES_KEY = "gravlensx_user_use_nodes"
FILM_KEY = "gravlensx_user_film_transparent"
WORLD_KEY = "gravlensx_user_background"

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


def ensure_compositor(scene: bpy.types.Scene, on_top: bool = False, depsgraph=None) -> bpy.types.Node:
    """Composite the scene's render (or the user's own compositing) alpha-over
    the lensed background, or (`on_top`: Lensed Scene) our image over the
    render (alpha 0: added), with the near scene's render in front where
    something lies inside the lensing sphere (at `depsgraph`'s frame);
    returns the Image node that shows our image."""
    ensure = _ensure_group_compositor if compat.GROUP_COMPOSITOR else _ensure_scene_compositor
    tree = ensure(scene, on_top)
    if _is_on_top(tree) != on_top:  # the other arrangement: wire it afresh
        restore_compositor(scene)
        tree = ensure(scene, on_top)
    if on_top and scene.camera is not None and scene.camera.type == "CAMERA" and lensed.inside(scene, depsgraph):
        _ensure_near_nodes(tree, lensed.near_scene(scene))
    else:
        _remove_near_nodes(tree)  # nothing inside: no second render
    return tree.nodes[BACKGROUND_NODE]


def _ensure_near_nodes(tree: bpy.types.NodeTree, near: bpy.types.Scene) -> None:
    """Our Alpha Over ── Near Over ── where it went
    near scene's Render Layers ─┘ (in front)"""
    layers = tree.nodes.get(NEAR_LAYERS_NODE)
    if layers is None:
        over = _over_node(tree)
        assert over is not None
        layers = tree.nodes.new("CompositorNodeRLayers")
        layers.name = NEAR_LAYERS_NODE
        near_over = tree.nodes.new("CompositorNodeAlphaOver")
        near_over.name = NEAR_OVER_NODE
        targets = [link.to_socket for link in over.outputs["Image"].links]
        back, front = compat.alpha_over_inputs(near_over)
        tree.links.new(over.outputs["Image"], back)
        for target in targets:
            tree.links.new(near_over.outputs["Image"], target)
        x, y = over.location
        layers.location, near_over.location = (x, y - 350), (x + 220, y)
        tree.links.new(layers.outputs["Image"], front)
    if layers.scene != near:
        layers.scene = near


def _is_on_top(tree: bpy.types.NodeTree) -> bool:
    over = _over_node(tree)
    return over is not None and any(
        link.from_node.name == BACKGROUND_NODE for link in compat.alpha_over_inputs(over)[1].links
    )


def _background_nodes(
    tree: bpy.types.NodeTree,
    scene: bpy.types.Scene,
    foreground: bpy.types.NodeSocket,
    output: bpy.types.NodeSocket,
    on_top: bool = False,
) -> None:
    """background image ─┐
    foreground ───── Alpha Over ── output   (the two swapped when on_top)"""
    bg = tree.nodes.new("CompositorNodeImage")
    bg.name = BACKGROUND_NODE
    # Lensed Scene: the disks' emission over the render (alpha 0: added).
    bg.image = result_image(lensed.DISK_IMAGE if on_top else IMAGE_NAME, *export.resolution(scene))
    over = tree.nodes.new("CompositorNodeAlphaOver")
    over.name = OVER_NODE
    back, front = compat.alpha_over_inputs(over)
    if on_top:
        back, front = front, back
    tree.links.new(bg.outputs["Image"], back)
    tree.links.new(foreground, front)
    tree.links.new(over.outputs["Image"], output)
    x, y = output.node.location
    bg.location, over.location = (x - 500, y - 250), (x - 250, y)


def _ensure_group_compositor(scene: bpy.types.Scene, on_top: bool) -> bpy.types.NodeTree:
    """5.x: our own compositor group, the user's group (if any) inside it."""
    tree = compat.compositor_group(scene)
    if tree is not None and (tree.name.startswith(GROUP_NAME) or BACKGROUND_NODE in tree.nodes):
        return tree  # ours, or a tree with our nodes in it (from a file saved by Blender 4)
    user_tree = tree
    ng = bpy.data.node_groups.new(GROUP_NAME, "CompositorNodeTree")
    ng.interface.new_socket(name="Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    if user_tree is not None:
        ng[USER_TREE_KEY] = user_tree.name  # restored when the background is switched off
    has_output = user_tree is not None and any(
        i.in_out == "OUTPUT" for i in user_tree.interface.items_tree if i.item_type == "SOCKET"
    )
    if not has_output:
        fg = ng.nodes.new("CompositorNodeRLayers").outputs["Image"]
    else:
        group = ng.nodes.new("CompositorNodeGroup")
        group.node_tree = user_tree
        fg = group.outputs[0]
    out = ng.nodes.new("NodeGroupOutput")
    out.location = (800, 0)
    _background_nodes(ng, scene, fg, out.inputs["Image"], on_top)
    compat.set_compositor_group(scene, ng)
    return ng


def _ensure_scene_compositor(scene: bpy.types.Scene, on_top: bool) -> bpy.types.NodeTree:
    """Before 5.0: our nodes inserted in the scene's own tree, between what
    feeds its Composite node and that node."""
    if USE_NODES_KEY not in scene:
        scene[USE_NODES_KEY] = scene.use_nodes
    tree = compat.scene_compositor(scene)
    out = next((n for n in tree.nodes if n.type == "COMPOSITE"), None)
    over = _over_node(tree)
    if over is not None and out is not None and any(link.from_node == over for link in out.inputs["Image"].links):
        return tree
    # Missing, or broken (a file saved by Blender 5 keeps our nodes, not
    # their links): take ours out and insert them afresh.
    _remove_ours(tree)
    if out is None:
        out = tree.nodes.new("CompositorNodeComposite")
    image_in = out.inputs["Image"]
    if image_in.is_linked:
        fg = image_in.links[0].from_socket
    else:
        layers = next((n for n in tree.nodes if n.type == "R_LAYERS"), None) or tree.nodes.new("CompositorNodeRLayers")
        fg = layers.outputs["Image"]
    _background_nodes(tree, scene, fg, image_in, on_top)
    return tree


def _remove_near_nodes(tree: bpy.types.NodeTree) -> None:
    near_over = tree.nodes.get(NEAR_OVER_NODE)
    if near_over is not None:
        back, _front = compat.alpha_over_inputs(near_over)
        source = back.links[0].from_socket if back.is_linked else None
        targets = [link.to_socket for link in near_over.outputs["Image"].links]
        tree.nodes.remove(near_over)
        for target in targets if source is not None else ():
            tree.links.new(source, target)
    if NEAR_LAYERS_NODE in tree.nodes:
        tree.nodes.remove(tree.nodes[NEAR_LAYERS_NODE])


def _remove_ours(tree: bpy.types.NodeTree) -> None:
    """Take our nodes out of a tree, linking what our Alpha Over composited
    over the background to where the Alpha Over went."""
    _remove_near_nodes(tree)
    over = _over_node(tree)
    if over is not None:
        back, front = compat.alpha_over_inputs(over)
        render_in = back if _is_on_top(tree) else front
        source = render_in.links[0].from_socket if render_in.is_linked else None
        targets = [link.to_socket for link in over.outputs["Image"].links]
        tree.nodes.remove(over)
        for target in targets if source is not None else ():
            tree.links.new(source, target)
    for node in [n for n in tree.nodes if n.name.startswith((BACKGROUND_NODE, OVER_NODE))]:
        tree.nodes.remove(node)


def _over_node(tree: bpy.types.NodeTree) -> bpy.types.Node | None:
    """The Alpha Over node our background feeds, if the tree has ours."""
    bg = tree.nodes.get(BACKGROUND_NODE)
    links = bg.outputs["Image"].links if bg is not None else ()
    return next((link.to_node for link in links if link.to_node.type == "ALPHAOVER"), None)


def restore_compositor(scene: bpy.types.Scene) -> None:
    """Put the user's compositing back (when the lensed background is off)."""
    if compat.GROUP_COMPOSITOR:
        tree = compat.compositor_group(scene)
        if tree is not None and tree.name.startswith(GROUP_NAME):
            compat.set_compositor_group(scene, bpy.data.node_groups.get(tree.get(USER_TREE_KEY, "")))
            return
        # Else our nodes may sit in the user's own tree (a file saved by Blender 4).
    else:
        tree = scene.node_tree
    if tree is not None:
        _remove_ours(tree)
    if USE_NODES_KEY in scene:
        if not compat.GROUP_COMPOSITOR:
            scene.use_nodes = bool(scene[USE_NODES_KEY])
        del scene[USE_NODES_KEY]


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
        ensure_compositor(scene, on_top=lensing)
    else:
        restore_compositor(scene)
    if image:
        if FILM_KEY not in scene:
            scene[FILM_KEY] = scene.render.film_transparent
        scene.render.film_transparent = True
    elif FILM_KEY in scene:
        scene.render.film_transparent = bool(scene[FILM_KEY])
        del scene[FILM_KEY]
    if lensing and scene.camera is not None and scene.camera.type == "CAMERA":
        lensed.ensure_camera(scene.camera.data)
    elif not lensing:
        lensed.restore(scene)
    if not (s.enabled and s.output == "ENVIRONMENT"):
        restore_world_environment(scene)


def settings_changed(scene: bpy.types.Scene) -> None:
    """Property update (enabled, output): rewire, and trace the next frame anew."""
    with handlers.guarded("settings"):
        sync(scene)
        SESSION.forget_frames()


def ensure_world_environment(scene: bpy.types.Scene, image: bpy.types.Image) -> None:
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    tree = compat.world_tree(world)
    nodes, links = tree.nodes, tree.links
    background = next((n for n in nodes if n.type == "BACKGROUND"), None) or nodes.new("ShaderNodeBackground")
    env = nodes.get(ENV_NODE)
    if env is None:
        colour = background.inputs["Color"]
        if colour.is_linked:  # what the user had there comes back with restore_world_environment
            link = colour.links[0]
            world[WORLD_KEY] = "\n".join((background.name, link.from_node.name, link.from_socket.identifier))
        env = nodes.new("ShaderNodeTexEnvironment")
        env.name = ENV_NODE
        env.location = background.location.x - 300, background.location.y
    env.image = image
    links.new(env.outputs["Color"], background.inputs["Color"])
    output = next((n for n in nodes if n.type == "OUTPUT_WORLD"), None) or nodes.new("ShaderNodeOutputWorld")
    if not output.inputs["Surface"].is_linked:
        links.new(background.outputs["Background"], output.inputs["Surface"])


def restore_world_environment(scene: bpy.types.Scene) -> None:
    """Take the lensed environment out of the World, relinking what fed its
    Background colour before."""
    world = scene.world
    if world is None or world.node_tree is None or ENV_NODE not in world.node_tree.nodes:
        return
    nodes = world.node_tree.nodes
    nodes.remove(nodes[ENV_NODE])
    if WORLD_KEY in world:
        background_name, node_name, socket_id = world[WORLD_KEY].split("\n")
        del world[WORLD_KEY]
        background, node = nodes.get(background_name), nodes.get(node_name)
        socket = next((o for o in node.outputs if o.identifier == socket_id), None) if node else None
        if background is not None and socket is not None:
            world.node_tree.links.new(socket, background.inputs["Color"])


class Frame:
    """What one frame needs traced, read from bpy on the main thread."""

    def __init__(self, scene: bpy.types.Scene, depsgraph=None):
        s = scene.gravlensx
        self.environment = s.output == "ENVIRONMENT"
        self.lensed = s.output == "SCENE"
        if self.lensed and (why := lensed.unsupported(scene)) is not None:
            raise export.ExportError("output", why)
        height = s.environment_height if self.environment else None
        self.desc, self.settings = export.render_plan(
            scene, depsgraph, environment=self.environment, environment_height=height
        )
        lens = [s.map_scale, s.units_per_mass] if self.lensed else None
        self.key = json.dumps([self.desc, self.settings, self.environment, lens], sort_keys=True)
        self.map = lensed.LensMap(scene, depsgraph, self.desc, self.key) if self.lensed else None
        self.depsgraph = depsgraph

    @property
    def image_name(self) -> str:
        return ENV_IMAGE_NAME if self.environment else IMAGE_NAME

    def unchanged(self) -> bool:
        if self.map is not None:
            return self.key == SESSION.last_key and self.map.on_disk()
        return self.key == SESSION.last_key and bpy.data.images.get(self.image_name) is not None

    def use_map(self, scene: bpy.types.Scene) -> None:
        """Lensed Scene: render through this frame's map (written, or found on disk)."""
        assert self.map is not None
        sync(scene)
        ensure_compositor(scene, True, self.depsgraph).image = self.map.use(scene, self.depsgraph)
        SESSION.last_key = self.key

    def compute(self, progress=None):
        """Trace (any thread: touches no bpy data). Raises gravlensx.Cancelled."""
        import gravlensx

        if self.lensed:
            passes = list(lensed.PASSES)
        else:
            passes = ["combined"] if self.environment else ["combined", *PASS_IMAGES]
        return gravlensx.render(self.desc, passes=passes, progress=progress, **self.settings)

    def apply(self, scene: bpy.types.Scene, result) -> dict:
        """Write a finished result into Blender (main thread only)."""
        if self.map is not None:
            self.map.write(result)
            self.use_map(scene)
            SESSION.last_stats = result.stats
            return result.stats
        cam = self.desc["camera"]
        img = result_image(self.image_name, cam["width"], cam["height"])
        write_pixels(img, result["combined"])
        sync(scene)
        if self.environment:
            ensure_world_environment(scene, img)
        else:
            ensure_compositor(scene).image = img
            for name, (label, colorspace) in PASS_IMAGES.items():
                image = result_image(export.OWN_IMAGE_PREFIX + label, cam["width"], cam["height"], colorspace)
                write_pixels(image, result[name])
            if scene.gravlensx.save_passes and SESSION.rendering:
                try:
                    save_passes(scene, result)
                except OSError as e:  # a full disk or a read-only folder must not stop the render
                    print(f"GravLensX: passes of frame {scene.frame_current} not saved: {e}")
        SESSION.last_key, SESSION.last_stats = self.key, result.stats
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
        traced = max(stats.get("traced", 0), 1)
        text += f", {100 * classical / traced:.0f} % of {traced} traced rays classical (not trusted to the fields)"
    return text


# Blender calls render_pre before it evaluates an animation frame, then
# frame_change_post with the render's evaluated depsgraph: a still is traced in
# render_pre, every animation frame again (when it changed) in frame_change_post.
# Every handler reports its errors through handlers.guarded (no tracebacks).


@persistent
def on_render_init(scene, *_args):
    SESSION.rendering = True


@persistent
def on_render_end(scene, *_args):
    SESSION.rendering = False


def last_error() -> str | None:
    """The message of the last thing that failed (for the UI)."""
    return SESSION.last_error


def last_error_lines() -> tuple[str, str] | None:
    """The last failure as (what and its field, the message), for the panel."""
    return SESSION.last_error_lines if SESSION.last_error else None


# A frame of an F12 or animation render is traced in Blender's render thread,
# which must not touch the UI; the main thread's event loop keeps running, and
# a timer there shows the latest progress (or the last error) in the status bar.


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
    with handlers.guarded("status bar"):
        text = status_line()
        if text != SESSION.progress_shown:
            SESSION.progress_shown = text
            set_status(text)
    return 0.25


def mark_failed(scene: bpy.types.Scene) -> None:
    """A frame that could not be traced shows magenta, never a stale
    background (Lensed Scene: no lensed rays, black)."""
    if scene.gravlensx.output == "SCENE":
        lensed.blank(scene)
        return
    w, h = export.resolution(scene)
    img = result_image(IMAGE_NAME, w, h)
    write_pixels(img, np.broadcast_to(np.array(ERROR_COLOUR, np.float32), (h, w, 4)))
    if scene.gravlensx.output == "IMAGE":
        ensure_compositor(scene).image = img


def trace_for_render(scene: bpy.types.Scene, depsgraph=None) -> None:
    """trace_frame for handlers: a frame that cannot be traced gives a message
    (console, panel, status bar) and a magenta background, never a traceback
    or a stale image."""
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
        handlers.report(f"frame {frame_no} not traced", e)
        with handlers.guarded(f"frame {frame_no} not traced"):
            mark_failed(scene)
    finally:
        SESSION.progress_text = None


@persistent
def on_render_pre(scene, *_args):
    with handlers.guarded("render"):
        if not scene.gravlensx.enabled:
            return
        # A file saved by another Blender version may be wired its way.
        sync(scene)
        # Scripts (and farms) render synchronously on the main thread, perhaps
        # right after moving things: evaluate there. An interactive F12 calls this
        # from its render thread, where the objects' matrices are already current
        # and evaluating a depsgraph is not safe.
        import threading

        on_main = threading.current_thread() is threading.main_thread()
        trace_for_render(scene, bpy.context.evaluated_depsgraph_get() if on_main and bpy.context.view_layer else None)


@persistent
def on_frame_change_post(scene, depsgraph=None):
    with handlers.guarded("render"):
        if SESSION.rendering and scene.gravlensx.enabled:
            trace_for_render(scene, depsgraph)


HANDLERS = (
    ("render_init", on_render_init),
    ("render_complete", on_render_end),
    ("render_cancel", on_render_end),
    ("render_pre", on_render_pre),
    ("frame_change_post", on_frame_change_post),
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
