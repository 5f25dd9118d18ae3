"""Numpy planar geometry: angles, polylines, frames, boxes and the lane -> stop-control lookup.

The one home of the numpy helpers that the generator, the importers, the sample builder, the
closed-loop simulator and the workbench's edits share (they run without torch; the batched
torch kernels beside this module are for training and the rewards). Importing this module does
not import torch.

Conventions (the same as the torch kernels):

- Points and polylines are float64 ``[x, y]`` in metres; a polyline is ``(P, 2)``.
- Angles in radians, counter-clockwise from +x; :func:`wrap_angle` wraps to (-pi, pi] with the
  formula of :func:`maple.geometry.transforms.wrap_angle`, so numpy and torch agree bit for bit.
  The scene generator keeps :func:`wrap_angle_half_open` ([-pi, pi)): its output is pinned
  byte for byte by ``tests/scene/test_reference.py``, and the conventions differ at exactly pi
  (a road heading due west).
- Projection onto a polyline gives the arc length from its first point and a lateral offset
  positive to the left of the direction of travel.
- A pose is ``[x, y, yaw]``; its frame is x forward, y left.
- A box's length runs along its heading; corners are counter-clockwise from rear right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:  # annotations only: geometry does not import the scene package at runtime
    from maple.scene.types import SceneMap

TWO_PI = 2.0 * math.pi


# ------------------------------------------------------------------------------------------
# Angles


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to (-pi, pi] (float64 array; any shape)."""
    out = math.pi - np.remainder(math.pi - np.asarray(a, np.float64), TWO_PI)
    return np.where(out <= -math.pi, out + TWO_PI, out)


def wrap_angle_half_open(a):
    """Angles wrapped to [-pi, pi) by ``(a + pi) % 2 pi - pi``: the scene generator's own
    convention (its output is pinned byte for byte), kept for it only. Any type numpy's ``%``
    takes; Python floats stay floats."""
    return (a + np.pi) % TWO_PI - np.pi


# ------------------------------------------------------------------------------------------
# Polylines: length, interpolation, resampling


def arc_length(pts: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(P,)`` of a polyline ``(P, 2)``, starting at 0 (empty for P = 0)."""
    if len(pts) == 0:
        return np.zeros(0)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def polyline_length(pts: np.ndarray) -> float:
    """Total length of a polyline ``(P, 2)`` (0 for fewer than two points)."""
    return float(np.hypot(*np.diff(pts, axis=0).T).sum()) if len(pts) > 1 else 0.0


def dedupe_points(points: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """The polyline ``(P, 2)`` without consecutive points closer than ``eps``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) <= 1:
        return pts.copy()
    keep = np.ones(len(pts), bool)
    keep[1:] = np.hypot(*(np.diff(pts, axis=0).T)) > eps
    return pts[keep]


def dedup(pts: np.ndarray) -> np.ndarray:
    """:func:`dedupe_points` (1 um) that always returns at least two points: a single left-over
    point gets a second one 1 mm along +x (a usable, degenerate path)."""
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    return pts if len(pts) >= 2 else np.concatenate([pts, pts[-1:] + [[1e-3, 0.0]]])


def point_at(cum: np.ndarray, pts: np.ndarray, s) -> np.ndarray:
    """Points ``(..., 2)`` at arc lengths ``s`` along ``pts`` (arc lengths ``cum``), clamped to
    the polyline's ends (see :func:`interp_polyline` to extrapolate)."""
    s = np.asarray(s, float)
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)


