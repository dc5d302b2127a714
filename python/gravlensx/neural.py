"""Neural geodesic fields (the GravLensX method): train once per spacetime,
render every frame and camera of it without integrating geodesics.

Importing this module loads torch and the ``gravlensx_neural`` extension; a
classical render never does. Fields are keyed by a hash of the spacetime
(holes, sky sphere, region setup, preset), so moving the camera or rendering
another frame never retrains, and changing a hole does. Every neural ray gets
a trust verdict (conservation of its Kerr constants across a near field, less
the other holes' pull on them, unit speed of the predicted path, distance from
the shadow's critical curve, and flow consistency: the network restarted
mid-segment must reach the same exit);
with ``fallback=True`` (default) flagged rays are traced classically.

    fields = gravlensx.neural.train(scene, preset="fast")
    fields.save("two_holes.glxfields")
    img = gravlensx.render(scene, method="neural", fields=fields)["combined"]
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Mapping
from typing import Any

try:
    import torch  # noqa: F401  (loads libtorch, CUDA included, before our module links to it)

    import gravlensx_neural as _native
except ImportError as e:  # pragma: no cover - depends on the installation
    raise ImportError(
        "gravlensx.neural needs torch==2.13.0 and the gravlensx-neural module "
        f"(pip install torch==2.13.0, then build rust/neural_py; see docs/neural_fields.md): {e}"
    ) from e

from ._core import Cancelled
from ._request import Progress, RenderResult, SceneLike, prepare, render_result, settings, to_json

__all__ = [
    "Fields",
    "FieldsFileError",
    "FieldsMismatch",
    "FILE_SUFFIX",
    "PRESETS",
    "TRUST_KEYS",
    "TRUST_PRESETS",
    "cuda_available",
    "load",
    "preset_config",
    "spacetime_hash",
    "train",
    "trust_defaults",
]

FieldsFileError = _native.FieldsFileError
FieldsMismatch = _native.FieldsMismatch
#: Preset names, the neural crate's (rust/neural/src/config.rs).
PRESETS: tuple[str, ...] = _native.PRESETS
#: File name suffix of saved fields.
FILE_SUFFIX: str = _native.FILE_SUFFIX

TrainProgress = Callable[[dict[str, Any]], Any]


def cuda_available() -> bool:
    """Whether training and inference can run on a CUDA GPU here."""
    return bool(_native.cuda_available())


#: The trust checks' thresholds (rust/neural/src/trust.rs): the largest change
#: of ξ or √η across a near field (M), the largest |speed − 1| of a predicted
#: path, the band about the critical curve flagged as unresolvable, and the
#: largest flow-consistency drift of a segment's exit (radians on the sky).
TRUST_KEYS: tuple[str, ...] = _native.TRUST_KEYS


#: Named trust settings: "strict" (default) trusts a ray only where its exit
#: is within about a pixel of the classical one; "lean" drops the conservation
#: check and lets spots disagree by 2 px, for fewer classically traced rays.
TRUST_PRESETS: tuple[str, ...] = _native.TRUST_PRESETS

#: A trust argument: a preset's name, or thresholds by name (with an optional
#: "preset" key whose thresholds the others replace).
TrustLike = str | Mapping[str, Any]


def trust_defaults(preset: str = "strict") -> dict[str, float]:
    """The trust checks' thresholds by name: the defaults, or a preset's."""
    return _native.trust_defaults(preset)


def _overrides(overrides: Mapping[str, Any] | None) -> str | None:
    return None if overrides is None else json.dumps(dict(overrides))


def preset_config(preset: str = "fast", overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The full configuration of a preset (with ``overrides`` merged in)."""
    return json.loads(_native.preset_config(preset, _overrides(overrides)))


def spacetime_hash(scene: SceneLike, preset: str = "fast", overrides: Mapping[str, Any] | None = None) -> str:
    """The key fields for this scene and preset have, without training."""
    text, base = to_json(scene, "scene")
    return _native.spacetime_hash(text, base, preset, _overrides(overrides))


