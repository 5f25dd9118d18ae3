"""Geometry kernels: boxes, overlap, TTC, polylines, polygons, frames.

The ground floor of the library (numbers only). The kernels named here are batched in torch over
any leading axes with broadcasting, in float32 or float64, without Python loops over boxes,
pairs or points; numpy arrays and Python numbers are accepted and converted.

Conventions (see each module):
- Angles in radians, counter-clockwise from +x, wrapped to (-pi, pi]; a box's length runs
  along its heading.
- Boxes overlap when their intersection has positive area; touching boxes do not
  (:mod:`~maple.geometry.boxes`, with a tolerance argument).
- TTC: constant velocity and heading, projected every 0.1 s up to 3 s; the first projected
  time the boxes overlap, 0 if overlapping now, ``inf`` if never (:mod:`~maple.geometry.ttc`).
- Polyline projection: arc length from the first point, lateral offset positive to the left
  of the direction of travel (:mod:`~maple.geometry.polylines`).
- Point in polygon: even-odd rule; points exactly on an edge may go either way.

The numpy helpers that run without torch (the generator, importers, sample builder, simulator
and edits: angle wrap, polyline length / resampling / projection, frames, box corners, the
lane -> light lookup) live in :mod:`maple.geometry.planar`. Names here load lazily, so that
``import maple.geometry.planar`` does not import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_HOME = {
    "boxes": ["box_corners", "box_separation", "boxes_overlap", "pair_mask", "pairwise_overlap"],
    "polygons": ["pad_polygons", "point_in_polygon", "points_in_any_polygon"],
    "polylines": ["PolylineProjection", "polyline_lengths", "progress_increments",
                  "project_to_polyline", "route_progress"],
    "transforms": ["from_frame", "heading_error", "rotate", "to_frame", "wrap_angle"],
    "ttc": ["TTC_INFRACTION", "boxes_ttc", "min_ttc", "pairwise_overlap_and_ttc",
            "projected_overlap", "time_to_collision"],
}
_MODULE_OF = {name: mod for mod, names in _HOME.items() for name in names}
__all__ = [
    "TTC_INFRACTION", "PolylineProjection", "box_corners", "box_separation", "boxes_overlap",
    "boxes_ttc", "from_frame", "heading_error", "min_ttc", "pad_polygons", "pair_mask",
    "pairwise_overlap", "pairwise_overlap_and_ttc", "point_in_polygon", "points_in_any_polygon",
    "polyline_lengths", "progress_increments", "project_to_polyline", "projected_overlap",
    "rotate", "route_progress", "time_to_collision", "to_frame", "wrap_angle",
]
assert sorted(__all__) == sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'maple.geometry' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"maple.geometry.{mod}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # the names for type checkers and editors
    from maple.geometry.boxes import (
        box_corners,
        box_separation,
        boxes_overlap,
        pair_mask,
        pairwise_overlap,
    )
    from maple.geometry.polygons import pad_polygons, point_in_polygon, points_in_any_polygon
    from maple.geometry.polylines import (
        PolylineProjection,
        polyline_lengths,
        progress_increments,
        project_to_polyline,
        route_progress,
    )
    from maple.geometry.transforms import from_frame, heading_error, rotate, to_frame, wrap_angle
    from maple.geometry.ttc import (
        TTC_INFRACTION,
        boxes_ttc,
        min_ttc,
        pairwise_overlap_and_ttc,
        projected_overlap,
        time_to_collision,
    )
