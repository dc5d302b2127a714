"""GravLensX for Blender: black holes as objects, lensed backgrounds composited
under the scene's own render, for stills, animations and render farms.

Modules, each with its own CLASSES: props (settings on objects and scenes),
operators (add a black hole), ui (panels and menu), render (handlers,
compositor wiring, the lensed background), export (bpy → core scene dict).
"""

import bpy

from . import operators, props, render, ui

MODULES = (props, operators, ui)


def register():
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
    props.attach()
    ui.attach()
    render.attach()


def unregister():
    render.detach()
    ui.detach()
    props.detach()
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
