"""BEV rasters: pixel convention, boxes, polygons against a point-in-polygon reference, lights,
rotation, detection targets."""

from __future__ import annotations

import numpy as np
import pytest

from maple.data.config import SampleConfig
from maple.data.raster import CH, ego_to_pixel, fill_polygon, pixel_centers, pixel_to_ego
from maple.data.samples import make_sample
from maple.scene.types import LightState
from tests.data.test_samples import rotate_scene
from tests.helpers import tiny_scene

shapely = pytest.importorskip("shapely")

CFG = SampleConfig()
T = 20  # ego at x = 20 on lane 0


def _scene():
    sc = tiny_scene()
    sc.agents.length[:] = 4.3  # sizes off the pixel lattice: no ties in the box tests
    sc.agents.width[:] = 1.9
    sc.map.crosswalks = [np.array([[40.0, -1.75], [44.0, -1.75], [44.0, 5.25], [40.0, 5.25]])]
    return sc


def _pixel_world(pose):
    """World coordinates (H, W, 2) of the pixel centres of a frame at ``pose`` (x, y, yaw)."""
    p = pixel_centers(CFG)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    w = np.stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]], 1)
    return w.reshape(CFG.raster_size, CFG.raster_size, 2)


def test_pixel_convention():
    assert CFG.raster_origin_px == (96.0, 64.0)
    assert CFG.raster_extent == (-16.0, 48.0, -32.0, 32.0)
    np.testing.assert_allclose(ego_to_pixel(np.array([0.0, 0.0]), CFG), [96.0, 64.0])
    np.testing.assert_allclose(ego_to_pixel(np.array([10.0, 2.0]), CFG), [76.0, 60.0])  # up, left
    rc = np.array([[0.5, 0.5], [127.5, 3.25]])
    np.testing.assert_allclose(ego_to_pixel(pixel_to_ego(rc, CFG), CFG), rc)
    np.testing.assert_allclose(pixel_centers(CFG)[0], [47.75, 31.75])  # top-left pixel centre


def test_ego_box_pixels():
    s = make_sample(_scene(), T, CFG)
    p = pixel_centers(CFG).reshape(128, 128, 2)
    expect = (np.abs(p[..., 0]) <= 4.3 / 2) & (np.abs(p[..., 1]) <= 1.9 / 2)
    for h in range(4):
        np.testing.assert_array_equal(s.raster[h, CH["ego"]], expect)
    rows, cols = np.nonzero(expect)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (92, 99, 62, 65)


def test_agent_boxes_match_a_point_in_box_reference():
    sc = _scene()
    sc.agents.states[3, :, 2] = 0.4  # one agent rotated
    s = make_sample(sc, T, CFG)
    p = pixel_centers(CFG).reshape(128, 128, 2)
    for h, step in enumerate(s.history_steps):
        ego = sc.agents.states[0, step]
        expect = np.zeros((128, 128), bool)
        for a in range(1, 4):
            st = sc.agents.states[a, step]
            c, si = np.cos(ego[2]), np.sin(ego[2])
            d = st[:2] - ego[:2]
            cx, cy = c * d[0] + si * d[1], -si * d[0] + c * d[1]
            yaw = st[2] - ego[2]
            u = np.cos(yaw) * (p[..., 0] - cx) + np.sin(yaw) * (p[..., 1] - cy)
            v = -np.sin(yaw) * (p[..., 0] - cx) + np.cos(yaw) * (p[..., 1] - cy)
            expect |= (np.abs(u) <= 2.15) & (np.abs(v) <= 0.95)
        got = s.raster[h, CH["agents"]].astype(bool)
        assert (got != expect).sum() <= 2, h  # float32 vs float64 at exact box edges


@pytest.mark.parametrize("yaw", [0.0, 0.3, np.pi / 2, 2.5])
def test_polygons_match_point_in_polygon_and_rotate_with_the_ego(yaw):
    sc = _scene()
    sc.agents.states[0, :, 2] = yaw  # turning the ego (world unchanged) rotates the raster
    s = make_sample(sc, T, CFG)
    w = _pixel_world(sc.agents.states[0, T])
    for name, polys in (("drivable", sc.map.drivable_areas), ("crosswalk", sc.map.crosswalks)):
        poly = shapely.Polygon(polys[0])
        inside = shapely.contains_xy(poly, w[..., 0], w[..., 1])
        near_edge = shapely.distance(poly.exterior, shapely.points(w.reshape(-1, 2)))
        near_edge = near_edge.reshape(128, 128) <= 0.75 * CFG.raster_resolution
        got = s.raster[-1, CH[name]].astype(bool)
        assert inside.sum() > (50 if name == "drivable" else 0)
        assert not np.any((got != inside) & ~near_edge), name
    if yaw == np.pi / 2:  # the east-west road runs across the image: left-right band
        d = s.raster[-1, CH["drivable"]]
        assert d[:, 0].sum() < 20 and d.sum(1).max() == 128


