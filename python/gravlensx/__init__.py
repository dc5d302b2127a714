"""GravLensX: gravitational lensing around several spinning black holes.

A thin, typed layer over the Rust core (``gravlensx._core``). Scenes and
cameras are dicts, JSON text or paths to JSON files (see docs/scene_format.md for the
scene format). Images come back as float32 numpy arrays (H, W, C), linear
colour, row 0 at the top. Bad input raises :class:`SceneError` (a
ValueError) whose ``field`` names the culprit.

The scene preparation and the result type that neural renders share live in
``gravlensx._request``; ``gravlensx.neural`` is imported on a neural
render's first use (``gravlensx._optional``), as it loads torch.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, cast

import numpy as np

from . import _core, _optional
from ._core import Cancelled
from ._errors import SceneError, SceneTypeError
from ._geometry import Mesh, core_geometry
from ._request import Progress, RenderResult, SceneLike, finite_safe, prepare, render_result, settings, to_json
from ._stats import RenderStats

__all__ = [
    "Cancelled",
    "Mesh",
    "RenderResult",
    "RenderStats",
    "SceneError",
    "DEFAULT_TOLERANCE",
    "DEFAULT_MAP_TOLERANCE",
    "DEFAULT_DISK_TOLERANCE",
    "PASSES",
    "kerr_radii",
    "load_scene",
    "render",
    "sample_rays",
    "save_image",
    "trace_rays",
    "validate_scene",
]

__version__: str = _core.__version__
#: The adaptive integrator's default per-step tolerance (M), the core's.
DEFAULT_TOLERANCE: float = _core.DEFAULT_TOLERANCE
DEFAULT_MAP_TOLERANCE: float = _core.DEFAULT_MAP_TOLERANCE
DEFAULT_DISK_TOLERANCE: float = _core.DEFAULT_DISK_TOLERANCE
#: Every pass a render can produce, in the core's order.
PASSES: tuple[str, ...] = _core.PASSES


def kerr_radii(mass: float, a: float) -> dict[str, float]:
    """Horizon, prograde ISCO and the prograde/retrograde equatorial photon
    orbits (Boyer–Lindquist r, in M) of a Kerr hole with |a| ≤ mass."""
    args = settings(mass=mass, a=a)
    return _core.kerr_radii(args["mass"], args["a"])


def load_scene(path: str | os.PathLike) -> dict[str, Any]:
    """Read a scene file into a dict, with texture paths made absolute."""
    text, base = to_json(path, "scene")
    try:
        scene = json.loads(text)
    except json.JSONDecodeError as e:
        raise SceneError("scene", f"not valid JSON ({e})") from None
    except (ValueError, RecursionError) as e:  # a number of over 4300 digits, nesting beyond the parser's stack
        raise SceneError("scene", f"cannot be read as JSON ({e or 'nested too deeply'})") from None
    if not isinstance(scene, dict):
        raise SceneError("scene", "the top level must be an object")
    # The core knows which fields are texture paths and how it resolves them.
    absolute = _core.absolute_texture_paths(json.dumps(finite_safe(scene)), base or os.getcwd())
    return cast(dict[str, Any], json.loads(absolute))


def validate_scene(scene: SceneLike) -> dict[str, Any]:
    """Check a scene; returns a summary, raises SceneError naming the bad field."""
    text, base = to_json(scene, "scene")
    return _core.validate_scene(text, base)


def render(
    scene: SceneLike,
    camera: SceneLike | None = None,
    *,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    passes: Iterable[str] | None = None,
    samples: int = 1,
    sampling: str = "map",
    map_tolerance: float | None = None,
    disk_tolerance: float | None = None,
    refine: int | None = None,
    antialias: bool | None = None,
    progress: Progress | None = None,
    fields: Any = None,
    fallback: bool = True,
    trust: str | Mapping[str, Any] | None = None,
    segment_samples: tuple[int, int] | None = None,
    geometry: Sequence[Mesh | Mapping[str, Any]] | None = None,
) -> RenderResult:
    """Render ``scene`` through ``camera`` (default: the scene's own camera).

    method: "adaptive" (Dormand–Prince 5(4), default), "rk4" or "euler" (the
    paper's baseline); tolerance for adaptive, step for rk4/euler; "neural"
    renders with trained ``fields`` (a ``gravlensx.neural.Fields`` or a path
    to a saved one), tracing rays they cannot vouch for classically unless
    ``fallback=False`` (stats then count the flagged rays); ``trust`` names
    the checks' preset ("strict", default, or "lean") or sets thresholds by
    name (``gravlensx.neural.trust_defaults()``); ``segment_samples`` sets
    the network samples per segment (see ``Fields.render``).
    passes: any of PASSES (default all; a single name: that one pass); only
    what they need is computed.
    samples: rays per pixel along each axis (samples² per pixel).
    sampling: "map" (default) traces the lensing map: a coarse lattice of
    rays, refined where rays differ from their interpolation by more than
    ``map_tolerance`` (exit direction, radians; default DEFAULT_MAP_TOLERANCE)
    or ``disk_tolerance`` (disk hit point, M in the disk's plane), or change
    status or the disks they cross; the rest is interpolated. "full" traces
    every ray. ``stats["traced"]`` counts the rays integrated, ``stats["rays"]``
    the samples (pixels × samples²). Neural renders use the map too (their
    flagged rays are traced classically before the map compares them).
    The map filters the sky and the disks over each sample's footprint, and
    shades the samples no filter can stand for (edges of shadows and disks,
    footprints too large to be linear: near the photon rings) from ``refine`` ×
    ``refine`` rays inside each (default 4; 1 adds none, for speed).
    ``antialias=False`` does neither: every sample point-sampled from its own
    ray, as ``sampling="full"`` shades, so the two compare ray for ray.
    progress(done_rows, total_rows) is called from this thread about ten
    times a second; returning False cancels (raises Cancelled), as does Ctrl-C.
    geometry: objects (:class:`Mesh`, or mappings with ``vertices`` (N, 3),
    ``triangles`` (K, 3), ``index``) in world space; a ray ends on the first
    surface along its bent path (status 3; ``object`` pass = the index,
    ``position``/``direction`` = the origin, 10⁻³ M before the hit along
    the tangent, and the tangent, of a ray that continues to it). Classical
    methods only.
    The GIL is released while rendering. An argument of the wrong type
    raises SceneError (also a TypeError) naming it before any work starts.
    """
    opts = settings(
        method=method,
        tolerance=tolerance,
        step=step,
        max_steps=max_steps,
        passes=passes,
        samples=samples,
        sampling=sampling,
        map_tolerance=map_tolerance,
        disk_tolerance=disk_tolerance,
        refine=refine,
        antialias=antialias,
        progress=progress,
        fallback=fallback,
        trust=trust,
        segment_samples=segment_samples,
    )
    method = opts.pop("method")
    meshes = core_geometry(geometry)
    if method == "neural":
        if meshes is not None:
            raise SceneError("geometry", "the neural method does not meet geometry; use a classical method")
        return _neural_render(scene, camera, fields, opts)
    neural_only = (("fields", fields), ("trust", opts.pop("trust")), ("segment_samples", opts.pop("segment_samples")))
    for name, value in neural_only:
        if value is not None:
            raise SceneError(name, f"only used with method='neural', not {method!r}")
    if not opts.pop("fallback"):
        raise SceneError("fallback", f"False only means something with method='neural', not {method!r}")
    images, stats = _core.render(*prepare(scene, camera), method=method, geometry=meshes, **opts)
    if stats["failed"]:
        warnings.warn(
            f"{stats['failed']} of {stats['rays']} rays failed (step budget or non-finite values); "
            "they are black in 'combined' and marked 2 in the 'status' pass",
            RuntimeWarning,
            stacklevel=2,
        )
    return render_result(images, stats)


def _neural_render(scene: SceneLike, camera: SceneLike | None, fields: Any, opts: dict[str, Any]) -> RenderResult:
    """``render(method="neural")`` with its checked settings ``opts``."""
    if fields is None:
        raise SceneError(
            "fields", "method='neural' needs trained fields (gravlensx.neural.train) or a path to saved ones"
        )
    # The neural core marches the trained fields and traces flagged rays
    # adaptively: it takes neither a fixed step nor a step budget.
    if opts.pop("step") is not None:
        raise SceneError("step", "the neural method has no fixed step (its fallback traces take `tolerance`)")
    if opts.pop("max_steps") is not None:
        raise SceneError("max_steps", "the neural method takes no step budget")
    path = os.fsdecode(fields) if isinstance(fields, (str, os.PathLike)) else None
    if path is not None:
        _readable("fields", path)  # before torch loads to read it
    neural = _optional.neural()
    if path is not None:
        fields = neural.load(path)
    if not isinstance(fields, neural.Fields):
        raise SceneTypeError("fields", f"expected gravlensx.neural.Fields or a path, got {type(fields).__name__}")
    return fields.render(scene, camera, **opts)


def _readable(name: str, path: str) -> None:
    """SceneError naming ``name`` unless ``path`` is a file that can be opened."""
    try:
        with open(path, "rb"):
            pass
    except OSError as e:
        raise SceneError(name, f"cannot read {path!r}: {e.strerror or e}") from None


def trace_rays(
    scene: SceneLike,
    origins: Sequence[Sequence[float]] | np.ndarray,
    directions: Sequence[Sequence[float]] | np.ndarray,
    *,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    progress: Progress | None = None,
    geometry: Sequence[Mesh | Mapping[str, Any]] | None = None,
) -> dict[str, np.ndarray]:
    """Trace past-directed null rays from ``origins`` along the spatial
    coordinate ``directions`` (both (N, 3)), ending on the surfaces of
    ``geometry`` (as for :func:`render`). Returns status (N,) (0 sky,
    1 captured, 2 failed, 3 hit a surface), position (N, 3) exit point (the
    point on the surface for a hit), direction (N, 3) unit exit direction
    (the tangent at the surface, along the integration), object (N,) (the
    object index, −1 where none was hit), steps (N,) and evaluations (N,)."""
    text, base = to_json(scene, "scene")
    opts = settings(method=method, tolerance=tolerance, step=step, max_steps=max_steps, progress=progress)
    o = _as_rows("origins", origins)
    d = _as_rows("directions", directions)
    return _core.trace_rays(text, o, d, base_dir=base, geometry=core_geometry(geometry), **opts)


def sample_rays(
    scene: SceneLike,
    origins: Sequence[Sequence[float]] | np.ndarray,
    directions: Sequence[Sequence[float]] | np.ndarray,
    taus: Sequence[float] | np.ndarray,
    *,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    progress: Progress | None = None,
) -> dict[str, np.ndarray]:
    """The states of rays at the path lengths ``taus`` (ascending, ≥ 0, in M):
    position (N, T, 3), unit direction (N, T, 3), valid (N, T) (False past a
    ray's end), status (N,) and path_length (N,). Read off the adaptive
    integrator's dense output: the training data of neural fields, or ray
    paths to plot."""
    text, base = to_json(scene, "scene")
    opts = settings(method=method, tolerance=tolerance, step=step, max_steps=max_steps, progress=progress)
    try:
        t = np.ascontiguousarray(taus, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise SceneError("taus", f"must be a sequence of numbers ({e})") from None
    return _core.sample_rays(
        text,
        _as_rows("origins", origins),
        _as_rows("directions", directions),
        t,
        base_dir=base,
        **opts,
    )


def _as_rows(name: str, a: Any) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SceneError(name, f"must be an (N, 3) array of numbers ({e})") from None
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise SceneError(name, f"must have shape (N, 3), got {arr.shape}")
    return arr


def save_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W, C) float image: .exr keeps linear floats, .png/.jpg are sRGB 8-bit."""
    arr = np.asarray(image, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in (1, 3, 4):
        raise SceneError("image", f"must have shape (H, W, 1|3|4), got {arr.shape}")
    _core.save_image(os.fspath(path), np.ascontiguousarray(arr))
