"""Point-in-polygon tests (even-odd rule, vectorized), e.g. drivable-area compliance.

Polygons are (P, 2) vertex arrays without the closing point repeated (the scene convention);
batched polygons are (*C, P, 2) with an optional vertex mask (*C, P) for padding. ``points``
(*B, 2) broadcast against the polygons' leading axes, as in :mod:`maple.geometry.polylines`:
(M, 2) points in one (P, 2) polygon give (M,).

Points exactly on an edge or a vertex may be reported inside or outside (whichever side
rounding puts them); strictly interior and exterior points are exact up to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from maple.geometry._common import as_float, as_mask


def _next_valid(valid: Tensor) -> Tensor:
    """For each vertex, the index of the next valid vertex, cyclically, (*C, P) int64."""
    p = valid.shape[-1]
    idx = torch.arange(p, device=valid.device).expand(valid.shape)
    cand = torch.where(valid, idx, torch.full_like(idx, p))
    suffix_min = cand.flip(-1).cummin(-1).values.flip(-1)  # min over positions >= i
    nxt = torch.cat([suffix_min[..., 1:], torch.full_like(suffix_min[..., :1], p)], dim=-1)
    first = cand.amin(-1, keepdim=True).expand(valid.shape)
    nxt = torch.where(nxt == p, first, nxt)
    return nxt.clamp(max=p - 1)


def point_in_polygon(
    points: Tensor, polygon: Tensor, polygon_valid: Tensor | None = None,
) -> Tensor:
    """Whether each point lies inside the polygon (even-odd rule): bool ``broadcast(B, C)``.

    ``points`` (*B, 2); ``polygon`` (*C, P, 2), simple or not (concave is fine; for
    self-intersecting ones the even-odd rule decides); ``polygon_valid`` (*C, P): padded vertices
    are skipped wherever they are. Fewer than three valid vertices: nothing is inside.
    """
    points, polygon = as_float(points, polygon)
    if polygon_valid is None:
        valid = torch.ones(polygon.shape[:-1], dtype=torch.bool, device=polygon.device)
    else:
        valid = as_mask(polygon_valid, polygon).expand(polygon.shape[:-1])
    if polygon.shape[-2] == 0:
        shape = torch.broadcast_shapes(points.shape[:-1], polygon.shape[:-2])
        return torch.zeros(shape, dtype=torch.bool, device=points.device)
    nxt = _next_valid(valid)
    a = polygon
    b = polygon.gather(-2, nxt[..., None].expand(polygon.shape))
    px, py = points[..., None, 0], points[..., None, 1]  # (*B, 1)
    ax, ay, bx, by = a[..., 0], a[..., 1], b[..., 0], b[..., 1]  # (*C, P)
    straddles = (ay > py) != (by > py)  # (*BC, P); implies ay != by
    dy = torch.where(straddles, by - ay, torch.ones_like(by - ay))
    x_cross = ax + (py - ay) * (bx - ax) / dy
    crossing = straddles & (px < x_cross) & valid
    return crossing.sum(-1) % 2 == 1


def pad_polygons(
    polygons: Sequence[np.ndarray | Tensor], dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> tuple[Tensor, Tensor]:
    """Stack polygons of different sizes: vertices (G, P_max, 2) and vertex mask (G, P_max).

    Build this once per map and pass it to :func:`points_in_any_polygon`.
    """
    dtype = dtype or torch.get_default_dtype()
    g = len(polygons)
    p_max = max((len(p) for p in polygons), default=0)
    verts = torch.zeros((g, p_max, 2), dtype=dtype, device=device)
    mask = torch.zeros((g, p_max), dtype=torch.bool, device=device)
    for i, poly in enumerate(polygons):  # one copy per polygon, not per point
        n = len(poly)
        verts[i, :n] = torch.as_tensor(poly, dtype=dtype, device=device).reshape(n, 2)
        mask[i, :n] = True
    return verts, mask


def points_in_any_polygon(
    points: Tensor, polygons: Sequence[np.ndarray | Tensor] | tuple[Tensor, Tensor],
) -> Tensor:
    """Whether each point (*B, 2) lies inside at least one polygon: bool (*B,).

    ``polygons``: a list of (P_i, 2) polygons (e.g. ``SceneMap.drivable_areas``), or the
    ``(vertices, mask)`` pair of :func:`pad_polygons`. An empty list: nothing is inside.
    Memory grows as points x polygons x P_max.
    """
    (points,) = as_float(points)
    if (isinstance(polygons, tuple) and len(polygons) == 2 and isinstance(polygons[0], Tensor)
            and polygons[0].dim() == 3 and polygons[1].dtype == torch.bool):
        verts, mask = polygons
    else:
        verts, mask = pad_polygons(polygons, dtype=points.dtype, device=points.device)
    if verts.shape[0] == 0:
        return torch.zeros(points.shape[:-1], dtype=torch.bool, device=points.device)
    inside = point_in_polygon(points[..., None, :], verts.to(points.dtype), mask)  # (*B, G)
    return inside.any(-1)