def test_lanes_and_route_lines():
    s = make_sample(_scene(), T, CFG)
    cl = s.raster[-1, CH["centerline"]]
    for col in (64, 57):  # lane 0 at y = 0, lane 1 at y = 3.5 (7 px to the left)
        assert cl[:, col - 1:col + 1].any(1).all()
    assert cl.sum() <= 2 * 128 + 4  # one pixel wide
    b = s.raster[-1, CH["boundary"]]
    assert b[:, 66:70].any(1).all() and b[:, 53:56].any(1).all()  # y = -1.75, y = 5.25
    r = s.raster[-1, CH["route"]]
    assert r[:, 63:66].all(1).sum() >= 120 and not r[:, :60].any()  # 3 px wide along lane 0


def test_light_zone_colours_follow_the_light_state():
    sc = _scene()
    tl = sc.map.traffic_lights[0]
    tl.stop_point = np.array([50.0, 0.0])  # 30 m ahead of the ego at t
    tl.states[:] = int(LightState.GREEN)
    tl.states[T:] = int(LightState.RED)
    s = make_sample(sc, T, CFG)
    p = pixel_centers(CFG).reshape(128, 128, 2)
    red = s.raster[-1, CH["light_red"]].astype(bool)
    assert red.sum() > 100 and not s.raster[-1, CH["light_green"]].any()
    xs, ys = p[red][:, 0], p[red][:, 1]
    assert xs.min() >= 30 - CFG.light_zone_length - 0.75 and xs.max() <= 30.75
    assert np.abs(ys).max() <= 1.75 + 0.75
    assert s.raster[-2, CH["light_green"]].sum() > 100  # the frame before t: still green
    assert not s.raster[:, CH["light_yellow"]].any()


def test_detection_and_map_targets():
    s = make_sample(_scene(), T, CFG)
    for h in range(4):
        n = int(s.det_mask[h].sum())
        assert n == 3  # a1, a2, a3 at 12, 24, 36 m ahead of the ego at every frame
        np.testing.assert_allclose(s.det_boxes[h, :3, :2], [[12, 3.5], [24, 0], [36, 3.5]],
                                   atol=1e-5)
        np.testing.assert_allclose(s.det_boxes[h, :3, 3:], [[4.3, 1.9, 10.0]] * 3, atol=1e-5)
        assert s.det_slot[h, :3].tolist() == [1, 2, 3]
        assert not s.det_boxes[h, 3:].any()
    xs = s.map_points[..., 0]
    expect = s.map_mask & ((xs >= -16) & (xs < 48)).any(-1)
    np.testing.assert_array_equal(s.map_in_raster, expect)


def test_world_rotation_leaves_the_raster_unchanged():
    s0 = make_sample(_scene(), T, CFG)
    s1 = make_sample(rotate_scene(_scene(), 1.1, (7.3, -4.1)), T, CFG)
    for name in ("agents", "ego"):
        assert (s0.raster[:, CH[name]] != s1.raster[:, CH[name]]).sum() <= 4
    for name in ("drivable", "crosswalk"):
        agree = (s0.raster[:, CH[name]] == s1.raster[:, CH[name]]).mean()
        assert agree > 0.97, name
    np.testing.assert_allclose(s0.det_boxes, s1.det_boxes, atol=1e-4)


def test_fill_polygon_parity():
    sq = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    j0, i0, m = fill_polygon(sq, -1.0, -1.0, 1.0, 10, 10)
    full = np.zeros((10, 10), bool)
    full[j0:j0 + m.shape[0], i0:i0 + m.shape[1]] = m
    assert full.sum() == 16 and full[1:5, 1:5].all()
    _, _, m = fill_polygon(sq + 100, -1.0, -1.0, 1.0, 10, 10)
    assert m.size == 0
