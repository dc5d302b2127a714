"""Type stubs for the extension module gravlensx_neural (rust/neural_py/src).

Shipped in the gravlensx-neural wheel (maturin packs `<module>.pyi` beside the
module). Import it through ``gravlensx.neural``, which loads torch first.
"""

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from gravlensx._stats import RenderStats

__version__: str
#: Preset names: "paper", "fast", "test".
PRESETS: tuple[str, ...]
#: Suffix of saved fields files, ".glxfields".
FILE_SUFFIX: str
#: Names of the trust thresholds, in the order trust_defaults() lists them.
TRUST_KEYS: tuple[str, ...]
#: Names of the trust presets (trust={"preset": name}); the first is the default.
TRUST_PRESETS: tuple[str, ...]

class Cancelled(Exception): ...
class FieldsFileError(ValueError): ...
class FieldsMismatch(ValueError): ...

class NativeFields:
    @property
    def hash(self) -> str: ...
    def metadata(self) -> str: ...
    def save(self, path: str) -> None: ...
    def check(self, scene_json: str, base_dir: str | None = None) -> None: ...
    def render(
        self,
        scene_json: str,
        base_dir: str | None = None,
        camera_json: str | None = None,
        passes: list[str] | None = None,
        samples: int = 1,
        fallback: bool = True,
        tolerance: float | None = None,
        batch_rays: int = 16384,
        trust: dict[str, Any] | None = None,
        progress: Callable[[int, int], Any] | None = None,
        sampling: str = "map",
        map_tolerance: float | None = None,
        disk_tolerance: float | None = None,
        refine: int | None = None,
        antialias: bool | None = None,
        segment_samples: tuple[int, int] | None = None,
    ) -> tuple[dict[str, npt.NDArray[np.float32]], RenderStats]: ...

def train(
    scene_json: str,
    base_dir: str | None = None,
    preset: str = "fast",
    device: str = "auto",
    overrides: str | None = None,
    threads: int | None = None,
    progress: Callable[[dict[str, Any]], Any] | None = None,
) -> NativeFields: ...
def load(path: str, device: str = "auto") -> NativeFields: ...
def spacetime_hash(
    scene_json: str, base_dir: str | None = None, preset: str = "fast", overrides: str | None = None
) -> str: ...
def preset_config(preset: str, overrides: str | None = None) -> str: ...
def cuda_available() -> bool: ...
def trust_defaults(preset: str = "strict") -> dict[str, float]: ...
