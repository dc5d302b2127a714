"""GravLensX for Blender: black holes as objects, lensed backgrounds composited
under the scene's own render, for stills, animations and render farms.

Modules, each with its own CLASSES: props (settings on objects and scenes),
operators (add a black hole, trace in the background), ui (panels and menu),
render (handlers, compositor wiring, the lensed background), jobs (traces
off the main thread), overlay and preview (viewport drawing), export (bpy → scene dict).
"""

import bpy

from . import operators, overlay, preview, props, render, ui

MODULES = (props, operators, ui)


def register():
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
    props.attach()
    ui.attach()
    render.attach()
    overlay.attach()


def unregister():
    preview.detach()
    overlay.detach()
    render.detach()
    ui.detach()
    props.detach()
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
