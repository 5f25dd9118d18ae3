"""Paths of the tracks: poses at arc lengths along a path, a lane and its successors, the
lane nearest to a point (the page's map click for "Add an agent")."""

from __future__ import annotations

import math

import numpy as np

from maple.geometry.planar import Segments, arc_length, polyline_length, project, wrap_angle
from maple.scene.types import AgentTracks, Scene


def copy_agents(agents: AgentTracks) -> AgentTracks:
    return agents.select(slice(None))


def along(points: np.ndarray, yaws: np.ndarray, s: np.ndarray, start_yaw: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Poses at arc lengths ``s`` (K,) along the path ``points`` (P, 2) whose headings are
    ``yaws`` (P,); straight on past either end. Returns xy (K, 2) and yaw (K,)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points, yaws = points[keep], np.unwrap(yaws[keep])
    s = np.asarray(s, np.float64)
    if len(points) < 2:  # a stationary path: straight on along the start heading
        d = np.array([math.cos(start_yaw), math.sin(start_yaw)])
        return points[0] + s[:, None] * d, np.full(len(s), wrap_angle(start_yaw))
    cum = arc_length(points)
    xy = np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], -1)
    yaw = np.interp(s, cum, yaws)
    for end, sel, base, ref in ((0, s < 0, points[0], 0.0), (-1, s > cum[-1], points[-1], cum[-1])):
        if np.any(sel):
            a = points[1] - points[0] if end == 0 else points[-1] - points[-2]
            h = math.atan2(a[1], a[0])
            xy[sel] = base + (s[sel] - ref)[:, None] * np.array([math.cos(h), math.sin(h)])
            yaw[sel] = h
    return xy, wrap_angle(yaw)


def lane_path(scene: Scene, lane_id: int, length: float) -> np.ndarray:
    """The centerline of ``lane_id`` followed by its first successors until ``length`` (m)."""
    lane = scene.map.lane(lane_id)
    parts, seen = [lane.centerline], {lane_id}
    total = polyline_length(lane.centerline)
    while total < length and lane.successors and lane.successors[0] not in seen:
        lane = scene.map.lane(lane.successors[0])
        seen.add(lane.id)
        parts.append(lane.centerline[1:])
        total += polyline_length(lane.centerline)
    return np.concatenate(parts, axis=0)


def path_yaws(points: np.ndarray) -> np.ndarray:
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def nearest_lane(scene: Scene, xy: tuple[float, float] | np.ndarray
                 ) -> tuple[int, float, float] | None:
    """The lane whose centerline passes nearest to the point ``xy`` (world, m): ``(lane id, arc
    length of the nearest point from the centerline's start, distance)``; None without lanes."""
    lanes = [lane for lane in scene.map.lanes if len(lane.centerline) >= 2]
    if not lanes:
        return None
    p = np.asarray(xy, np.float64)[:2]
    segs = Segments.of([np.asarray(lane.centerline, np.float64) for lane in lanes])
    lane = lanes[int(segs.owner[int(np.argmin(segs.dist_to_each(p)))])]
    arc, _lateral, dist = project(p, np.asarray(lane.centerline, np.float64))
    return int(lane.id), arc, dist


__all__ = ["along", "copy_agents", "lane_path", "nearest_lane", "path_yaws"]
