"""Closed-form results the tests compare against, derived independently of the core."""

from __future__ import annotations

import math


def coordinate_impact(theta: float, distance: float, mass: float = 1.0) -> float:
    """Impact parameter L/E of the ray leaving a camera at r = distance (in
    Kerr–Schild coordinates, Schwarzschild) along the coordinate direction
    at angle ``theta`` from the direction to the hole. Worked out here from
    the metric by hand, independently of the core."""
    f = 2 * mass / distance
    s, c = math.sin(theta), math.cos(theta)
    # Camera at (0, −D, 0), direction (s, c, 0), l = (1, 0, −1, 0).
    a, b, cc = -1 + f, -2 * f * c, s * s + (1 + f) * c * c
    roots = [(-b + sg * math.sqrt(b * b - 4 * a * cc)) / (2 * a) for sg in (1, -1)]
    vt = min(r for r in roots if r < 0)
    p_t = (-1 + f) * vt - f * c
    return distance * s / abs(p_t)


def critical_coordinate_angle(distance: float, mass: float = 1.0) -> float:
    """Angle between the coordinate direction to the hole and the edge of the
    Schwarzschild shadow, for a camera at r = distance in Kerr–Schild
    coordinates: the direction whose ray has impact parameter L/E = 3√3 M."""
    lo, hi = 1e-6, math.pi / 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if coordinate_impact(mid, distance, mass) < 3 * math.sqrt(3) * mass else (lo, mid)
    return 0.5 * (lo + hi)


def _gauss_legendre(n: int) -> list[tuple[float, float]]:
    """Nodes and weights of n-point Gauss–Legendre quadrature on [−1, 1]."""
    out = []
    for i in range(1, n + 1):
        x = math.cos(math.pi * (i - 0.25) / (n + 0.5))
        for _ in range(100):
            p0, p1 = 1.0, x
            for k in range(2, n + 1):
                p0, p1 = p1, ((2 * k - 1) * x * p1 - (k - 1) * p0) / k
            dp = n * (x * p1 - p0) / (x * x - 1)
            dx = p1 / dp
            x -= dx
            if abs(dx) < 1e-16:
                break
        out.append((x, 2 / ((1 - x * x) * dp * dp)))
    return out


_GL = _gauss_legendre(12)


def _orbit(theta: float, camera: float, mass: float):
    """The Schwarzschild orbit of the ray from r = ``camera`` at coordinate
    angle ``theta``: its periapsis u₀ = 1/r and the angle it sweeps between
    s0 and s1 (u = u₀ − s²), by 12-point Gauss–Legendre quadrature of
    2s / √G(u₀ − s²), G(u) = 1/b² − u² + 2Mu³ (see schwarzschild_ray_miss)."""
    b = coordinate_impact(theta, camera, mass)

    def g(u: float) -> float:
        return 1 / (b * b) - u * u + 2 * mass * u**3

    lo, hi = 0.0, 1 / (3 * mass)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) > 0 else (lo, mid)
    u0 = lo

    def integrand(s: float) -> float:
        v = g(u0 - s * s)
        return 2 * s / math.sqrt(v) if v > 0 else 2 / math.sqrt(-(-2 * u0 + 6 * mass * u0 * u0))

    def swept(s0: float, s1: float) -> float:
        h = 0.5 * (s1 - s0)
        return sum(w * integrand(s0 + h * (1 + x)) for x, w in _GL) * h

    return u0, swept


def _swept_to(swept, s_end: float, pieces: int = 40) -> float:
    """The angle swept from the periapsis (s = 0) to ``s_end``, in ``pieces`` panels."""
    edges = [s_end * k / pieces for k in range(pieces + 1)]
    return sum(swept(s0, s1) for s0, s1 in zip(edges[:-1], edges[1:], strict=True))


