"""How a frame is rendered: the core scene and the render's keyword
arguments, classical or with neural fields, and where a spacetime's fields
live. Neural fields are used when the Method asks for them and they exist;
a scene that needs none never loads torch: `neural()` is the one place the
neural module is loaded, on first use."""

from __future__ import annotations

import os
import warnings
from types import ModuleType
from typing import Any

import bpy

from gravlensx import _core

from . import export, neural_setup
from .errors import SceneError


def neural() -> ModuleType:
    """gravlensx.neural, loaded now if it was not (that loads libtorch);
    ImportError when torch or gravlensx_neural is missing."""
    from gravlensx import neural  # deferred: loads libtorch, which a classical frame never needs

    return neural


def fields_dir(scene: bpy.types.Scene) -> str:
    """The fields folder as an absolute path ('//' is the .blend's folder)."""
    d = scene.gravlensx.fields_dir or "//gravlensx_fields"
    if d.startswith("//") and not bpy.data.filepath:
        raise SceneError("fields folder", "save the .blend first, so the fields can be stored beside it")
    return os.path.normpath(bpy.path.abspath(d))


def fields_path(scene: bpy.types.Scene, desc: dict[str, Any]) -> str:
    """Where the fields for this frame's spacetime live: <folder>/<hash>.glxfields."""
    fields = neural()
    key = fields.spacetime_hash(desc, neural_preset(scene))
    return os.path.join(fields_dir(scene), key[:24] + fields.FILE_SUFFIX)


def train_fields(desc: dict[str, Any], preset: str, path: str, progress=None):
    """Train fields for `desc`'s spacetime and, when training ran to the end,
    save them at `path` (a temporary name in the same folder, then a rename:
    two farm workers that train the same fields both train, and the last
    rename wins; their fields are the same, the training being seeded).
    Returns the fields, complete or not (cancelled). Any thread."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a cancel is reported by the caller
        fields = neural().train(desc, preset=preset, progress=progress)
    if fields.complete:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fields.save(path)
    return fields


def usable_fields(desc: dict[str, Any], preset: str, path: str):
    """The fields saved at `path`, loaded and checked against `desc`. A file
    that cannot be used (damaged, torn, or trained for another spacetime) is
    trained again, with a warning, and replaced. Any thread."""
    module = neural()
    try:
        fields = module.load(path)
        fields.check(desc)
        return fields
    except (module.FieldsFileError, module.FieldsMismatch) as e:
        print(f"GravLensX: the fields {path} cannot be used ({e}); training them again")
    fields = train_fields(desc, preset, path)
    if not fields.complete:
        raise SceneError("method", f"training the fields {os.path.basename(path)} again did not finish")
    return fields


def _core_name(value: str, known: tuple[str, ...], field: str) -> str:
    """An enum property's value as the core spells it (one of ``known``), or SceneError naming ``field``."""
    name = value.lower()
    if name not in known:
        raise SceneError(field, f"{name!r} is none of the presets {', '.join(known)}")
    return name


def neural_trust(scene: bpy.types.Scene) -> str:
    """The core's name of the scene's Trust setting (one of gravlensx.neural.TRUST_PRESETS)."""
    return _core_name(scene.gravlensx.neural_trust, neural().TRUST_PRESETS, "trust")


def neural_preset(scene: bpy.types.Scene) -> str:
    """The core's name of the scene's Fields Preset (one of gravlensx.neural.PRESETS)."""
    return _core_name(scene.gravlensx.neural_preset, neural().PRESETS, "neural preset")


def _fields_folder_has_files(scene: bpy.types.Scene) -> bool:
    """Anything in the fields folder (cheap: AUTO loads torch only then)."""
    try:
        d = fields_dir(scene)
    except SceneError:
        return False
    return os.path.isdir(d) and bool(os.listdir(d))


def _has_fields_files(scene: bpy.types.Scene, suffix: str) -> bool:
    return any(n.endswith(suffix) for n in os.listdir(fields_dir(scene)))


def render_plan(
    scene: bpy.types.Scene, depsgraph=None, environment: bool = False, environment_height: int | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """(core scene, render keyword arguments) for this frame. NEURAL needs
    fields trained for this frame's spacetime; AUTO uses them when they exist
    and a GPU is there (on a CPU the adaptive tracer is faster), else adaptive."""
    s = scene.gravlensx
    wants_neural = s.method == "NEURAL" or (s.method == "AUTO" and _fields_folder_has_files(scene))
    if wants_neural:
        # Say what is missing before anything loads libtorch; AUTO then traces classically.
        lack = neural_setup.missing_message()
        if lack and s.method == "NEURAL":
            raise SceneError("method", lack)
        wants_neural = lack is None
    if wants_neural:
        try:
            fields = neural()
        except ImportError as e:
            if s.method == "NEURAL":
                raise SceneError("method", f"neural fields cannot be loaded ({e})") from None
            # AUTO without the neural package: classical below.
        else:
            if s.method == "NEURAL" or (_has_fields_files(scene, fields.FILE_SUFFIX) and fields.cuda_available()):
                desc = export.scene_to_dict(
                    scene, depsgraph, environment=environment, environment_height=environment_height, sky_at_origin=True
                )
                path = fields_path(scene, desc)
                if os.path.exists(path):
                    return desc, {
                        "method": "neural",
                        "fields": path,
                        "tolerance": s.tolerance,
                        "trust": neural_trust(scene),
                    }
                if s.method == "NEURAL":
                    raise SceneError(
                        "method",
                        "no trained fields for this frame's spacetime "
                        f"({os.path.basename(path)} in {os.path.dirname(path)}): press Train Fields",
                    )
    desc = export.scene_to_dict(scene, depsgraph, environment=environment, environment_height=environment_height)
    return desc, classical_settings(scene)


def classical_settings(scene: bpy.types.Scene) -> dict[str, Any]:
    """Render arguments of the scene's method when no fields are used."""
    s = scene.gravlensx
    # The classical methods are the core's (METHODS); Auto and Neural fall back to adaptive.
    method = s.method.lower() if s.method.lower() in _core.METHODS else "adaptive"
    settings: dict[str, Any] = {"method": method}
    if method == "adaptive":
        settings["tolerance"] = s.tolerance
    return settings
