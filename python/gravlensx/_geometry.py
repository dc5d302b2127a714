"""The scene's objects as a render takes them: triangle meshes in world space.

``render(..., geometry=[...])`` takes a list of objects, each a
:class:`Mesh` or a mapping with the same three keys. They cross to the core
as float32 vertices and uint32 triangles, C-contiguous: arrays already in
that form are passed as they are, anything else is converted once. The
checks here are of type and shape, each naming its field
(``geometry[1].triangles``); the core checks the values (finite vertices,
vertex indices in range, no empty object, indices unique and in range).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ._errors import SceneError, SceneTypeError

#: The keys of an object given as a mapping.
MESH_KEYS = ("vertices", "triangles", "index")


@dataclass(frozen=True)
class Mesh:
    """One object: ``vertices`` (N, 3) world-space points in M, ``triangles``
    (K, 3) vertex indices, ``index`` the object's number (0 … 2²⁴ − 1, unique
    in a render) that the ``object`` pass reports where a ray meets it."""

    vertices: npt.ArrayLike
    triangles: npt.ArrayLike
    index: int


#: What the core takes for one object: (index, vertices float32, triangles uint32).
CoreMesh = tuple[int, np.ndarray, np.ndarray]


def core_geometry(geometry: Any) -> list[CoreMesh] | None:
    """``geometry`` (None, or a sequence of objects) as the core takes it."""
    if geometry is None:
        return None
    if isinstance(geometry, (str, bytes, Mapping, Mesh)) or not isinstance(geometry, Sequence):
        raise SceneTypeError(
            "geometry", f"must be a list of objects (gravlensx.Mesh or mappings), got {type(geometry).__name__}"
        )
    return [_one(f"geometry[{i}]", obj) for i, obj in enumerate(geometry)]


def _one(field: str, obj: Any) -> CoreMesh:
    if isinstance(obj, Mesh):
        values = {"vertices": obj.vertices, "triangles": obj.triangles, "index": obj.index}
    elif isinstance(obj, Mapping):
        for key in obj:
            if key not in MESH_KEYS:
                raise SceneError(f"{field}.{key}", f"unknown key (an object has {', '.join(MESH_KEYS)})")
        for key in MESH_KEYS:
            if key not in obj:
                raise SceneError(f"{field}.{key}", "is missing")
        values = dict(obj)
    else:
        raise SceneTypeError(field, f"must be a gravlensx.Mesh or a mapping, got {type(obj).__name__}")
    index = values["index"]
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, numbers.Integral):
        raise SceneTypeError(f"{field}.index", f"must be a whole number, got {type(index).__name__}")
    index = int(index)
    if not -(2**63) <= index < 2**63:
        raise SceneError(f"{field}.index", f"must fit in 64 bits, got {index}")
    vertices = _array(f"{field}.vertices", values["vertices"], "fiu", np.float32)
    triangles = _array(f"{field}.triangles", values["triangles"], "iu", None)
    if triangles.size:
        lo, hi = int(triangles.min()), int(triangles.max())
        bad = lo if lo < 0 else (hi if hi > 2**32 - 1 else None)
        if bad is not None:
            k = int(np.argwhere(triangles == bad)[0][0])
            raise SceneError(f"{field}.triangles[{k}]", f"vertex index {bad} out of range")
    return index, vertices, np.ascontiguousarray(triangles, dtype=np.uint32)


def _array(field: str, value: Any, kinds: str, dtype: type[np.generic] | None) -> np.ndarray:
    """``value`` as a C-contiguous (N, 3) array of a dtype kind in ``kinds``."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as e:
        raise SceneTypeError(field, f"must be an (N, 3) array ({e})") from None
    if arr.dtype.kind not in kinds:
        what = "real numbers" if "f" in kinds else "integers"
        raise SceneTypeError(field, f"must be an array of {what}, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SceneError(field, f"must have shape (N, 3), got {arr.shape}")
    # Values beyond float32 become infinite: the core names them as not finite.
    with np.errstate(over="ignore", invalid="ignore"):
        return np.ascontiguousarray(arr, dtype=dtype)
