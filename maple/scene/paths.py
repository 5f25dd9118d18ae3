"""Small numpy geometry helpers: polylines for road layouts and expert lane paths, and the
numpy angle wrap.

Polylines are ``(P, 2)`` float64 arrays of ``[x, y]`` in metres. These helpers are numpy-only
(the generator, the importers and the workbench's edits run on numpy, without importing torch;
:mod:`maple.geometry` holds the batched torch kernels).

:func:`wrap_angle` (to (-pi, pi]) uses the formula of :func:`maple.geometry.transforms.wrap_angle`
so that numpy and torch agree bit for bit; the importers, the samples and the edits use it. The
generator keeps its inline ``(a + pi) % 2 pi - pi`` ([-pi, pi)): its output is pinned byte for
byte by ``tests/scene/test_reference.py``, and the two conventions differ at exactly pi (a road
heading due west).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to (-pi, pi] (float64 array; any shape)."""
    out = math.pi - np.remainder(math.pi - np.asarray(a, np.float64), TWO_PI)
    return np.where(out <= -math.pi, out + TWO_PI, out)


def arc_length(pts: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(P,)`` of a polyline ``(P, 2)``, starting at 0."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(pts: np.ndarray, step: float) -> np.ndarray:
    """The polyline ``(P, 2)`` resampled at (about) uniform spacing ``step``: ``(Q, 2)``, Q >= 2.

    The first and last points are kept; spacing is ``length / ceil(length / step)``.
    """
    s = arc_length(pts)
    n = max(int(np.ceil(s[-1] / step - 1e-9)), 1)
    q = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)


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


def rect(center, heading: float, length: float, width: float) -> np.ndarray:
    """Corners ``(4, 2)`` of a rectangle (counter-clockwise, no repeated closing point)."""
    c, s = np.cos(heading), np.sin(heading)
    u, v = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    center = np.asarray(center, float)
    return np.stack([center - u - v, center + u - v, center + u + v, center - u + v])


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
