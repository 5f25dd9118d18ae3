"""Road-layout construction for the scene generator (numpy): tangents, offsets, straight lines,
Bezier curves, strips and polyline crossings.

Polylines are ``(P, 2)`` float64 arrays of ``[x, y]`` in metres. The general numpy helpers
(angle wrap, arc length, resampling, projection, frames, box corners) live in
:mod:`maple.geometry.planar`; this module builds on them.
"""

from __future__ import annotations

import numpy as np

from maple.geometry.planar import arc_length, resample


def tangents(pts: np.ndarray) -> np.ndarray:
    """Unit tangent ``(P, 2)`` at every point (central differences, one-sided at the ends)."""
    d = np.gradient(pts, axis=0) if len(pts) > 2 else np.repeat(pts[1:] - pts[:1], len(pts), 0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return d / np.maximum(n, 1e-12)


def offset(pts: np.ndarray, dist: float) -> np.ndarray:
    """The polyline shifted ``dist`` metres to its left (negative: right), ``(P, 2)``."""
    t = tangents(pts)
    return pts + dist * np.stack([-t[:, 1], t[:, 0]], axis=1)


def line(p0, p1, step: float = 5.0) -> np.ndarray:
    """A straight polyline from ``p0`` to ``p1`` sampled every ``step`` metres or less."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(np.ceil(np.linalg.norm(p1 - p0) / step)), 1)
    u = np.linspace(0.0, 1.0, n + 1)[:, None]
    return p0 + u * (p1 - p0)


def bezier(p0, t0, p3, t3, step: float = 1.0, k: float = 0.4) -> np.ndarray:
    """A cubic Bezier from ``p0`` leaving along unit ``t0`` to ``p3`` arriving along ``t3``.

    The control points sit ``k * |p3 - p0|`` along the tangents. Resampled every ``step`` m.
    """
    p0, p3 = np.asarray(p0, float), np.asarray(p3, float)
    t0, t3 = np.asarray(t0, float), np.asarray(t3, float)
    c = k * np.linalg.norm(p3 - p0)
    p1, p2 = p0 + c * t0, p3 - c * t3
    u = np.linspace(0.0, 1.0, 200)[:, None]
    b = ((1 - u) ** 3) * p0 + 3 * ((1 - u) ** 2) * u * p1 + 3 * (1 - u) * u * u * p2 + u ** 3 * p3
    return resample(b, step)


def strip(pts: np.ndarray, width: float) -> np.ndarray:
    """The polygon ``(2P, 2)`` covering a band of ``width`` around the polyline ``pts``."""
    return np.concatenate([offset(pts, -width / 2), offset(pts, width / 2)[::-1]], axis=0)


def first_crossing(a: np.ndarray, b: np.ndarray) -> tuple[float, float] | None:
    """Arc lengths ``(s_a, s_b)`` of the first crossing of polylines ``a`` and ``b`` along ``a``.

    Segment-segment intersection over all pairs (vectorized); None when they do not cross.
    """
    p, r = a[:-1], np.diff(a, axis=0)  # (Na, 2)
    q, w = b[:-1], np.diff(b, axis=0)  # (Nb, 2)
    rxs = r[:, None, 0] * w[None, :, 1] - r[:, None, 1] * w[None, :, 0]
    qp = q[None, :, :] - p[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * w[None, :, 1] - qp[..., 1] * w[None, :, 0]) / rxs
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / rxs
    hit = (np.abs(rxs) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    if not hit.any():
        return None
    ia, ib = np.argwhere(hit)[0]
    sa, sb = arc_length(a), arc_length(b)
    la, lb = np.linalg.norm(r[ia]), np.linalg.norm(w[ib])
    return float(sa[ia] + t[ia, ib] * la), float(sb[ib] + u[ia, ib] * lb)
