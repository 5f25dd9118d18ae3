"""maple.geometry.planar: the numpy helpers (projection, frames, boxes, lane controls, batched
interpolation, segment distances), against brute force and the torch kernels."""

from __future__ import annotations

import numpy as np
import pytest

from maple.geometry.planar import Segments, interp_rows, points_dist


def padded_rows(rng: np.random.Generator, n: int, p: int):
    """Rows of non-decreasing knots with repeated knots (zero-length pieces), padded by
    repeating their last knot and value, and their unpadded lengths."""
    steps = rng.exponential(1.0, (n, p)) * (rng.random((n, p)) > 0.3)
    xp = np.cumsum(steps, 1) - rng.random((n, 1)) * 3
    fp = rng.normal(0, 10, (n, p))
    lens = rng.integers(1, p + 1, n)
    for i in range(n):
        xp[i, lens[i]:], fp[i, lens[i]:] = xp[i, lens[i] - 1], fp[i, lens[i] - 1]
    return xp, fp, lens


@pytest.mark.parametrize("where", ["anywhere", "knots", "last", "inside"])
def test_interp_rows_is_np_interp_value_for_value(where):
    rng = np.random.default_rng(["anywhere", "knots", "last", "inside"].index(where))
    for _ in range(200):
        n, p = int(rng.integers(1, 20)), int(rng.integers(1, 40))
        xp, fp, lens = padded_rows(rng, n, p)
        if where == "anywhere":
            x = rng.uniform(xp.min() - 1, xp.max() + 1, n)
        elif where == "knots":
            x = xp[np.arange(n), rng.integers(0, p, n)]
        elif where == "last":
            x = xp[:, -1].copy()
        else:
            x = xp[:, 0] + rng.random(n) * (xp[:, -1] - xp[:, 0])
        got = interp_rows(x, xp, fp)
        ref = [np.interp(x[i], xp[i, :lens[i]], fp[i, :lens[i]]) for i in range(n)]
        np.testing.assert_array_equal(got, ref)
        # several values per knot: each column as on its own
        both = interp_rows(x, xp, np.stack([fp, -2 * fp], -1))
        np.testing.assert_array_equal(both, np.stack([ref, interp_rows(x, xp, -2 * fp)], -1))


def test_interp_rows_ends_and_a_single_knot():
    xp = np.array([[0.0, 1.0, 1.0, 3.0], [2.0, 2.0, 2.0, 2.0]])
    fp = np.array([[5.0, 7.0, 9.0, 1.0], [4.0, 4.0, 4.0, 4.0]])
    np.testing.assert_array_equal(interp_rows(np.array([-1.0, 1.0]), xp, fp), [5.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([1.0, 3.0]), xp, fp), [9.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([2.0, 2.0]), xp, fp), [5.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([9.0, 0.0]), xp, fp), [1.0, 4.0])


def test_segments_of_several_polylines_give_the_nearest_distance():
    rng = np.random.default_rng(3)
    lines = [np.cumsum(rng.normal(0, 3, (int(rng.integers(2, 12)), 2)), 0) for _ in range(5)]
    pts = rng.normal(0, 10, (40, 2))
    segs = Segments.of(lines)
    want = np.min([points_dist(pts, line) for line in lines], axis=0)
    np.testing.assert_array_equal(segs.dist(pts), want)
    # one query point at a time, as the simulator asks, equals the batched answer
    np.testing.assert_array_equal([segs.dist(p[None])[0] for p in pts], want)
    assert np.isinf(Segments.of([]).dist(pts[:2])).all()
    # a point on a segment is at distance 0, one 2 m beside a straight line at 2
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(points_dist(np.array([[3.0, 0.0], [4.0, 2.0]]), line), [0, 2])


def _dense(pts: np.ndarray, n: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    """Points every (length / n) along a polyline and their arc lengths (brute force)."""
    from maple.geometry.planar import arc_length

    cum = arc_length(pts)
    s = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1), s