def schwarzschild_ray_miss(theta: float, camera: float, target: float, mass: float = 1.0, nodes: int = 1500) -> float:
    """Closest approach, in M, of the Schwarzschild ray from a camera at
    r = ``camera`` (coordinate angle ``theta`` from the direction to the
    hole, past the hole without winding: b > 3√3 M) to the point on the
    far side of the hole on the camera's axis at r = ``target``.

    The orbit equation in u = 1/r, (du/dφ)² = G(u) = 1/b² − u² + 2Mu³, is
    integrated by Gauss–Legendre quadrature from the periapsis u₀ (the
    root of G) with u = u₀ − s², which makes the integrand smooth there:
    φ(u) = φ_in + ∫₀^√(u₀−u) 2s ds / √G(u₀ − s²), φ_in the angle swept
    from the camera to the periapsis."""
    u0, swept = _orbit(theta, camera, mass)
    phi_in = _swept_to(swept, math.sqrt(u0 - 1 / camera))
    # Outgoing: out to twice the target's radius, on a fine grid of s.
    s_end = math.sqrt(u0 - 1 / (2 * target))
    best = math.inf
    phi, s_prev = phi_in, 0.0
    for k in range(1, nodes + 1):
        s = s_end * k / nodes
        phi += swept(s_prev, s)
        s_prev = s
        r = 1 / (u0 - s * s)
        # Camera at φ = 0, the target at φ = π.
        best = min(best, math.hypot(r * math.cos(phi) + target, r * math.sin(phi)))
    return best


def einstein_ring_edges(camera: float, target: float, radius: float, mass: float = 1.0) -> tuple[float, float]:
    """The coordinate angles (inner, outer) between which the primary
    Schwarzschild images of a ball of ``radius`` at r = ``target`` behind
    the hole, on the axis of a camera at r = ``camera``, lie: where
    ``schwarzschild_ray_miss`` equals the radius."""
    crit = critical_coordinate_angle(camera, mass)

    def miss(t: float) -> float:
        return schwarzschild_ray_miss(t, camera, target, mass)

    # The ring's own angle: where the miss is smallest (golden section).
    a, b = crit * 1.02, 1.0
    k = (math.sqrt(5) - 1) / 2
    for _ in range(60):
        c, d = b - k * (b - a), a + k * (b - a)
        a, b = (a, d) if miss(c) < miss(d) else (c, b)
    ring = 0.5 * (a + b)

    def edge(lo: float, hi: float, inside_at_lo: bool) -> float:
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            if (miss(mid) < radius) == inside_at_lo:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    return edge(crit * 1.0001, ring, False), edge(ring, 1.2, True)


def schwarzschild_swept_angle(theta: float, camera: float, r_end: float, mass: float = 1.0) -> float:
    """The angle φ around the hole that the Schwarzschild ray from a camera
    at r = ``camera`` (coordinate angle ``theta`` from the direction to the
    hole, b > 3√3 M) has swept when it reaches r = ``r_end`` past its
    periapsis (0 if its periapsis lies beyond r_end): the orbit equation of
    ``schwarzschild_ray_miss``, integrated by the same quadrature."""
    u0, swept = _orbit(theta, camera, mass)
    if u0 <= 1 / r_end:
        return 0.0
    return _swept_to(swept, math.sqrt(u0 - 1 / camera)) + _swept_to(swept, math.sqrt(u0 - 1 / r_end))


def schwarzschild_image_angles(camera: float, source_r: float, beta: float, mass: float = 1.0) -> tuple[float, float]:
    """The camera angles (primary, secondary) of the two images of a point
    at r = ``source_r`` behind the hole, ``beta`` radians off the far side
    of the camera's axis (seen from the hole): the rays that sweep π − β
    (on the source's side) and π + β (around the other side) by the time
    they reach its radius. Both are returned as positive angles."""
    crit = critical_coordinate_angle(camera, mass)

    def solve(target: float) -> float:
        lo, hi = crit * 1.0001, 1.0  # swept falls as θ grows
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if schwarzschild_swept_angle(mid, camera, source_r, mass) > target else (lo, mid)
        return 0.5 * (lo + hi)

    return solve(math.pi - beta), solve(math.pi + beta)
