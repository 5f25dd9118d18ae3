"""Polyline and frame helpers of the closed-loop simulator (numpy, world frame, metres).

Projection onto a polyline returns arc length from its first point and a lateral offset
positive to the left of the direction of travel; ego frames are x forward, y left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def project(p: np.ndarray, pts: np.ndarray, cum: np.ndarray, lo: int = 0, hi: int | None = None):
    """Nearest point of polyline ``pts`` (P, 2) (segments ``lo..hi-1``) to ``p`` (2,):
    ``(arc, lateral, distance)``; lateral positive to the left."""
    hi = len(pts) if hi is None else hi
    a, b = pts[lo:hi - 1], pts[lo + 1:hi]
    d = b - a
    l2 = np.maximum((d * d).sum(1), 1e-12)
    t = np.clip(((p - a) * d).sum(1) / l2, 0.0, 1.0)
    q = a + t[:, None] * d
    dist = np.hypot(*(p - q).T)
    i = int(np.argmin(dist))
    ln = np.sqrt(l2[i])
    lat = (d[i, 0] * (p[1] - a[i, 1]) - d[i, 1] * (p[0] - a[i, 0])) / ln
    return float(cum[lo + i] + t[i] * ln), float(np.sign(lat) * dist[i]), float(dist[i])


def points_dist(points: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` of ``points`` (N, 2) to polyline ``pts`` (P, 2)."""
    return Segments.of([pts]).dist(points)


@dataclass(frozen=True)
class Segments:
    """The segments of one or more polylines, for distance queries: starts ``a`` (N, 2),
    vectors ``d`` (N, 2) and squared lengths ``l2`` (N,) (at least 1e-12)."""

    a: np.ndarray
    d: np.ndarray
    l2: np.ndarray

    @staticmethod
    def of(polylines: list[np.ndarray]) -> Segments:
        a = [p[:-1] for p in polylines]
        d = [np.diff(p, axis=0) for p in polylines]
        a_ = np.concatenate(a) if a else np.zeros((0, 2))
        d_ = np.concatenate(d) if d else np.zeros((0, 2))
        return Segments(a_, d_, np.maximum((d_ * d_).sum(1), 1e-12))

    def dist(self, points: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` of ``points`` (N, 2) to the nearest segment (``inf`` without
        segments)."""
        if len(self.a) == 0:
            return np.full(len(points), np.inf)
        rel = points[:, None, :] - self.a[None]
        t = np.clip((rel * self.d).sum(-1) / self.l2, 0.0, 1.0)
        return np.linalg.norm(rel - t[..., None] * self.d, axis=-1).min(1)


def point_at(cum: np.ndarray, pts: np.ndarray, s) -> np.ndarray:
    s = np.asarray(s, float)
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)


def dedup(pts: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    return pts if len(pts) >= 2 else np.concatenate([pts, pts[-1:] + [[1e-3, 0.0]]])


def to_ego_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World ``(N, 2)`` -> frame of ``pose`` ``[x, y, yaw]`` (x forward, y left)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    r = points - pose[:2]
    return np.stack([c * r[:, 0] + s * r[:, 1], -s * r[:, 0] + c * r[:, 1]], -1)


def from_ego_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Frame of ``pose`` ``[x, y, yaw]`` -> world ``(N, 2)``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * points[:, 0] - s * points[:, 1],
                     pose[1] + s * points[:, 0] + c * points[:, 1]], -1)



def project_many(points: np.ndarray, pts: np.ndarray, cum: np.ndarray):
    """Arc length and distance ``(N,)`` of ``points`` (N, 2) on polyline ``pts`` (P, 2)."""
    a, d = pts[:-1], np.diff(pts, axis=0)
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * d).sum(-1) / l2, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
    i = dist.argmin(1)
    n = np.arange(len(points))
    return cum[i] + t[n, i] * np.sqrt(l2[i]), dist[n, i], i


def interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(x[n], xp[n], fp[n])`` for every row ``n`` at once, value for value: ``x``
    (N,), ``xp`` (N, P) non-decreasing rows, ``fp`` (N, P) or (N, P, K) (K values per knot,
    each interpolated on its own: result (N,) or (N, K)). Like ``np.interp``: ``fp[n, 0]``
    before the first knot, ``fp[n, -1]`` at or past the last, the knot's value on a knot and
    ``slope * (x - xp[j]) + fp[j]`` between knots ``j`` and ``j + 1``. Rows padded by
    repeating their last knot and value give the same results as the unpadded rows."""
    n = np.arange(len(x))
    P = xp.shape[1]
    j = (xp <= x[:, None]).sum(1) - 1  # the last knot at or before x (-1: before the first)
    jc = np.clip(j, 0, max(P - 2, 0))
    jn = np.minimum(jc + 1, P - 1)
    extra = (slice(None),) + (None,) * (fp.ndim - 2)  # (N,) -> (N, 1...) against fp's K
    x_, j_ = x[extra], j[extra]
    x0, x1 = xp[n, jc][extra], xp[n, jn][extra]
    f0, f1 = fp[n, jc], fp[n, jn]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = (f1 - f0) / (x1 - x0)
        out = slope * (x_ - x0) + f0
        nan = np.isnan(out)
        if nan.any():  # as np.interp: try from the other knot, then a flat segment's value
            out = np.where(nan, slope * (x_ - x1) + f1, out)
            out = np.where(np.isnan(out) & (f0 == f1), f0, out)
    out = np.where(x0 == x_, f0, out)
    out = np.where(j_ >= P - 1, fp[:, -1], out)
    return np.where(j_ < 0, fp[:, 0], out)
