"""The statistics a render returns beside its passes."""

from __future__ import annotations

from typing import NotRequired, TypedDict


class RenderStats(TypedDict):
    """What a render counts. Every render: camera rays (``rays`` = samples),
    how they ended (``escaped`` to the sky, ``captured``, ``failed``),
    integrator ``steps`` and derivative ``evaluations`` summed over traced rays, the
    most steps one ray took, wall-clock ``seconds``, the seconds in each
    ``stages`` of the render and the ``method``.
    Neural renders add whether ``fallback`` was on, the rays the trust checks
    flagged (in all and per check), the spot checks traced, the network
    samples evaluated and the seconds (summed over threads) in the network,
    the march, the fallback and the spot checks."""

    rays: int
    escaped: int
    captured: int
    failed: int
    #: Samples that ended on a surface of the render's geometry.
    hits: NotRequired[int]
    steps: int
    evaluations: int
    max_steps: int
    seconds: float
    #: Seconds in each stage: ``integration`` (with full sampling, shading
    #: too), ``map_checks``, ``fill``, ``shading`` and ``film`` (averaging
    #: samples into pixels), summed over the threads that ran them at once;
    #: ``output`` (copying the bands into the images), on one.
    stages: dict[str, float]
    method: str
    #: Rays actually integrated (fewer than ``rays`` where the lensing map
    #: interpolates; rays shared by two bands of the map count twice).
    traced: int
    #: Rays integrated a second time for a sample counted in ``traced``: a
    #: lattice node amid far corners, traced loosely first, that came near a hole.
    retraced: int
    #: Samples the lensing map filled inside a shadow without tracing them.
    shadow_filled: int
    #: Images of the sky's point stars drawn (``sky.stars``; 0 without them).
    star_images: int
    #: "map" or "full" (classical renders).
    sampling: NotRequired[str]
    fallback: NotRequired[bool]
    flagged: NotRequired[int]
    flagged_conservation: NotRequired[int]
    flagged_speed: NotRequired[int]
    flagged_critical: NotRequired[int]
    flagged_budget: NotRequired[int]
    flagged_flow: NotRequired[int]
    flagged_spot: NotRequired[int]
    spot_checks: NotRequired[int]
    #: Lensing-map rays traced classically without the network (their cell's corners all flagged).
    classical_direct: NotRequired[int]
    #: (coarse, fine) network samples per segment of the render.
    segment_samples: NotRequired[tuple[int, int]]
    network_samples: NotRequired[int]
    network_calls: NotRequired[int]
    #: Floating-point operations of the networks' layers.
    network_flop: NotRequired[int]
    network_seconds: NotRequired[float]
    #: Waiting for the network lock (tch backend only).
    network_wait_seconds: NotRequired[float]
    march_seconds: NotRequired[float]
    fallback_seconds: NotRequired[float]
    spot_seconds: NotRequired[float]
