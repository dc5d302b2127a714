"""The compositor and the World, wired for the lensed outputs and put back
as the user had them. Output Image composites the scene's render (or the
user's own compositing) over the lensed background; Lensed Scene adds the
disks' emission over the render;
Environment puts the lensed panorama in the World. compat.py says how each
Blender version composites; what the add-on changed is kept in custom
properties, so it survives saving the .blend."""

from __future__ import annotations

import bpy

from . import compat, export
from .images import BACKGROUND_IMAGE, DISK_IMAGE, result_image

GROUP_NAME = "GravLensX Composite"
BACKGROUND_NODE = "GravLensX Background"
OVER_NODE = "GravLensX Alpha Over"
# What an older version wired for its near scene (taken out where found).
NEAR_LAYERS_NODE = "GravLensX Near Layers"
NEAR_OVER_NODE = "GravLensX Near Over"
ENV_NODE = "GravLensX Environment"
# What the add-on changed and puts back when the background is switched off.
USER_TREE_KEY = "gravlensx_user_tree"
USE_NODES_KEY = "gravlensx_user_use_nodes"
WORLD_KEY = "gravlensx_user_background"


def ensure_compositor(scene: bpy.types.Scene, on_top: bool = False) -> bpy.types.Node:
    """Composite the scene's render (or the user's own compositing) alpha-over
    the lensed background, or (`on_top`: Lensed Scene) our image over the
    render (alpha 0: added); returns the Image node that shows our image."""
    ensure = _ensure_group_compositor if compat.GROUP_COMPOSITOR else _ensure_scene_compositor
    tree = ensure(scene, on_top)
    if _is_on_top(tree) != on_top:  # the other arrangement: wire it afresh
        restore_compositor(scene)
        tree = ensure(scene, on_top)
    _remove_near_nodes(tree)  # an older version's near scene: no second render
    return tree.nodes[BACKGROUND_NODE]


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
    bg.image = result_image(DISK_IMAGE if on_top else BACKGROUND_IMAGE, *export.resolution(scene))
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
