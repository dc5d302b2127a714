"""Closed-form results the tests compare against, derived independently of the core."""

from __future__ import annotations

import math


def critical_coordinate_angle(distance: float, mass: float = 1.0) -> float:
    """Angle between the coordinate direction to the hole and the edge of the
    Schwarzschild shadow, for a camera at r = distance in Kerr–Schild
    coordinates: the direction whose ray has impact parameter L/E = 3√3 M.
    Worked out here from the metric by hand, independently of the core."""
    f = 2 * mass / distance

    def impact(theta: float) -> float:
        s, c = math.sin(theta), math.cos(theta)
        # Camera at (0, −D, 0), direction (s, c, 0), l = (1, 0, −1, 0).
        a, b, cc = -1 + f, -2 * f * c, s * s + (1 + f) * c * c
        roots = [(-b + sg * math.sqrt(b * b - 4 * a * cc)) / (2 * a) for sg in (1, -1)]
        vt = min(r for r in roots if r < 0)
        p_t = (-1 + f) * vt - f * c
        return distance * s / abs(p_t)

    lo, hi = 1e-6, math.pi / 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if impact(mid) < 3 * math.sqrt(3) * mass else (lo, mid)
    return 0.5 * (lo + hi)