def interp_polyline(pts: np.ndarray, s: np.ndarray, cum: np.ndarray | None = None) -> np.ndarray:
    """Points (..., 2) at arc positions ``s`` (...) along ``pts`` (P, 2).

    Positions before 0 or past the end extrapolate along the first / last segment's direction,
    so the result is always a straight continuation of the line. A degenerate polyline (zero
    length) returns its first point everywhere.
    """
    cum = arc_length(pts) if cum is None else cum
    s = np.asarray(s, dtype=np.float64)
    total = cum[-1] if len(cum) else 0.0
    if len(pts) < 2 or total <= 1e-9:
        return np.broadcast_to(pts[0], (*s.shape, 2)).copy()
    # drop zero-length pieces so np.interp sees increasing abscissae
    keep = np.concatenate([[True], np.diff(cum) > 1e-9])
    p, c = pts[keep], cum[keep]
    out = np.stack([np.interp(s, c, p[:, 0]), np.interp(s, c, p[:, 1])], axis=-1)
    d0 = (p[1] - p[0]) / (c[1] - c[0])
    d1 = (p[-1] - p[-2]) / (c[-1] - c[-2])
    lo, hi = s < 0.0, s > c[-1]
    if np.any(lo):
        out[lo] = p[0] + s[lo, None] * d0
    if np.any(hi):
        out[hi] = p[-1] + (s[hi, None] - c[-1]) * d1
    return out


def resample(pts: np.ndarray, step: float) -> np.ndarray:
    """The polyline ``(P, 2)`` resampled at (about) uniform spacing ``step``: ``(Q, 2)``, Q >= 2.

    The first and last points are kept; spacing is ``length / ceil(length / step)``.
    """
    s = arc_length(pts)
    n = max(int(np.ceil(s[-1] / step - 1e-9)), 1)
    q = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)


def resample_count(pts: np.ndarray, n: int) -> np.ndarray:
    """``n`` points evenly spaced by arc length along ``pts`` (P, 2), ends included."""
    cum = arc_length(pts)
    return interp_polyline(pts, np.linspace(0.0, cum[-1] if len(cum) else 0.0, n), cum)


