"""Geometry kernels: boxes, overlap, TTC, polylines, polygons, frames, traffic-light lookup.

The ground floor of the library (numbers only). Everything except the traffic-light table is
batched in torch over any leading axes with broadcasting, in float32 or float64, without Python
loops over boxes, pairs or points; numpy arrays and Python numbers are accepted and converted.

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
"""

from maple.geometry.boxes import (
    box_corners,
    box_separation,
    boxes_overlap,
    pair_mask,
    pairwise_overlap,
)
from maple.geometry.lights import light_state_at, light_state_table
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

__all__ = [
    "TTC_INFRACTION", "PolylineProjection", "box_corners", "box_separation", "boxes_overlap",
    "boxes_ttc", "from_frame", "heading_error", "light_state_at", "light_state_table",
    "min_ttc", "pad_polygons", "pair_mask", "pairwise_overlap", "pairwise_overlap_and_ttc",
    "point_in_polygon",
    "points_in_any_polygon", "polyline_lengths", "progress_increments", "project_to_polyline",
    "projected_overlap", "rotate", "route_progress", "time_to_collision", "to_frame",
    "wrap_angle",
]