class Fields:
    """Trained fields for one spacetime (wraps the native object)."""

    def __init__(self, native: Any):
        self._native = native
        self.metadata: dict[str, Any] = json.loads(native.metadata())

    @property
    def hash(self) -> str:
        return self._native.hash

    @property
    def config(self) -> dict[str, Any]:
        return self.metadata["config"]

    @property
    def record(self) -> dict[str, Any]:
        """Training record: per region the loss curve, validation errors,
        data and training seconds, FLOPs; total seconds; device; complete."""
        return self.metadata["record"]

    @property
    def complete(self) -> bool:
        return bool(self.record.get("complete"))

    def save(self, path: str | os.PathLike) -> None:
        """Write the fields (weights bit for bit, with hash, config and record)."""
        self._native.save(os.fspath(path))

    def check(self, scene: SceneLike) -> None:
        """Raise FieldsMismatch unless these fields were trained for ``scene``."""
        text, base = to_json(scene, "scene")
        self._native.check(text, base)

    def matches(self, scene: SceneLike) -> bool:
        try:
            self.check(scene)
        except FieldsMismatch:
            return False
        return True

    def render(
        self,
        scene: SceneLike,
        camera: SceneLike | None = None,
        *,
        passes: Any = None,
        samples: int = 1,
        fallback: bool = True,
        tolerance: float | None = None,
        batch_rays: int = 16384,
        trust: TrustLike | None = None,
        progress: Progress | None = None,
        sampling: str = "map",
        map_tolerance: float | None = None,
        disk_tolerance: float | None = None,
        refine: int | None = None,
        antialias: bool | None = None,
        segment_samples: tuple[int, int] | None = None,
    ) -> RenderResult:
        """Render with the fields (see ``gravlensx.render(method="neural")``).
        ``trust`` is a preset's name (``TRUST_PRESETS``; default "strict") or
        thresholds by name (keys of ``TRUST_KEYS``, plus an optional "preset"
        they override; ``trust_defaults(preset)`` lists them): smaller values
        flag (and, with fallback, trace classically) more rays.
        ``sampling="map"`` (default) marches only the rays the lensing map traces
        (flagged ones among them are traced classically before the map compares
        them); ``"full"`` marches every sample. ``stats["traced"]`` counts the
        marched rays, of which ``stats["flagged"]`` were flagged. ``refine``
        is the map's rays per axis inside samples at edges (1: none), and
        ``antialias=False`` point-samples the map.
        ``segment_samples=(coarse, fine)`` sets the network samples per
        segment (each 2–64; default the fields' configuration, in
        ``stats["segment_samples"]``): the coarse ones find where a segment
        leaves its region or crosses a disk, the fine ones place it; fewer cost
        fewer evaluations (the networks do not depend on them)."""
        opts = settings(
            passes=passes,
            samples=samples,
            fallback=fallback,
            tolerance=tolerance,
            batch_rays=batch_rays,
            trust=trust,
            progress=progress,
            sampling=sampling,
            map_tolerance=map_tolerance,
            disk_tolerance=disk_tolerance,
            refine=refine,
            antialias=antialias,
            segment_samples=segment_samples,
        )
        try:
            images, stats = self._native.render(*prepare(scene, camera), **opts)
        except _native.Cancelled as e:
            raise Cancelled(str(e)) from None
        return render_result(images, stats)

    def __repr__(self) -> str:
        return f"<gravlensx.neural.Fields {self.config['preset']} {self.hash[:12]} complete={self.complete}>"


def train(
    scene: SceneLike,
    *,
    preset: str = "fast",
    device: str = "auto",
    progress: TrainProgress | None = None,
    overrides: Mapping[str, Any] | None = None,
    threads: int | None = None,
) -> Fields:
    """Train fields for ``scene``'s spacetime.

    preset: "paper" (the paper's sizes, for a GPU), "fast" (minutes on two
    CPU cores), "test" (seconds). device: "auto" (CUDA when available), "cpu",
    "cuda[:N]". progress(status) gets a dict (phase, fraction, loss,
    rays_per_second, samples_per_second, eta_seconds) about ten times a second; returning
    False cancels: the networks keep their best weights so far and the
    result has ``complete == False`` (it cannot render). The GIL is released.
    """
    text, base = to_json(scene, "scene")
    native = _native.train(
        text, base, preset=preset, device=device, overrides=_overrides(overrides), threads=threads, progress=progress
    )
    fields = Fields(native)
    if not fields.complete:
        warnings.warn(
            "training was cancelled: the fields are incomplete and cannot render", RuntimeWarning, stacklevel=2
        )
    return fields


def load(path: str | os.PathLike, device: str = "auto") -> Fields:
    """Load fields saved with ``Fields.save``; a damaged file raises FieldsFileError."""
    return Fields(_native.load(os.fspath(path), device))
