"""Stop lines of a scene for the closed-loop simulator: light-controlled and stop-sign lane
ends (:mod:`maple.eval.sim` checks crossings, the expert stops before them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple.geometry.planar import lane_controls
from maple.scene.types import Scene


@dataclass(frozen=True)
class StopPoint:
    """A lane's stop line (the lane's end, as :mod:`maple.scene.checks`): ``point`` (2,) and the
    unit driving direction ``tangent`` (2,); ``light`` / ``sign`` index the map's lists."""

    lane_id: int
    point: np.ndarray
    tangent: np.ndarray
    light: int = -1
    sign: int = -1

    def front_offset(self, front: np.ndarray, heading: np.ndarray) -> tuple[float, float, bool]:
        """``(longitudinal, lateral, aligned)`` of a front point; lon < 0 before the line."""
        r = front - self.point
        lon = float(r @ self.tangent)
        lat = float(r[1] * self.tangent[0] - r[0] * self.tangent[1])
        return lon, lat, bool(heading @ self.tangent > 0.5)


def stop_points(scene: Scene) -> list[StopPoint]:
    """Every light-controlled and stop-sign lane end of the map."""
    out = []
    for ctl in lane_controls(scene.map):
        lane = scene.map.lanes[ctl.lane]
        c = lane.centerline
        t = c[-1] - c[-2]
        t = t / max(float(np.linalg.norm(t)), 1e-9)
        kw = {ctl.kind: ctl.index}
        out.append(StopPoint(lane.id, c[-1].copy(), t, **kw))
    return out
