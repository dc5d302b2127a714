"""Type stubs for the Rust extension module gravlensx._core."""

from typing import Any, Callable, Optional

import numpy as np
import numpy.typing as npt

__version__: str
DEFAULT_TOLERANCE: float
DEFAULT_MAP_TOLERANCE: float
DEFAULT_DISK_TOLERANCE: float

class Cancelled(Exception): ...

def render(
    scene_json: str,
    base_dir: Optional[str] = None,
    camera_json: Optional[str] = None,
    method: str = "adaptive",
    tolerance: Optional[float] = None,
    step: Optional[float] = None,
    max_steps: Optional[int] = None,
    passes: Optional[list[str]] = None,
    samples: int = 1,
    progress: Optional[Callable[[int, int], Any]] = None,
    sampling: str = "map",
    map_tolerance: Optional[float] = None,
    disk_tolerance: Optional[float] = None,
) -> tuple[dict[str, npt.NDArray[np.float32]], dict[str, Any]]: ...
def trace_rays(
    scene_json: str,
    origins: npt.NDArray[np.float64],
    directions: npt.NDArray[np.float64],
    base_dir: Optional[str] = None,
    method: str = "adaptive",
    tolerance: Optional[float] = None,
    step: Optional[float] = None,
    max_steps: Optional[int] = None,
    progress: Optional[Callable[[int, int], Any]] = None,
) -> dict[str, np.ndarray]: ...
def validate_scene(scene_json: str, base_dir: Optional[str] = None) -> dict[str, Any]: ...
def save_image(path: str, image: npt.NDArray[np.float32]) -> None: ...
def stress(
    fast: bool = True,
    only: Optional[str] = None,
    on_case: Optional[Callable[[dict[str, Any]], Any]] = None,
) -> list[dict[str, Any]]: ...
def kerr_radii(mass: float, a: float) -> dict[str, float]: ...
def sample_rays(
    scene_json: str,
    origins: npt.NDArray[np.float64],
    directions: npt.NDArray[np.float64],
    taus: npt.NDArray[np.float64],
    base_dir: Optional[str] = None,
    method: str = "adaptive",
    tolerance: Optional[float] = None,
    step: Optional[float] = None,
    max_steps: Optional[int] = None,
    progress: Optional[Callable[[int, int], Any]] = None,
) -> dict[str, np.ndarray]: ...
