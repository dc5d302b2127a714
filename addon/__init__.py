"""GravLensX for Blender: black holes as objects, lensed backgrounds composited
under the scene's own render, or the scene itself rendered through the holes
(Lensed Scene), for stills, animations and render farms.

The modules form layers; each imports only from the layers below it (and
from gravlensx, the Python package of the core), at its top:

0. compat (what differs between Blender versions), state (the session's
   data, `SESSION`), errors (`SceneError`, and `guarded`: how callbacks
   fail), neural_setup (what neural fields need; installing torch)
1. images (Blender images and EXR files), export (bpy → the core's scene
   dict), geometry (the scene's objects as triangles for Lensed Scene),
   plan (the render's arguments; where fields live), jobs (work off the
   main thread)
2. the features: lensed (Output Lensed Scene: the lensing map, the camera
   shader lens_camera.osl), compositor (compositor and World
   wiring), preview and overlay (viewport drawing)
3. frame (one frame from bpy to Blender's images: plan, trace, apply)
4. the wiring: handlers (every app handler and timer, property updates),
   props (settings on objects and scenes), operators, ui (panels, menus,
   keymap, preferences), and this file, which registers them in one place.

Two imports are deferred, each marked so (scripts/check_imports.py lists
them): props, imported by register() (see there), and gravlensx.neural,
loaded by plan.neural() only for a frame that uses neural fields (it loads
libtorch).
"""

import atexit

import bpy

from . import compat, handlers, operators, overlay, ui

MODULES: tuple = ()  # the modules whose classes are registered now, in order


def register():
    global MODULES
    refused = compat.unsupported()
    if refused is not None:
        raise RuntimeError(refused)
    # Blender 4.2 crashes at exit when a module defining properties with
    # update callbacks is imported with the add-on's package, not in register().
    from . import props  # deferred: see above

    MODULES = (props, operators, ui)
    for module in MODULES:
        for cls in module.CLASSES:
            bpy.utils.register_class(cls)
    props.attach()
    ui.attach()
    handlers.attach()
    overlay.attach()
    # The bpy module (4.2, 4.5) crashes or hangs when the interpreter exits
    # with Python operator or panel classes still registered, as they are when
    # a script (a farm job) calls register() itself: unregister first.
    atexit.register(unregister)


def unregister():
    global MODULES
    if not MODULES:
        return
    props = MODULES[0]
    atexit.unregister(unregister)
    overlay.detach()
    handlers.detach()
    ui.detach()
    props.detach()
    for module in reversed(MODULES):
        for cls in reversed(module.CLASSES):
            bpy.utils.unregister_class(cls)
    MODULES = ()