def centerline_between(left: np.ndarray, right: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """The centerline between a lane's left and right boundaries: both resampled to the same
    number of points evenly spaced by arc length (about ``spacing`` metres apart, 2 to 1000),
    then averaged point by point (how AV2's own tools derive it), repeated points dropped."""
    length = max(polyline_length(left), polyline_length(right))
    n = int(np.clip(np.ceil(length / spacing) + 1, 2, 1000))
    return dedupe_points((resample_count(left, n) + resample_count(right, n)) / 2.0)


def split_polyline(pts: np.ndarray, max_len: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut ``pts`` into equal pieces at most ``max_len`` long, each resampled to ``n`` points.

    Returns ``(pieces (K, n, 2), starts (K + 1,))`` where ``starts`` are the arc positions of the
    cuts (0 and the total length included).
    """
    cum = arc_length(pts)
    total = float(cum[-1]) if len(cum) else 0.0
    k = max(1, math.ceil(total / max_len - 1e-9))
    starts = np.linspace(0.0, total, k + 1)
    s = starts[:-1, None] + (starts[1:] - starts[:-1])[:, None] * np.linspace(0.0, 1.0, n)
    return interp_polyline(pts, s, cum), starts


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


# ------------------------------------------------------------------------------------------
# Projection onto polylines


def project(p: np.ndarray, pts: np.ndarray, cum: np.ndarray | None = None, lo: int = 0,
            hi: int | None = None) -> tuple[float, float, float]:
    """Nearest point of polyline ``pts`` (P, 2) (segments ``lo..hi-1``; arc lengths ``cum``,
    computed when not given) to ``p`` (2,): ``(arc, lateral, distance)``, lateral positive to
    the left."""
    cum = arc_length(pts) if cum is None else cum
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


def project_many(points: np.ndarray, pts: np.ndarray, cum: np.ndarray | None = None):
    """Arc length, distance and nearest segment index ``(N,)`` of ``points`` (N, 2) on
    polyline ``pts`` (P, 2)."""
    cum = arc_length(pts) if cum is None else cum
    a, d = pts[:-1], np.diff(pts, axis=0)
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * d).sum(-1) / l2, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
    i = dist.argmin(1)
    n = np.arange(len(points))
    return cum[i] + t[n, i] * np.sqrt(l2[i]), dist[n, i], i


@dataclass(frozen=True)
class Segments:
    """The segments of one or more polylines, flattened for nearest-segment queries: starts
    ``a`` (N, 2), vectors ``d`` (N, 2), squared lengths ``l2`` (N,) (at least 1e-12) and the
    index of the polyline each one belongs to, ``owner`` (N,)."""

    a: np.ndarray
    d: np.ndarray
    l2: np.ndarray
    owner: np.ndarray

    @staticmethod
    def of(polylines: list[np.ndarray]) -> Segments:
        a = [p[:-1] for p in polylines]
        d = [np.diff(p, axis=0) for p in polylines]
        own = [np.full(max(len(p) - 1, 0), k) for k, p in enumerate(polylines)]
        a_ = np.concatenate(a) if a else np.zeros((0, 2))
        d_ = np.concatenate(d) if d else np.zeros((0, 2))
        own_ = np.concatenate(own).astype(np.int64) if own else np.zeros(0, np.int64)
        return Segments(a_, d_, np.maximum((d_ * d_).sum(1), 1e-12), own_)

    @property
    def heading(self) -> np.ndarray:
        """Direction of each segment (N,), radians."""
        return np.arctan2(self.d[:, 1], self.d[:, 0])

    def dist_to_each(self, p: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` of one point ``p`` (2,) to every segment."""
        t = np.clip(((p - self.a) * self.d).sum(axis=1) / self.l2, 0.0, 1.0)
        return np.hypot(*(self.a + t[:, None] * self.d - p).T)

    def dist(self, points: np.ndarray) -> np.ndarray:
        """Distance ``(N,)`` of ``points`` (N, 2) to the nearest segment (``inf`` without
        segments)."""
        if len(self.a) == 0:
            return np.full(len(points), np.inf)
        rel = points[:, None, :] - self.a[None]
        t = np.clip((rel * self.d).sum(-1) / self.l2, 0.0, 1.0)
        return np.linalg.norm(rel - t[..., None] * self.d, axis=-1).min(1)


def points_dist(points: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` of ``points`` (N, 2) to polyline ``pts`` (P, 2)."""
    return Segments.of([pts]).dist(points)


# ------------------------------------------------------------------------------------------
# Frames and boxes


def to_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (..., 2) into frames ``pose`` (..., 3) = (x, y, yaw) (broadcasting)."""
    d = xy - pose[..., :2]
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def from_frame(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Points (..., 2) in frames ``pose`` (..., 3) back to the world (broadcasting)."""
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack([pose[..., 0] + c * xy[..., 0] - s * xy[..., 1],
                     pose[..., 1] + s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of oriented boxes (broadcasting inputs), counter-clockwise from
    the rear right one."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = np.asarray(length) / 2, np.asarray(width) / 2
    u = np.stack([c * hl, s * hl], -1)
    v = np.stack([-s * hw, c * hw], -1)
    ctr = np.stack([x, y], -1)
    return np.stack([ctr - u - v, ctr + u - v, ctr + u + v, ctr - u + v], -2)


# ------------------------------------------------------------------------------------------
# Lane -> traffic light / stop sign


@dataclass(frozen=True)
class LaneControl:
    """One stop control of one lane: ``kind`` "light" or "sign", ``index`` of the item in
    ``map.traffic_lights`` / ``map.stop_signs``, ``lane`` its row in ``map.lanes``."""

    kind: Literal["light", "sign"]
    index: int
    lane: int


def lane_controls(m: SceneMap) -> list[LaneControl]:
    """Every (traffic light or stop sign, controlled lane) pair of map ``m``: lights first,
    then signs, each in map order with its lanes in its listed order. Lane ids not in the map
    are skipped."""
    row = m.lane_index()
    out = []
    for kind, items in (("light", m.traffic_lights), ("sign", m.stop_signs)):
        for i, item in enumerate(items):
            out.extend(LaneControl(kind, i, row[int(lid)]) for lid in item.lane_ids
                       if int(lid) in row)
    return out
