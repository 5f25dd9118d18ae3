"""A map as world-frame line strips, one function for a scene and for a batch sample: what
the Rerun logger logs and the viser app draws."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.sample_view import to_world


@dataclass(frozen=True)
class MapLines:
    """``polylines[kind]``: (N, 2) float64 world polylines of at least two points, for kind in
    :data:`~workbench.rerun.schema.MAP_KINDS` (crosswalks closed: first point repeated; a
    batch has no crosswalks or stop lines); ``center`` (2,) the map's centre (a batch: the
    sample's origin)."""

    scene_id: str
    center: np.ndarray
    polylines: dict[str, list[np.ndarray]]


def _keep(lines: list) -> list[np.ndarray]:
    return [p for p in (np.asarray(x, dtype=np.float64).reshape(-1, 2) for x in lines)
            if len(p) >= 2]


def map_lines(scene_or_batch: Any, sample: int = 0) -> MapLines:
    """The map of a :class:`~maple.scene.types.Scene` (world coordinates: lanes, boundaries,
    road edges, crosswalks, stop lines), or of sample ``sample`` of a
    :class:`~maple.data.dataset.Batch` (its map polylines, taken from the sample's frame to
    the world)."""
    if hasattr(scene_or_batch, "map"):
        m = scene_or_batch.map
        lines = {
            "centerlines": _keep(ln.centerline for ln in m.lanes),
            "boundaries": _keep(b for ln in m.lanes for b in (ln.left_boundary,
                                                             ln.right_boundary)),
            "road_edges": _keep(m.road_edges),
            "crosswalks": _keep(np.concatenate([c, c[:1]]) for c in map(np.asarray, m.crosswalks)
                                if len(c) >= 2),
            "stop_lines": _keep(s.points for s in m.stop_lines),
        }
        x0, y0, x1, y1 = m.bounds()
        return MapLines(str(scene_or_batch.meta.scene_id),
                        np.array([(x0 + x1) / 2, (y0 + y1) / 2]), lines)
    batch, b = scene_or_batch, sample
    origin = batch.origin[b].detach().cpu().numpy().astype(np.float64)
    heading = float(batch.yaw[b])

    def world(t: Any) -> np.ndarray:
        return to_world(t[b].detach().cpu().numpy().astype(np.float64), origin, heading)

    mask = batch.map_mask[b].cpu().numpy().astype(bool)
    bounds = batch.map_has_bounds[b].cpu().numpy().astype(bool) & mask
    pts, left, right = world(batch.map_points), world(batch.map_left), world(batch.map_right)
    emask = batch.edge_mask[b].cpu().numpy().astype(bool)
    lines = {"centerlines": _keep(pts[mask]),
             "boundaries": _keep(list(left[bounds]) + list(right[bounds])),
             "road_edges": _keep(world(batch.edge_points)[emask])}
    return MapLines(str(batch.scene_id[b]), origin, lines)


__all__ = ["MapLines", "map_lines"]
