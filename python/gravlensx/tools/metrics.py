"""Errors between renders: PSNR, SSIM and FLIP of images, exit-direction
angles of rays, and the Pareto front of (time, quality) points."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import _core, _optional

# Which pass each column of the paper's table compares.
COLUMNS = {"disk + sky": "combined", "sky only": "sky", "disk only": "disk"}


def to_srgb(x: np.ndarray) -> np.ndarray:
    """Linear values clipped to [0, 1] and sRGB-encoded: the core's transfer
    function (the one its PNG writer uses)."""
    return _core.linear_to_srgb(np.ascontiguousarray(x, dtype=np.float32))


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB, peak 1) over RGB, values clipped to [0, 1] as displayed."""
    mse = float(np.mean((np.clip(a[..., :3], 0, 1) - np.clip(b[..., :3], 0, 1)) ** 2))
    return float("inf") if mse == 0 else float(10 * np.log10(1.0 / mse))


def _gauss_blur(img: np.ndarray, sigma: float = 1.5, radius: int = 5) -> np.ndarray:
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.pad(img, ((radius, radius), (radius, radius)), mode="reflect")
    rows = sum(k[i] * pad[:, i : i + img.shape[1]] for i in range(2 * radius + 1))
    return np.asarray(sum(k[i] * rows[i : i + img.shape[0], :] for i in range(2 * radius + 1)))


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM (Wang et al. 2004: Gaussian window σ 1.5, K1 0.01, K2 0.03) on
    sRGB-encoded values, averaged over the colour channels."""
    a, b = to_srgb(a[..., :3]).astype(np.float64), to_srgb(b[..., :3]).astype(np.float64)
    c1, c2 = 0.01**2, 0.03**2
    vals = []
    for ch in range(3):
        x, y = a[..., ch], b[..., ch]
        mx, my = _gauss_blur(x), _gauss_blur(y)
        sxx = _gauss_blur(x * x) - mx * mx
        syy = _gauss_blur(y * y) - my * my
        sxy = _gauss_blur(x * y) - mx * my
        m = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
        vals.append(m.mean())
    return float(np.mean(vals))


def flip(a: np.ndarray, b: np.ndarray) -> float:
    """Mean LDR-FLIP (NVIDIA, `flip-evaluator`) of test a against reference b, sRGB."""
    _, mean, _ = _optional.flip_evaluator().evaluate(to_srgb(b[..., :3]), to_srgb(a[..., :3]), "LDR")
    return float(mean)


def image_metrics(test: Mapping[str, Any], ref: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """PSNR, SSIM and FLIP per column of the paper's table (see COLUMNS)."""
    out = {}
    for col, p in COLUMNS.items():
        out[col] = {"psnr": psnr(test[p], ref[p]), "ssim": ssim(test[p], ref[p]), "flip": flip(test[p], ref[p])}
    return out


def exit_angles(run: Mapping[str, Any], ref: Mapping[str, Any]) -> np.ndarray:
    """Angles (rad) between exit directions, over pixels where both reached the sky."""
    both = (run["status"][..., 0] == 0) & (ref["status"][..., 0] == 0)
    a = run["direction"][both].astype(np.float64)
    b = ref["direction"][both].astype(np.float64)
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    # 2·asin(|a − b|/2) stays accurate for tiny angles, where arccos of a dot product does not.
    return np.asarray(2 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=-1) / 2, 0, 1)))


def exit_angle_errors(run: Mapping[str, Any], ref: Mapping[str, Any]) -> tuple[float, float, float]:
    """Mean and max angle (rad) between exit directions where both reached the
    sky, and the share of pixels whose status differs."""
    ang = exit_angles(run, ref)
    mismatch = float(np.mean(run["status"][..., 0] != ref["status"][..., 0]))
    return (float(ang.mean()) if ang.size else 0.0, float(ang.max()) if ang.size else 0.0, mismatch)


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (time, quality) that no other point beats on both:
    nothing is at least as fast and at least as good, and better in one. Sorted by time."""
    front = []
    for i, (t, q) in enumerate(points):
        dominated = any((t2 <= t and q2 >= q) and (t2 < t or q2 > q) for j, (t2, q2) in enumerate(points) if j != i)
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: points[i][0])
