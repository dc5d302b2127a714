"""GravLensX for Blender: black holes as objects, lensed backgrounds composited
under the scene's own render, for stills, animations and render farms.

Modules, each with its own CLASSES: props (settings on objects and scenes),
operators (add a black hole, trace in the background), ui (panels and menu),
render (handlers, compositor wiring, the lensed background), jobs (traces
off the main thread), overlay and preview (viewport drawing), export (bpy →
scene dict), session (the add-on's state, reset when a file is opened),
handlers (how callbacks report errors), compat (what differs between Blender
versions).
"""

import bpy

from . import compat

MODULES: tuple = ()


def register():
    global MODULES
    refused = compat.unsupported()
    if refused is not None:
        raise RuntimeError(refused)
    from . import operators, overlay, props, render, session, ui

    MODULES = (props, operators, ui)
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
    props.attach()
    ui.attach()
    render.attach()
    overlay.attach()
    session.attach()


def unregister():
    from . import overlay, props, render, session, ui

    if not MODULES:
        return
    session.detach()
    overlay.detach()
    render.detach()
    ui.detach()
    props.detach()
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