def test_project_matches_a_dense_brute_force_search():
    from maple.geometry.planar import arc_length, project, project_many

    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(0, 3, (12, 2)), 0)
    dense, s_dense = _dense(pts)
    q = rng.normal(pts.mean(0), 8, (40, 2))
    cum = arc_length(pts)
    arc_m, dist_m, seg = project_many(q, pts, cum)
    for n, p in enumerate(q):
        arc, lat, dist = project(p, pts, cum)
        d = np.hypot(*(dense - p).T)
        k = int(np.argmin(d))
        assert dist == pytest.approx(d[k], abs=0.01)
        assert abs(lat) == pytest.approx(dist)
        # the point at the returned arc length is the nearest one
        at = np.array([np.interp(arc, cum, pts[:, 0]), np.interp(arc, cum, pts[:, 1])])
        assert np.hypot(*(at - p)) == pytest.approx(dist)
        assert arc_m[n] == pytest.approx(arc) and dist_m[n] == pytest.approx(dist)
        assert cum[seg[n]] <= arc_m[n] + 1e-9 <= cum[seg[n] + 1] + 2e-9
    # left is positive: a point to the left of a segment heading +x
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    assert project(np.array([3.0, 2.0]), line)[:2] == pytest.approx((3.0, 2.0))
    assert project(np.array([3.0, -2.0]), line)[:2] == pytest.approx((3.0, -2.0))
    assert project(np.array([-4.0, 3.0]), line) == pytest.approx((0.0, 5.0, 5.0))


def test_frames_round_trip_and_agree_with_the_torch_kernel():
    import torch

    from maple import geometry as g
    from maple.geometry.planar import from_frame, to_frame

    rng = np.random.default_rng(4)
    pose = np.column_stack([rng.normal(0, 50, (7, 2)), rng.uniform(-4, 4, 7)])
    xy = rng.normal(0, 30, (5, 7, 2))
    local = to_frame(xy, pose)
    np.testing.assert_allclose(from_frame(local, pose), xy, atol=1e-9)
    # x forward, y left: a point 2 m ahead and 1 m left of a pose heading +y
    assert to_frame(np.array([[-1.0, 2.0]]), np.array([0.0, 0.0, np.pi / 2])) == \
        pytest.approx(np.array([[2.0, 1.0]]))
    t = g.to_frame(torch.from_numpy(xy), torch.from_numpy(pose[:, :2]),
                   torch.from_numpy(pose[:, 2]))
    np.testing.assert_allclose(local, t.numpy(), atol=1e-9)


def test_box_corners_agree_with_the_torch_kernel():
    import torch

    from maple import geometry as g
    from maple.geometry.planar import box_corners

    rng = np.random.default_rng(5)
    x, y, yaw = rng.normal(0, 9, 6), rng.normal(0, 9, 6), rng.uniform(-4, 4, 6)
    length, width = rng.uniform(1, 6, 6), rng.uniform(0.5, 3, 6)
    c = box_corners(x, y, yaw, length, width)
    box = torch.from_numpy(np.column_stack([x, y, yaw, length, width]))
    ref = g.box_corners(box[:, :2], box[:, 2], box[:, 3], box[:, 4]).numpy()
    np.testing.assert_allclose(c, ref, atol=1e-9)


def test_lane_controls_list_every_light_and_sign_lane_in_map_order():
    from maple.geometry.planar import LaneControl, lane_controls
    from maple.scene.types import SceneMap, StopSign, TrafficLight
    from tests.helpers import straight_lane

    lanes = [straight_lane(i, 3.5 * i) for i in (5, 6, 7)]
    states = np.full(4, 3, np.int8)
    m = SceneMap(lanes=lanes,
                 traffic_lights=[TrafficLight(0, np.zeros(2), np.zeros(2), [7, 5], states),
                                 TrafficLight(1, np.zeros(2), np.zeros(2), [99, 6], states)],
                 stop_signs=[StopSign(0, np.zeros(2), [6])])
    assert lane_controls(m) == [LaneControl("light", 0, 2), LaneControl("light", 0, 0),
                                LaneControl("light", 1, 1), LaneControl("sign", 0, 1)]
    assert lane_controls(SceneMap(lanes=lanes)) == []


def test_resampling_keeps_the_ends_and_spacing():
    from maple.geometry.planar import arc_length, resample, resample_count

    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 4.0]])  # a repeated point
    q = resample(pts, 1.0)
    assert len(q) == 8 and q[0] == pytest.approx(pts[0]) and q[-1] == pytest.approx(pts[-1])
    np.testing.assert_allclose(np.diff(arc_length(q)), 1.0, atol=1e-9)
    r = resample_count(pts, 3)
    np.testing.assert_allclose(r, [[0.0, 0.0], [3.0, 0.5], [3.0, 4.0]], atol=1e-9)


def test_importing_the_numpy_module_does_not_import_torch():
    import subprocess
    import sys

    code = "import sys, maple.geometry.planar, maple.scene.paths; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
