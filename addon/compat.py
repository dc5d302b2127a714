"""What differs between the Blender versions this extension supports: 4.2 LTS,
4.5 LTS and 5.x. Every version test lives here; the rest of the add-on asks
these functions instead of reading ``bpy.app.version``.

- The compositor: 5.x composites through a node group the scene points at
  (``scene.compositing_node_group``, output through a Group Output node);
  before 5.0 each scene owns one embedded tree (``scene.node_tree``, switched
  on by ``scene.use_nodes``) that ends in a Composite node.
- Alpha Over's inputs are named Background/Foreground in 5.x; before, both
  were "Image" (input 1 the background, input 2 the foreground).
- World node trees: 5.x worlds always have one; before, ``world.use_nodes``
  creates it.
- Drawing a scene-linear texture through the view transform
  (``draw_texture_2d(..., is_scene_linear_with_rec709_srgb_target=True)``)
  is 5.x only; before, the viewport preview is drawn sRGB-encoded.
- Cycles custom cameras (camera type CUSTOM, an OSL camera shader) exist
  from 4.5 on: the Lensed Scene output needs them.
- Path settings relative to the .blend ("//") are flagged
  PATH_SUPPORTS_BLEND_RELATIVE where Blender has the option (4.5 warns
  without it).
- The bpy module from the package registry ships Blender's bundled
  site-packages (OpenImageIO, oslquery) without putting it on sys.path.
"""

from __future__ import annotations

import importlib.util
import inspect
import os
import sys

import bpy
from gpu_extras.presets import draw_texture_2d

# The oldest Blender this extension runs on (keep blender_manifest.toml's
# blender_version_min equal).
MINIMUM = (4, 2, 0)

GROUP_COMPOSITOR = "compositing_node_group" in bpy.types.Scene.bl_rna.properties
BEFORE_5 = tuple(bpy.app.version) < (5, 0, 0)
HAS_CUSTOM_CAMERA = "CUSTOM" in bpy.types.Camera.bl_rna.properties["type"].enum_items.keys()


def _path_options() -> set[str]:
    """Register a throwaway property with the option: a bad option only fails there."""
    option = "PATH_SUPPORTS_BLEND_RELATIVE"
    probe = type(
        "GRAVLENSX_PG_probe",
        (bpy.types.PropertyGroup,),
        {"__annotations__": {"path": bpy.props.StringProperty(subtype="DIR_PATH", options={option})}},
    )
    try:
        bpy.utils.register_class(probe)
    except (TypeError, ValueError):
        return set()
    bpy.utils.unregister_class(probe)
    return {option}


# Options of a folder setting that may start with "//" (the .blend's folder);
# Blender 4.5+ warns about such paths unless the property says so.
PATH_OPTIONS = _path_options()


def unsupported() -> str | None:
    """Why this Blender cannot run the extension, or None when it can."""
    if tuple(bpy.app.version) < MINIMUM:
        have = ".".join(map(str, bpy.app.version[:2]))
        return f"GravLensX needs Blender {MINIMUM[0]}.{MINIMUM[1]} or later (this is {have})"
    return None


def compositor_group(scene: bpy.types.Scene) -> bpy.types.NodeTree | None:
    """5.x: the node group the scene composites through (None: no compositing)."""
    return scene.compositing_node_group


def set_compositor_group(scene: bpy.types.Scene, tree: bpy.types.NodeTree | None) -> None:
    scene.compositing_node_group = tree


def scene_compositor(scene: bpy.types.Scene) -> bpy.types.NodeTree:
    """Before 5.0: the scene's own compositor tree, switched on (Blender creates
    it with a Render Layers node wired to a Composite node)."""
    scene.use_nodes = True
    return scene.node_tree


def alpha_over_inputs(node: bpy.types.Node) -> tuple[bpy.types.NodeSocket, bpy.types.NodeSocket]:
    """(background, foreground) inputs of an Alpha Over node."""
    if "Background" in node.inputs:
        return node.inputs["Background"], node.inputs["Foreground"]
    return node.inputs[1], node.inputs[2]


def world_tree(world: bpy.types.World) -> bpy.types.NodeTree:
    if BEFORE_5 and not world.use_nodes:  # 5.x worlds always use their nodes
        world.use_nodes = True
    return world.node_tree


def _draws_scene_linear() -> bool:
    return "is_scene_linear_with_rec709_srgb_target" in inspect.signature(draw_texture_2d).parameters


DRAWS_SCENE_LINEAR = _draws_scene_linear()


def draws_scene_linear() -> bool:
    """Whether the viewport can draw a scene-linear texture (5.x)."""
    return DRAWS_SCENE_LINEAR


def draw_texture(texture, width: int, height: int, scene_linear: bool) -> None:
    """Fill the region with `texture` (scene-linear if `scene_linear`, else display sRGB)."""
    if scene_linear:
        draw_texture_2d(texture, (0, 0), width, height, is_scene_linear_with_rec709_srgb_target=True)
    else:
        draw_texture_2d(texture, (0, 0), width, height)


def bundled_site_packages(module: str) -> bool:
    """Make Blender's bundled `module` importable: Blender puts its bundled
    site-packages on sys.path, the bpy module does not, so append it (the
    user's own packages come first). Returns whether the folder holds it."""
    python = f"python{sys.version_info.major}.{sys.version_info.minor}"
    bundled = os.path.join(bpy.utils.system_resource("PYTHON"), "lib", python, "site-packages")
    if not os.path.isdir(os.path.join(bundled, module)):
        return False
    if bundled not in sys.path:
        sys.path.append(bundled)
    return True


def ensure_oslquery() -> None:
    """Cycles compiles a custom camera's shader with the oslquery module."""
    if importlib.util.find_spec("oslquery") is None:
        bundled_site_packages("oslquery")
