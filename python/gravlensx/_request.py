"""What every render asks of a core and gets back, classical or neural.

Scenes and cameras arrive as dicts, JSON text or paths; the cores take JSON
text and the directory that relative texture paths resolve against. Both
cores answer (passes by name, stats), which a render returns as a
:class:`RenderResult`. ``gravlensx`` and ``gravlensx.neural`` both build on
this module; it imports neither.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._errors import SceneError
from ._stats import RenderStats

SceneLike = Mapping[str, Any] | str | os.PathLike
Progress = Callable[[int, int], Any]


class RenderResult(dict):
    """The passes of a render by name, plus ``stats`` (ray counts, seconds)."""

    stats: RenderStats


class Prepared(NamedTuple):
    """A render's scene and camera as a core's first three arguments take them."""

    scene_json: str
    base_dir: str | None
    camera_json: str | None


def finite_safe(value: Any) -> Any:
    """JSON cannot hold NaN or infinities: write them as strings the core
    recognises, so it can reject them naming the field."""
    if isinstance(value, float) and not math.isfinite(value):
        return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
    if isinstance(value, Mapping):
        return {k: finite_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_safe(value.tolist())
    if isinstance(value, np.generic):
        return finite_safe(value.item())
    return value


def to_json(obj: SceneLike, what: str) -> tuple[str, str | None]:
    """(JSON text, directory that relative texture paths resolve against)."""
    if isinstance(obj, Mapping):
        return json.dumps(finite_safe(obj)), os.getcwd()
    if isinstance(obj, (str, os.PathLike)):
        text = os.fspath(obj)
        if text.lstrip().startswith("{"):
            return text, os.getcwd()
        path = Path(text)
        try:
            return path.read_text(encoding="utf-8"), str(path.resolve().parent)
        except OSError as e:
            raise SceneError(what, f"cannot read {text!r}: {e.strerror or e}") from None
    raise TypeError(f"{what}: expected a dict, JSON text or a path, got {type(obj).__name__}")


def prepare(scene: SceneLike, camera: SceneLike | None) -> Prepared:
    """The scene's JSON and base directory, then the camera's JSON (None: the
    scene's own camera)."""
    text, base = to_json(scene, "scene")
    return Prepared(text, base, None if camera is None else to_json(camera, "camera")[0])


def pass_list(passes: Iterable[str] | None) -> list[str] | None:
    """The passes as the cores take them (None: every pass)."""
    return None if passes is None else list(passes)


def render_result(images: dict[str, np.ndarray], stats: RenderStats) -> RenderResult:
    """A core's answer as the result a render returns."""
    result = RenderResult(images)
    result.stats = stats
    return result
