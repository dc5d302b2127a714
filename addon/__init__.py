"""GravLensX for Blender: black holes as objects, lensed backgrounds composited
under the scene's own render, or the scene itself rendered through the holes
(Lensed Scene), for stills, animations and render farms.

Modules, each with its own CLASSES: props (settings on objects and scenes),
operators (add a black hole, trace in the background, install torch), ui
(panels, menu, preferences), render (handlers, compositor wiring, the lensed
background), lensed (Output Lensed Scene: the lensing map, the custom camera
lens_camera.osl, the near scene), neural_setup (what neural fields need, and
installing torch), jobs (work off the main thread), overlay and preview
(viewport drawing), export (bpy → scene dict), session (the add-on's state,
reset when a file is opened), handlers (how callbacks report errors), compat
(what differs between Blender versions).
"""

import atexit

import bpy

from . import compat

MODULES: tuple = ()  # the modules whose classes are registered now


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
    # The bpy module (4.2, 4.5) crashes or hangs when the interpreter exits
    # with Python operator or panel classes still registered, as they are when
    # a script (a farm job) calls register() itself: unregister first.
    atexit.register(unregister)


def unregister():
    global MODULES
    if not MODULES:
        return
    from . import overlay, props, render, session, ui

    atexit.unregister(unregister)
    session.detach()
    overlay.detach()
    render.detach()
    ui.detach()
    props.detach()
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
    MODULES = ()
