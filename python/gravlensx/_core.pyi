"""Type stubs for the Rust extension module gravlensx._core (rust/py/src)."""

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from ._stats import RenderStats

__version__: str
DEFAULT_TOLERANCE: float
DEFAULT_MAP_TOLERANCE: float
DEFAULT_DISK_TOLERANCE: float
PASSES: tuple[str, ...]
METHODS: tuple[str, ...]

class Cancelled(Exception): ...

def render(
    scene_json: str,
    base_dir: str | None = None,
    camera_json: str | None = None,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    passes: list[str] | None = None,
    samples: int = 1,
    progress: Callable[[int, int], Any] | None = None,
    sampling: str = "map",
    map_tolerance: float | None = None,
    disk_tolerance: float | None = None,
    refine: int | None = None,
    antialias: bool | None = None,
    geometry: list[tuple[int, npt.NDArray[np.float32], npt.NDArray[np.uint32]]] | None = None,
) -> tuple[dict[str, npt.NDArray[np.float32]], RenderStats]: ...
def trace_rays(
    scene_json: str,
    origins: npt.NDArray[np.float64],
    directions: npt.NDArray[np.float64],
    base_dir: str | None = None,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    progress: Callable[[int, int], Any] | None = None,
    geometry: list[tuple[int, npt.NDArray[np.float32], npt.NDArray[np.uint32]]] | None = None,
) -> dict[str, np.ndarray]: ...
def validate_scene(scene_json: str, base_dir: str | None = None) -> dict[str, Any]: ...
def absolute_texture_paths(scene_json: str, base_dir: str) -> str: ...
def save_image(path: str, image: npt.NDArray[np.float32]) -> None: ...
def linear_to_srgb(values: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
def stress(
    fast: bool = True,
    only: str | None = None,
    on_case: Callable[[dict[str, Any]], Any] | None = None,
) -> list[dict[str, Any]]: ...
def kerr_radii(mass: float, a: float) -> dict[str, float]: ...
def sample_rays(
    scene_json: str,
    origins: npt.NDArray[np.float64],
    directions: npt.NDArray[np.float64],
    taus: npt.NDArray[np.float64],
    base_dir: str | None = None,
    method: str = "adaptive",
    tolerance: float | None = None,
    step: float | None = None,
    max_steps: int | None = None,
    progress: Callable[[int, int], Any] | None = None,
) -> dict[str, np.ndarray]: ...
