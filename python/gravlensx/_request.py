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
import numbers
import os
import reprlib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from ._errors import SceneError, SceneTypeError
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


#: Nesting deeper than this is refused (the core's JSON reader stops at 128).
MAX_DEPTH = 100


def _got(value: Any) -> str:
    """A value for a message: its type and a short repr."""
    return f"{type(value).__name__} {reprlib.repr(value)}"


def finite_safe(value: Any, field: str = "") -> Any:
    """``value`` as JSON can hold it, ``field`` naming it in errors.

    JSON cannot hold NaN or infinities, nor integers beyond a float's range:
    they become the strings the core recognises, so it rejects them naming
    the field. os.PathLike values (a texture path given as a ``Path``)
    become strings, numpy values Python ones. Anything else JSON cannot hold
    (a set, an object, a key that is not a string) raises SceneTypeError
    naming its field."""
    return _jsonable(value, field, 0)


def _jsonable(value: Any, field: str, depth: int) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if value.bit_length() > 1024:  # beyond any float: the core reads it as infinite
            return "Infinity" if value > 0 else "-Infinity"
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity")
        return float(value)
    if isinstance(value, os.PathLike):
        return os.fsdecode(value)
    if isinstance(value, np.generic):
        return _jsonable(value.item(), field, depth)
    if depth >= MAX_DEPTH:
        raise SceneError(field or "scene", f"nested more than {MAX_DEPTH} levels deep")
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), field, depth)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SceneTypeError(field or "scene", f"keys must be strings, got {_got(k)}")
            out[k] = _jsonable(v, f"{field}.{k}" if field else k, depth + 1)
        return out
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{field}[{i}]", depth + 1) for i, v in enumerate(value)]
    raise SceneTypeError(field or "scene", f"must be a number, string, list or object, got {_got(value)}")


def to_json(obj: SceneLike, what: str) -> tuple[str, str | None]:
    """(JSON text, directory that relative texture paths resolve against)."""
    if isinstance(obj, Mapping):  # a scene's fields are named from its top level, a camera's from "camera"
        return json.dumps(finite_safe(obj, "" if what == "scene" else what)), os.getcwd()
    if isinstance(obj, (str, os.PathLike)):
        text = os.fsdecode(obj)
        if text.lstrip().startswith("{"):
            return text, os.getcwd()
        path = Path(text)
        try:
            return path.read_text(encoding="utf-8"), str(path.resolve().parent)
        except UnicodeDecodeError:
            raise SceneError(what, f"{text!r} is not UTF-8 text") from None
        except (OSError, ValueError) as e:  # ValueError: a NUL byte in the path
            reason = e.strerror if isinstance(e, OSError) and e.strerror else e
            raise SceneError(what, f"cannot read {text!r}: {reason}") from None
    raise SceneTypeError(what, f"expected a dict, JSON text or a path, got {type(obj).__name__}")


def prepare(scene: SceneLike, camera: SceneLike | None) -> Prepared:
    """The scene's JSON and base directory, then the camera's JSON (None: the
    scene's own camera)."""
    text, base = to_json(scene, "scene")
    return Prepared(text, base, None if camera is None else to_json(camera, "camera")[0])


def pass_list(passes: Iterable[str] | str | None) -> list[str] | None:
    """The passes as the cores take them (None: every pass; a string: that
    one pass), or SceneTypeError naming "passes"."""
    if passes is None:
        return None
    if isinstance(passes, str):
        return [passes]
    try:
        names = list(passes)
    except TypeError:
        raise SceneTypeError("passes", f"must be a pass name or a list of them, got {_got(passes)}") from None
    for name in names:
        if not isinstance(name, str):
            raise SceneTypeError("passes", f"must be pass names (strings), got {_got(name)}")
    return names


def _text(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise SceneTypeError(name, f"must be a string, got {_got(value)}")
    return value


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneTypeError(name, f"must be a number, got {_got(value)}")
    try:
        return float(value)
    except (OverflowError, ValueError):  # an int or fraction beyond a float's range
        raise SceneError(name, f"must be a finite number, got {reprlib.repr(value)}") from None


def _whole(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise SceneTypeError(name, f"must be a whole number (an int), got {_got(value)}")
    n = int(value)
    if not -(2**63) <= n < 2**63:
        raise SceneError(name, f"must fit in 64 bits, got {reprlib.repr(n)}")
    return n


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise SceneTypeError(name, f"must be True or False, got {_got(value)}")
    return bool(value)


def _callback(name: str, value: Any) -> Any:
    if not callable(value):
        raise SceneTypeError(name, f"must be callable, got {_got(value)}")
    return value


def _passes(name: str, value: Any) -> list[str] | None:
    return pass_list(value)


def _trust(name: str, value: Any) -> dict[str, Any]:
    if isinstance(value, str):
        return {"preset": value}
    if not isinstance(value, Mapping):
        raise SceneTypeError(name, f"expected a preset name or a mapping of thresholds, got {type(value).__name__}")
    return dict(value)


def _pair(name: str, value: Any) -> tuple[int, int]:
    """Two whole numbers (the range is the core's to check)."""
    try:
        a, b = value
        if any(isinstance(v, bool) or v != int(v) or abs(int(v)) > 2**31 for v in (a, b)):
            raise ValueError
        return int(a), int(b)
    except (TypeError, ValueError, OverflowError):
        raise SceneTypeError(name, f"must be two whole numbers (coarse, fine), got {value!r}") from None


# Each argument a render, a trace or kerr_radii takes: its check, and whether None is allowed.
_CHECKS: dict[str, tuple[Callable[[str, Any], Any], bool]] = {
    "method": (_text, False),
    "sampling": (_text, False),
    "tolerance": (_real, True),
    "step": (_real, True),
    "map_tolerance": (_real, True),
    "disk_tolerance": (_real, True),
    "refine": (_whole, True),
    "antialias": (_flag, True),
    "mass": (_real, False),
    "a": (_real, False),
    "max_steps": (_whole, True),
    "samples": (_whole, False),
    "batch_rays": (_whole, False),
    "fallback": (_flag, False),
    "progress": (_callback, True),
    "passes": (_passes, True),
    "trust": (_trust, True),
    "segment_samples": (_pair, True),
}


def settings(**values: Any) -> dict[str, Any]:
    """The arguments given, each checked for its type and converted to what
    the cores take (float, int, bool, a list of pass names, a dict of trust
    thresholds), before any core is called: a value of the wrong type raises
    SceneTypeError whose ``field`` is the argument's name. Ranges are the
    cores' to check."""
    out = {}
    for name, value in values.items():
        check, optional = _CHECKS[name]
        out[name] = None if value is None and optional else check(name, value)
    method = out.get("method")
    if method in _IGNORED_BY:
        unused, instead = _IGNORED_BY[method]
        if out.get(unused) is not None:
            raise SceneError(unused, f"does nothing with method={method!r}, which takes {instead}")
    return out


#: The setting a classical method would ignore, and the one it takes instead.
_IGNORED_BY = {
    "adaptive": ("step", "tolerance (it chooses its own steps)"),
    "rk4": ("tolerance", "a fixed step"),
    "euler": ("tolerance", "a fixed step"),
}


def render_result(images: dict[str, np.ndarray], stats: RenderStats) -> RenderResult:
    """A core's answer as the result a render returns."""
    result = RenderResult(images)
    result.stats = stats
    return result
