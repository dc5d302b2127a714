"""A recording stand-in for Blender's `gpu` and `gpu_extras` modules, so the
extension's draw code runs headless (the real ones refuse to work in
background mode). It is strict where the real API can be read without a GPU:
every attribute used must exist on the real module, a built-in shader must be
one the real `gpu.shader` documents, its uniforms and vertex attributes must
be the documented ones (all uniforms set before a draw), and the gpu_extras
helpers must accept the arguments the real Python functions accept."""

from __future__ import annotations

import functools
import inspect
import re
import sys
import types

import gpu as real_gpu
import gpu_extras.batch as real_batch
import gpu_extras.presets as real_presets


def documented_shaders() -> dict[str, tuple[set[str], set[str]]]:
    """Built-in shader name → (attribute names, uniform names), from gpu.shader's docs."""
    shaders = {}
    entry = r"``([A-Z0-9_]+)``\s*\n\s*:Attributes: ([^\n]*)\n\s*:Uniforms: ([^\n]*)"
    for name, attrs, uniforms in re.findall(entry, real_gpu.shader.__doc__):

        def names(text):
            return set() if text.strip() == "none" else {part.split()[-1] for part in text.split(",")}

        shaders[name] = (names(attrs), names(uniforms))
    return shaders


# The installed extension's package: its modules are rebound to the stand-ins.
EXTENSION = "bl_ext.user_default.gravlensx"
SHADERS = documented_shaders()
# Uniforms a shader has that this Blender's docs leave out (documented from 5.0 on).
UNDOCUMENTED = {"POLYLINE_UNIFORM_COLOR": {"color"}}
for _name, _extra in UNDOCUMENTED.items():
    if _name in SHADERS:
        SHADERS[_name][1].update(_extra)


def real(path: str):
    """The real object at a dotted path under gpu (AttributeError if missing)."""
    return functools.reduce(getattr, path.split(".")[1:], real_gpu)


class Shader:
    def __init__(self, name: str):
        assert name in SHADERS, f"{name} is not a built-in shader of this Blender"
        self.name = name
        self.attributes, self.documented = SHADERS[name]
        self.uniforms: dict = {}

    def _set(self, name, value):
        assert name in self.documented, f"{self.name} has no uniform {name!r} (it has {sorted(self.documented)})"
        self.uniforms[name] = value

    uniform_float = _set
    uniform_sampler = _set


class Recorder:
    """Install with install(monkeypatch); `draws` lists (shader, primitive,
    vertex count, uniforms) per batch drawn, `textures` the textures made."""

    def __init__(self, viewport=(0, 0, 640, 360)):
        self.viewport = viewport
        self.draws: list[tuple[str, str, int, dict]] = []
        self.textures: list[dict] = []
        self.state: dict = {}

    def _module(self, name: str, **functions) -> types.ModuleType:
        module = types.ModuleType(name)
        for attr, fn in functions.items():
            real(f"{name}.{attr}")  # the real module has it
            setattr(module, attr, fn)
        return module

    def install(self, monkeypatch) -> Recorder:
        rec = self

        class Batch:
            def __init__(self, shader, primitive, content, indices=None):
                assert set(content) == shader.attributes, (
                    f"{shader.name} takes {sorted(shader.attributes)}, got {sorted(content)}"
                )
                self.shader, self.primitive = shader, primitive
                self.count = len(next(iter(content.values())))
                assert all(len(v) == self.count for v in content.values())

            def draw(self, shader):
                missing = shader.documented - set(shader.uniforms)
                assert not missing, f"{shader.name} drawn without uniforms {sorted(missing)}"
                rec.draws.append((shader.name, self.primitive, self.count, dict(shader.uniforms)))

        def batch_for_shader(*args, **kwargs):
            inspect.signature(real_batch.batch_for_shader).bind(*args, **kwargs)
            return Batch(*args, **kwargs)

        def draw_texture_2d(*args, **kwargs):
            bound = inspect.signature(real_presets.draw_texture_2d).bind(*args, **kwargs)
            bound.apply_defaults()
            linear = bound.arguments.get("is_scene_linear_with_rec709_srgb_target", False)  # 5.x only
            shader = Shader("IMAGE_SCENE_LINEAR_TO_REC709_SRGB" if linear else "IMAGE")
            shader.uniform_sampler("image", bound.arguments["texture"])
            batch = Batch(shader, "TRIS", {"pos": [(0, 0)] * 4, "texCoord": [(0, 0)] * 4})
            batch.draw(shader)
            rec.draws[-1] += (tuple(bound.arguments["position"]), bound.arguments["width"], bound.arguments["height"])

        def texture(size, *, format="RGBA8", data=None, **_):
            # 4.x: single backticks
            formats = re.findall(r"`{1,2}([A-Z0-9_]+)`{1,2}", real_gpu.types.GPUTexture.__doc__)
            assert format in formats, f"{format} is not a GPUTexture format"
            assert data is None or len(data) == size[0] * size[1] * 4
            tex = {"size": tuple(size), "format": format, "data": data}
            rec.textures.append(tex)
            return tex

        def buffer(kind, length, data):
            assert kind in ("FLOAT", "INT", "UINT", "UBYTE", "UINT_24_8")
            values = list(data)
            assert len(values) == length
            return values

        gpu = self._module("gpu")
        gpu.shader = self._module("gpu.shader", from_builtin=Shader)
        gpu.state = self._module(
            "gpu.state", blend_set=lambda mode: rec.state.__setitem__("blend", mode), viewport_get=lambda: rec.viewport
        )
        gpu.types = self._module("gpu.types", GPUTexture=texture, Buffer=buffer)
        extras = types.ModuleType("gpu_extras")
        extras.batch = types.ModuleType("gpu_extras.batch")
        extras.batch.batch_for_shader = batch_for_shader
        extras.presets = types.ModuleType("gpu_extras.presets")
        extras.presets.draw_texture_2d = draw_texture_2d
        for name, module in (
            ("gpu", gpu),
            ("gpu_extras", extras),
            ("gpu_extras.batch", extras.batch),
            ("gpu_extras.presets", extras.presets),
        ):
            monkeypatch.setitem(sys.modules, name, module)
        # The extension imports these at its modules' tops: rebind its names too.
        stand_ins = {
            id(real_gpu): gpu,
            id(real_batch.batch_for_shader): batch_for_shader,
            id(real_presets.draw_texture_2d): draw_texture_2d,
        }
        for module_name, module in list(sys.modules.items()):
            if module_name.startswith(EXTENSION) and module is not None:
                for attr, value in list(vars(module).items()):
                    if id(value) in stand_ins:
                        monkeypatch.setattr(module, attr, stand_ins[id(value)])
        return self
