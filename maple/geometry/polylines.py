"""Projection of points onto polylines (lanes, routes): arc length, lateral offset, heading.

Shapes follow numpy broadcasting of a point against a polyline: ``points`` (*B, 2) and
``polyline`` (*C, P, 2) give results of shape ``broadcast(B, C)``. Examples: M points on one
polyline, (M, 2) with (P, 2) -> (M,); one point per polyline, (S, 2) with (S, P, 2) -> (S,);
M points per scene on that scene's polyline, (S, M, 2) with ``polyline[:, None]`` (S, 1, P, 2)
-> (S, M). Memory grows as the broadcast shape times P.

Conventions: the polyline runs in its direction of travel; ``lateral`` is positive to the
left of it. Zero-length segments (repeated points) are skipped. ``polyline_valid`` (*C, P)
marks padded points; a segment is used when both its points are valid.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from maple.geometry._common import as_float, as_mask, safe_div, safe_norm


class PolylineProjection(NamedTuple):
    """Nearest point of a polyline to each query point; every field has the broadcast shape.

    ``arc_length``: distance along the polyline from its first point to the nearest point,
    in [0, total length] (as shapely's ``LineString.project``). ``lateral``: signed distance,
    positive when the point is left of the polyline's direction of travel; ``|lateral| ==
    distance`` (beyond the ends it is the signed distance to the end point). ``heading``:
    direction of the nearest segment, radians. ``segment``: index i of that segment (points i,
    i + 1), int64. ``distance``: Euclidean distance to the polyline (shapely's ``distance``).
    A polyline with fewer than two valid points gives segment -1, distance ``inf`` and zeros
    elsewhere; one whose valid points all coincide (or a single unpadded point) is treated as
    that point (heading 0, lateral = distance).
    """

    arc_length: Tensor
    lateral: Tensor
    heading: Tensor
    segment: Tensor
    distance: Tensor


def polyline_lengths(polyline: Tensor, polyline_valid: Tensor | None = None) -> Tensor:
    """Cumulative arc length at every point, (*C, P); padded points repeat the previous value."""
    (polyline,) = as_float(polyline)
    seg = safe_norm(polyline[..., 1:, :] - polyline[..., :-1, :])  # (*C, P-1)
    if polyline_valid is not None:
        v = as_mask(polyline_valid, polyline)
        seg = torch.where(v[..., 1:] & v[..., :-1], seg, torch.zeros_like(seg))
    return torch.cat([torch.zeros_like(seg[..., :1]), seg.cumsum(-1)], dim=-1)


def project_to_polyline(
    points: Tensor, polyline: Tensor, polyline_valid: Tensor | None = None,
) -> PolylineProjection:
    """Project ``points`` (*B, 2) onto ``polyline`` (*C, P, 2); see :class:`PolylineProjection`.

    Differentiable in points and polyline (arc length, lateral, distance). Ties between
    equally near segments go to the first.
    """
    points, polyline = as_float(points, polyline)
    if polyline.shape[-2] == 0:
        raise ValueError("project_to_polyline needs polylines with at least one point")
    if polyline.shape[-2] == 1:  # a single point: one zero-length segment
        polyline = torch.cat([polyline, polyline], dim=-2)
        if polyline_valid is not None:
            pv = as_mask(polyline_valid, polyline)
            polyline_valid = torch.cat([pv, pv], dim=-1)
    start, end = polyline[..., :-1, :], polyline[..., 1:, :]  # (*C, S, 2), S = P - 1
    seg = end - start
    seg_len2 = (seg * seg).sum(-1)  # (*C, S)
    nondegenerate = seg_len2 > 0
    if polyline_valid is None:
        seg_valid = torch.ones_like(nondegenerate)
    else:
        v = as_mask(polyline_valid, polyline)
        seg_valid = v[..., 1:] & v[..., :-1]
    usable = seg_valid & nondegenerate
    # Where a polyline has no non-degenerate valid segment, fall back to its valid ones.
    usable = torch.where(usable.any(-1, keepdim=True), usable, seg_valid)

    # The nearest segment is searched without autograd (nothing of the (*BC, S) search is kept
    # for the backward pass); the outputs are then computed on that segment alone, with the
    # same arithmetic, so values are unchanged and gradients flow through the picked segment.
    with torch.no_grad():  # coordinates apart: no reductions over a size-2 axis
        sx, sy = seg[..., 0], seg[..., 1]  # (*C, S)
        rx = points[..., None, 0] - start[..., 0]  # (*BC, S)
        ry = points[..., None, 1] - start[..., 1]
        t = safe_div(rx * sx + ry * sy, seg_len2).clamp(0.0, 1.0)
        ox, oy = rx - t * sx, ry - t * sy  # from the nearest point on each segment to the point
        dist2 = torch.where(usable, ox * ox + oy * oy, math.inf)
        k = dist2.argmin(-1, keepdim=True)  # (*BC, 1)
        found = torch.isfinite(dist2.gather(-1, k)[..., 0])
    shape = dist2.shape[:-1]

    def pick(x: Tensor) -> Tensor:  # (*C or *BC, S) -> (*BC,)
        return x.expand(*shape, x.shape[-1]).gather(-1, k)[..., 0]

    seg_x, seg_y = pick(seg[..., 0]), pick(seg[..., 1])
    rel_x = points[..., 0].expand(shape) - pick(start[..., 0])
    rel_y = points[..., 1].expand(shape) - pick(start[..., 1])
    t_k = safe_div(rel_x * seg_x + rel_y * seg_y, pick(seg_len2)).clamp(0.0, 1.0)
    off_x, off_y = rel_x - t_k * seg_x, rel_y - t_k * seg_y
    distance = safe_norm(torch.stack([off_x, off_y], -1))
    cross = seg_x * rel_y - seg_y * rel_x  # > 0: left of the segment's line
    lateral = torch.where(cross >= 0, distance, -distance)
    seg_len = safe_norm(torch.stack([seg_x, seg_y], -1))
    cum = polyline_lengths(polyline, polyline_valid)  # (*C, P)
    arc = pick(cum[..., :-1]) + t_k * seg_len
    heading = torch.where(seg_len > 0, torch.atan2(seg_y, seg_x), torch.zeros_like(seg_len))
    zero = torch.zeros_like(distance)
    return PolylineProjection(
        arc_length=torch.where(found, arc, zero),
        lateral=torch.where(found, lateral, zero),
        heading=torch.where(found, heading, zero),
        segment=torch.where(found, k[..., 0], torch.full_like(k[..., 0], -1)),
        distance=torch.where(found, distance, torch.full_like(distance, math.inf)),
    )


def route_progress(
    positions: Tensor, route: Tensor, route_valid: Tensor | None = None,
) -> Tensor:
    """Progress (arc length, metres) along ``route`` of each position.

    ``positions`` (..., T, 2); ``route`` (P, 2) or batched with the broadcast rule of the module
    docstring (e.g. (B, 1, P, 2) for positions (B, T, 2)). Returns (..., T), clamped to
    [0, route length]. For per-step increments see :func:`progress_increments`.
    """
    return project_to_polyline(positions, route, route_valid).arc_length


def progress_increments(progress: Tensor, valid: Tensor | None = None) -> Tensor:
    """Incremental progress between consecutive steps: (..., T) -> (..., T - 1).

    ``out[..., t] = progress[..., t + 1] - progress[..., t]`` (negative when moving backwards);
    with ``valid`` (..., T), increments touching an invalid step are 0.
    """
    (progress,) = as_float(progress)
    inc = progress[..., 1:] - progress[..., :-1]
    if valid is not None:
        v = as_mask(valid, progress)
        inc = torch.where(v[..., 1:] & v[..., :-1], inc, torch.zeros_like(inc))
    return inc
