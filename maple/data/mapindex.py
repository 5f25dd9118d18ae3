"""A per-scene map index: lanes cut into fixed-size segments, nearest-lane lookup for many points.

Built once per (scene map, config) and cached by :mod:`maple.data.samples`. Everything here is in
the scene's world frame; samples transform into their ego frame.

- Lanes are split into ``ceil(L / segment_length)`` equal pieces by arc length; each piece is
  resampled to ``segment_points`` evenly spaced points. A piece is one map token (its *segment*).
  Road edges are split the same way.
- For lookups, every lane is also resampled densely (<= 1 m spacing) into a k-d tree of points
  carrying (lane, arc position, heading). :meth:`MapIndex.locate` answers "which lane segment is
  this point on" for thousands of points at once: the nearest dense lane point within
  ``lane_match_distance`` whose heading agrees within ``lane_match_heading`` (heading check
  skipped where asked, e.g. pedestrians).
- Traffic control per lane: the first traffic light listing the lane (its stop point projected
  onto the lane gives the stop arc position) and the first stop sign listing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from maple.data.config import SampleConfig
from maple.geometry.planar import (
    arc_length,
    interp_polyline,
    lane_controls,
    project,
    split_polyline,
    wrap_angle,
)
from maple.scene.types import SceneMap

DENSE_SPACING = 1.0  # metres between lookup points along a lane


def light_state_table(m: SceneMap, num_steps: int) -> np.ndarray:
    """``(L, S)`` int64 :class:`~maple.scene.types.LightState` of every traffic light of ``m``
    per step (``(0, num_steps)`` without lights)."""
    if not m.traffic_lights:
        return np.zeros((0, num_steps), np.int64)
    return np.stack([tl.states for tl in m.traffic_lights]).astype(np.int64)


@dataclass
class MapIndex:
    """Lane segments, road-edge pieces and a point index of one scene map (world frame).

    Shapes: Ns segments of P points; Nl lanes; Ne edge pieces; L traffic lights; S scene steps.
    ``seg_points``/``seg_left``/``seg_right`` (Ns, P, 2); ``seg_lane`` (Ns,) lane position in
    ``map.lanes``; ``seg_lane_id``, ``seg_type``, ``seg_intersection``, ``seg_has_bounds``,
    ``seg_light`` (light position or -1), ``seg_stop_sign``, ``seg_speed_limit`` (m/s) (Ns,);
    ``lane_seg_start``,
    ``lane_num_segs``, ``lane_length``, ``lane_light``, ``lane_light_s``, ``lane_sign_s`` (Nl,)
    (arc positions of the stop points; NaN where none); ``light_states`` (L, S) LightState;
    ``edge_points`` (Ne, P, 2).
    """

    seg_points: np.ndarray
    seg_left: np.ndarray
    seg_right: np.ndarray
    seg_has_bounds: np.ndarray
    seg_lane: np.ndarray
    seg_lane_id: np.ndarray
    seg_type: np.ndarray
    seg_intersection: np.ndarray
    seg_light: np.ndarray
    seg_stop_sign: np.ndarray
    seg_speed_limit: np.ndarray
    lane_seg_start: np.ndarray
    lane_num_segs: np.ndarray
    lane_length: np.ndarray
    lane_light: np.ndarray
    lane_light_s: np.ndarray
    lane_sign_s: np.ndarray
    light_states: np.ndarray
    edge_points: np.ndarray
    pt_lane: np.ndarray
    pt_s: np.ndarray
    pt_heading: np.ndarray
    tree: cKDTree | None
    match_distance: float
    match_heading: float

    @property
    def num_segments(self) -> int:
        return int(self.seg_points.shape[0])

    @staticmethod
    def build(m: SceneMap, config: SampleConfig, num_steps: int) -> MapIndex:
        P = config.segment_points
        pieces, lefts, rights, has_b, seg_lane = [], [], [], [], []
        seg_start, seg_count, lengths = [], [], []
        pt_xy, pt_lane, pt_s, pt_head = [], [], [], []
        for li, lane in enumerate(m.lanes):
            c = lane.centerline
            cum = arc_length(c)
            total = float(cum[-1])
            segs, starts = split_polyline(c, config.segment_length, P)
            seg_start.append(len(pieces))
            seg_count.append(len(segs))
            lengths.append(total)
            ok = len(lane.left_boundary) >= 2 and len(lane.right_boundary) >= 2
            frac = (starts[:-1, None] + (starts[1:] - starts[:-1])[:, None]
                    * np.linspace(0, 1, P)) / max(total, 1e-9)
            pieces.extend(segs)
            seg_lane.extend([li] * len(segs))
            has_b.extend([ok] * len(segs))
            if ok:  # every piece's boundaries at once (the same values as piece by piece)
                lb, rb = lane.left_boundary, lane.right_boundary
                lefts.extend(interp_polyline(lb, frac * arc_length(lb)[-1]))
                rights.extend(interp_polyline(rb, frac * arc_length(rb)[-1]))
            else:
                lefts.extend(segs.copy())
                rights.extend(segs.copy())
            n = max(2, math.ceil(total / DENSE_SPACING) + 1)
            s = np.linspace(0.0, total, n)
            xy, ahead, behind = interp_polyline(
                c, np.stack([s, np.minimum(s + 0.5, total + 0.5), s - 0.5]), cum)
            d = ahead - behind
            pt_xy.append(xy)
            pt_lane.append(np.full(n, li))
            pt_s.append(s)
            pt_head.append(np.arctan2(d[:, 1], d[:, 0]))

        Nl, S = len(m.lanes), num_steps
        lane_light = np.full(Nl, -1, np.int64)
        lane_light_s = np.full(Nl, np.nan)
        lane_sign_s = np.full(Nl, np.nan)
        for c in lane_controls(m):  # a lane's first light and first sign
            lane = m.lanes[c.lane]
            if c.kind == "light" and lane_light[c.lane] < 0:
                lane_light[c.lane] = c.index
                lane_light_s[c.lane] = project(m.traffic_lights[c.index].stop_point,
                                               lane.centerline)[0]
            elif c.kind == "sign" and np.isnan(lane_sign_s[c.lane]):
                lane_sign_s[c.lane] = project(m.stop_signs[c.index].position, lane.centerline)[0]
        light_states = light_state_table(m, S)

        edges = [split_polyline(e, config.segment_length, P)[0] for e in m.road_edges
                 if len(e) >= 2]
        seg_lane_arr = np.asarray(seg_lane, np.int64)
        ptxy = np.concatenate(pt_xy) if pt_xy else np.zeros((0, 2))
        return MapIndex(
            seg_points=np.asarray(pieces, np.float64).reshape(-1, P, 2),
            seg_left=np.asarray(lefts, np.float64).reshape(-1, P, 2),
            seg_right=np.asarray(rights, np.float64).reshape(-1, P, 2),
            seg_has_bounds=np.asarray(has_b, bool),
            seg_lane=seg_lane_arr,
            seg_lane_id=np.asarray([m.lanes[i].id for i in seg_lane], np.int64),
            seg_type=np.asarray([int(m.lanes[i].lane_type) for i in seg_lane], np.int64),
            seg_intersection=np.asarray([m.lanes[i].is_intersection for i in seg_lane], bool),
            seg_light=lane_light[seg_lane_arr] if Nl else np.zeros(0, np.int64),
            seg_stop_sign=~np.isnan(lane_sign_s[seg_lane_arr]) if Nl else np.zeros(0, bool),
            seg_speed_limit=np.asarray([m.lanes[i].speed_limit for i in seg_lane], np.float64),
            lane_seg_start=np.asarray(seg_start, np.int64),
            lane_num_segs=np.asarray(seg_count, np.int64),
            lane_length=np.asarray(lengths, np.float64),
            lane_light=lane_light,
            lane_light_s=lane_light_s,
            lane_sign_s=lane_sign_s,
            light_states=light_states,
            edge_points=(np.concatenate(edges) if edges else np.zeros((0, P, 2))),
            pt_lane=np.concatenate(pt_lane) if pt_lane else np.zeros(0, np.int64),
            pt_s=np.concatenate(pt_s) if pt_s else np.zeros(0),
            pt_heading=np.concatenate(pt_head) if pt_head else np.zeros(0),
            tree=cKDTree(ptxy) if len(ptxy) else None,
            match_distance=config.lane_match_distance,
            match_heading=config.lane_match_heading,
        )

    def with_lights(self, m: SceneMap, num_steps: int) -> MapIndex:
        """This index with the light states of ``m`` (a map with this index's geometry, lanes
        and lights, e.g. a cut or padded copy of a scene): everything else is shared, not
        copied."""
        if len(m.traffic_lights) != len(self.light_states):
            raise ValueError(f"map has {len(m.traffic_lights)} traffic lights, the index "
                             f"{len(self.light_states)}")
        return replace(self, light_states=light_state_table(m, num_steps))

    def locate(self, xy: np.ndarray, yaw: np.ndarray, check_heading: np.ndarray,
               k: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lane, arc position and lane segment of many points at once.

        ``xy`` (N, 2) world, ``yaw`` (N,), ``check_heading`` (N,) bool. Returns ``lane`` (N,)
        int64 (lane position, -1: on no lane), ``s`` (N,) arc position along that lane (0 where
        none) and ``seg`` (N,) int64 global segment index (-1 where none).
        """
        N = len(xy)
        lane = np.full(N, -1, np.int64)
        s = np.zeros(N)
        seg = np.full(N, -1, np.int64)
        if self.tree is None or N == 0:
            return lane, s, seg
        k = min(k, self.tree.n)
        dist, idx = self.tree.query(xy, k=k, distance_upper_bound=self.match_distance)
        dist, idx = dist.reshape(N, k), idx.reshape(N, k)
        found = np.isfinite(dist)
        idx_safe = np.where(found, idx, 0)
        dh = np.abs(wrap_angle(self.pt_heading[idx_safe] - yaw[:, None]))
        ok = found & ((dh < self.match_heading) | ~check_heading[:, None])
        first = np.argmax(ok, axis=1)  # nearest acceptable (query results are sorted)
        hit = ok[np.arange(N), first]
        p = idx_safe[np.arange(N), first]
        lane[hit] = self.pt_lane[p[hit]]
        s[hit] = self.pt_s[p[hit]]
        L = lane[hit]
        seg_len = self.lane_length[L] / self.lane_num_segs[L]
        within = np.minimum((s[hit] / np.maximum(seg_len, 1e-9)).astype(np.int64),
                            self.lane_num_segs[L] - 1)
        seg[hit] = self.lane_seg_start[L] + within
        return lane, s, seg

    def nearby_segments(self, center: np.ndarray, radius: float, max_n: int) -> np.ndarray:
        """Segment indices (<= max_n,) with a point within ``radius`` of ``center``, nearest
        first."""
        if self.num_segments == 0:
            return np.zeros(0, np.int64)
        d = np.sqrt(((self.seg_points - center) ** 2).sum(-1)).min(-1)
        cand = np.flatnonzero(d <= radius)
        # millimetre-rounded distances, ties by index: an order that survives rigid motions
        return cand[np.argsort(np.round(d[cand], 3), kind="stable")][:max_n]

    def nearby_edges(self, center: np.ndarray, radius: float, max_n: int) -> np.ndarray:
        """Road-edge piece indices (<= max_n,) within ``radius`` of ``center``, nearest first."""
        if len(self.edge_points) == 0:
            return np.zeros(0, np.int64)
        d = np.sqrt(((self.edge_points - center) ** 2).sum(-1)).min(-1)
        cand = np.flatnonzero(d <= radius)
        # millimetre-rounded distances, ties by index: an order that survives rigid motions
        return cand[np.argsort(np.round(d[cand], 3), kind="stable")][:max_n]
