"""MapIndex: pieces, boundaries and lookup points equal their one-piece-at-a-time definition."""

from __future__ import annotations

import math

import numpy as np

from maple.data.config import SampleConfig
from maple.data.mapindex import DENSE_SPACING, MapIndex
from maple.geometry.planar import arc_length, interp_polyline, split_polyline
from maple.scene.generator import generate_scene


def test_pieces_boundaries_and_dense_points_match_the_per_piece_definition():
    cfg = SampleConfig()
    scene = generate_scene("SignalizedJunctionLeftTurn", 3)
    ix = MapIndex.build(scene.map, cfg, scene.num_steps)
    P = cfg.segment_points
    n_bounds = 0
    for li, lane in enumerate(scene.map.lanes):
        c = lane.centerline
        total = float(arc_length(c)[-1])
        segs, starts = split_polyline(c, cfg.segment_length, P)
        first = ix.lane_seg_start[li]
        assert ix.lane_num_segs[li] == len(segs)
        ok = len(lane.left_boundary) >= 2 and len(lane.right_boundary) >= 2
        for k in range(len(segs)):
            frac = (starts[k] + (starts[k + 1] - starts[k]) * np.linspace(0, 1, P)) / total
            g = first + k
            np.testing.assert_array_equal(ix.seg_points[g], segs[k])
            if ok:
                lb, rb = lane.left_boundary, lane.right_boundary
                np.testing.assert_array_equal(
                    ix.seg_left[g], interp_polyline(lb, frac * arc_length(lb)[-1]))
                np.testing.assert_array_equal(
                    ix.seg_right[g], interp_polyline(rb, frac * arc_length(rb)[-1]))
                n_bounds += 1
            else:
                np.testing.assert_array_equal(ix.seg_left[g], segs[k])
        n = max(2, math.ceil(total / DENSE_SPACING) + 1)
        s = np.linspace(0.0, total, n)
        mine = ix.pt_lane == li
        np.testing.assert_array_equal(ix.pt_s[mine], s)
        d = interp_polyline(c, np.minimum(s + 0.5, total + 0.5)) - interp_polyline(c, s - 0.5)
        np.testing.assert_array_equal(ix.pt_heading[mine], np.arctan2(d[:, 1], d[:, 0]))
        np.testing.assert_array_equal(ix.tree.data[mine], interp_polyline(c, s))
    assert n_bounds > 10
