"""Sample windows: shapes, roles (KNN, overrides, radius), masks, frames, supervision."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maple.data.config import SampleConfig, rate_to_stride
from maple.data.samples import make_sample, select_agents, valid_windows
from maple.errors import MapleInputError
from maple.scene.types import Role, Scene
from tests.helpers import tiny_scene

CFG = SampleConfig(render_raster=False)


def rotate_scene(scene: Scene, angle: float, offset=(0.0, 0.0)) -> Scene:
    """The same scene with the whole world rotated by ``angle`` about 0 and shifted."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s], [s, c]])
    off = np.asarray(offset, float)

    def tf(p):
        return p @ R.T + off if len(p) else p

    sc = copy.deepcopy(scene)
    for lane in sc.map.lanes:
        lane.centerline = tf(lane.centerline)
        lane.left_boundary = tf(lane.left_boundary)
        lane.right_boundary = tf(lane.right_boundary)
    sc.map.road_edges = [tf(p) for p in sc.map.road_edges]
    sc.map.drivable_areas = [tf(p) for p in sc.map.drivable_areas]
    sc.map.crosswalks = [tf(p) for p in sc.map.crosswalks]
    for sl in sc.map.stop_lines:
        sl.points = tf(sl.points)
    for tl in sc.map.traffic_lights:
        tl.position, tl.stop_point = tf(tl.position), tf(tl.stop_point)
    for ss in sc.map.stop_signs:
        ss.position = tf(ss.position)
    st_ = sc.agents.states
    st_[..., :2] = tf(st_[..., :2].reshape(-1, 2)).reshape(st_.shape[:-1] + (2,))
    st_[..., 2] = np.angle(np.exp(1j * (st_[..., 2] + angle)))
    sc.route = tf(sc.route)
    return sc


def test_config_derived_values():
    cfg = SampleConfig()
    assert cfg.stride == 5 and cfg.waypoint_stride() == 5
    assert cfg.strides == (20, 10, 7, 5, 2, 1)  # 1.5 Hz rounds to 7 steps
    assert rate_to_stride(1.5) == 7
    assert cfg.num_agents == 41 and cfg.rollout_frames == 9 and cfg.ms_none == 64
    assert cfg.span() == (15, 70)
    assert SampleConfig(waypoint_rate_hz=None).waypoint_stride(2) == 2
    with pytest.raises(ValueError):
        SampleConfig(horizon=0)


def test_valid_windows_bounds():
    sc = tiny_scene()
    w = valid_windows(sc, CFG)
    assert w == list(range(15, 31))
    sc.agents.valid[0, 50] = False  # the ego blinks out: every window spanning step 50 is gone
    w = valid_windows(sc, CFG)
    assert all(not (t - 15 <= 50 <= t + 70) for t in w)
    assert valid_windows(tiny_scene(num_steps=40), CFG) == []


def test_shapes_masks_and_roles():
    s = make_sample(tiny_scene(), 20, CFG).validate()
    A, H, R, W = 41, 4, 9, 6
    assert s.history.shape == (A, H, 5) and s.rollout.shape == (A, R, 5)
    assert s.future.shape == (A, R, W, 5) and s.future_valid.shape == (A, R, W)
    assert s.agent_ids[:4] == ["ego", "a1", "a2", "a3"] and s.agent_ids[4:] == [""] * 37
    assert s.agent_mask.sum() == 4 and not s.rollout_valid[4:].any()
    assert s.history_steps.tolist() == [5, 10, 15, 20]
    assert s.rollout_steps.tolist() == list(range(20, 65, 5))
    assert s.raster is None and s.commands.shape == (R,)
    assert s.ref_route.shape == (9, 64, 2) and s.ref_route_mask.tolist() == [True] * 4 + [False] * 5


def test_ego_frame_and_pose():
    sc = rotate_scene(tiny_scene(), 0.7, (30.0, -12.0))
    t = 20
    s = make_sample(sc, t, CFG).validate()
    np.testing.assert_allclose(s.rollout[0, 0, :3], 0.0, atol=1e-5)  # ego at origin, heading +x
    np.testing.assert_allclose(s.origin, sc.agents.states[0, t, :2])
    assert s.yaw == pytest.approx(sc.agents.states[0, t, 2])
    # mapping back: world = origin + R(yaw) p
    c, si = np.cos(s.yaw), np.sin(s.yaw)
    back = s.origin + s.rollout[1, 3, :2].astype(float) @ np.array([[c, si], [-si, c]])
    np.testing.assert_allclose(back, sc.agents.states[1, t + 15, :2], atol=1e-4)
    # the whole window is invariant to a rigid motion of the world
    s0 = make_sample(tiny_scene(), t, CFG)
    for name in ("history", "rollout", "future", "dyn", "map_points", "route", "ref_route",
                 "edge_points"):
        np.testing.assert_allclose(getattr(s, name), getattr(s0, name), atol=2e-4, err_msg=name)
    for name in ("ms", "ts", "map_lane_id", "agent_index"):
        np.testing.assert_array_equal(getattr(s, name), getattr(s0, name), err_msg=name)


def test_supervision_equals_scene_future():
    sc = tiny_scene()
    sc.agents.states[2, :, 1] += np.sin(np.arange(sc.num_steps) * 0.1)  # non-trivial motion
    t = 25
    s = make_sample(sc, t, CFG)
    ego0 = sc.agents.states[0, t, :2]
    for slot in range(4):
        a = s.agent_index[slot]
        for d in range(9):
            for k in range(6):
                step = t + 5 * d + 5 * (k + 1)
                assert s.future_valid[slot, d, k]
                np.testing.assert_allclose(s.future[slot, d, k, :2],
                                           sc.agents.states[a, step, :2] - ego0, atol=1e-4)
    np.testing.assert_allclose(s.future[:4, :-1, 0], s.rollout[:4, 1:], atol=1e-5)


def test_appear_and_vanish_are_masked_per_step():
    sc = tiny_scene(num_agents=4)
    t = 20
    sc.agents.valid[1, : t - 7] = False  # appears between history frames 10 and 15
    sc.agents.valid[2, t + 12:] = False  # vanishes inside the rollout
    sc.agents.valid[3, : t + 3] = False  # appears only after t: not in the sample
    s = make_sample(sc, t, CFG).validate()
    slot = {sid: i for i, sid in enumerate(s.agent_ids) if sid}
    assert "a3" not in slot
    h1 = s.history_valid[slot["a1"]]
    assert h1.tolist() == [False, False, True, True]
    assert not s.history[slot["a1"], :2].any()  # masked frames hold zeros, not states
    r2 = s.rollout_valid[slot["a2"]]
    assert r2.tolist() == [True, True, True] + [False] * 6  # steps 20, 25, 30 valid; 35+ not
    assert (s.ms[slot["a2"], 3:] == -100).all() and (s.ts[slot["a2"], 3:] == -100).all()
    f2 = s.future_valid[slot["a2"]]
    assert f2[0].tolist() == [True, True] + [False] * 4
    assert not f2[2:].any()
    assert not s.future[slot["a2"]][~f2].any()


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80)), min_size=0, max_size=24,
                unique=True))
def test_knn_picks_the_nearest_valid_agents(points):
    cfg = SampleConfig(render_raster=False, num_reactive=4, max_background=6, radius=50.0)
    sc = tiny_scene(num_agents=1 + len(points))
    t = 20
    for i, (x, y) in enumerate(points, start=1):
        sc.agents.states[i, :, 0] = x
        sc.agents.states[i, :, 1] = y
    ego = sc.agents.states[0, t, :2]
    invalid = set(range(1, len(points) + 1, 5))  # every fifth agent is not valid at t
    for i in invalid:
        sc.agents.valid[i, t] = False
    slots = select_agents(sc, t, cfg)
    assert slots[0] == 0
    dist = {i: float(np.hypot(*(sc.agents.states[i, t, :2] - ego)))
            for i in range(1, len(points) + 1) if i not in invalid}
    inside = sorted((d, i) for i, d in dist.items() if d <= 50.0)
    reactive = [int(a) for a in slots[1:5] if a >= 0]
    near = np.allclose  # distances are ranked at 0.1 mm resolution
    assert near(sorted(dist[a] for a in reactive), [d for d, _ in inside[:4]], atol=1e-3)
    background = [int(a) for a in slots[5:] if a >= 0]
    bd = [dist[a] for a in background]
    assert near(bd, sorted(bd), atol=1e-3)  # nearest first
    assert near(sorted(bd), [d for d, _ in inside[4:10]], atol=1e-3)
    assert not (set(reactive) & set(background)) and not (set(background) & invalid)


def test_role_overrides_and_radius():
    cfg = SampleConfig(render_raster=False, num_reactive=2, max_background=4, radius=30.0)
    sc = tiny_scene(num_agents=6)  # agents at x = 12 a at t = 0; a5 is 60 m ahead
    sc.agents.role[1] = int(Role.BACKGROUND)  # the nearest agent never becomes reactive
    sc.agents.role[5] = int(Role.REACTIVE)  # a far agent is forced in
    s = make_sample(sc, 20, cfg).validate()
    assert s.agent_ids[1:3] == ["a5", "a2"]
    assert s.agent_ids[3:] == ["a1", "", "", ""]  # a3 (36 m), a4 (48 m) are beyond 30 m
    sc.agents.role[5] = int(Role.AUTO)
    s = make_sample(sc, 20, cfg)
    assert "a5" not in s.agent_ids and "a4" not in s.agent_ids


def test_reference_routes():
    sc = tiny_scene()
    s = make_sample(sc, 20, CFG)
    np.testing.assert_allclose(s.route[:, 1], 0.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(s.route[:, 0]), 3.0, atol=1e-4)
    np.testing.assert_allclose(s.route[0], 0.0, atol=1e-5)
    ar = s.ref_route[1]  # a1: logged path at y = 3.5 from its position at t, then extended
    np.testing.assert_allclose(ar[:, 1], 3.5, atol=1e-5)
    np.testing.assert_allclose(ar[:, 0], 12.0 + 3.0 * np.arange(64), atol=1e-3)
    sc.agents.states[2, :, 3] = 0.0  # a parked car still gets a route along its heading
    sc.agents.states[2, :, 0] = 24.0
    s = make_sample(sc, 20, CFG)
    np.testing.assert_allclose(np.diff(s.ref_route[2, :, 0]), 3.0, atol=1e-4)


def test_track_query_noise_only_touches_perceived():
    cfg = SampleConfig(render_raster=False, noise_position=0.5, noise_yaw=0.1, noise_speed=0.5)
    sc = tiny_scene()
    clean = make_sample(sc, 20, cfg)
    np.testing.assert_array_equal(clean.perceived, clean.dyn[:, 0])
    noisy = make_sample(sc, 20, cfg, rng=np.random.default_rng(1))
    np.testing.assert_array_equal(noisy.dyn, clean.dyn)
    diff = np.abs(noisy.perceived - clean.perceived)[:4]
    assert (diff[:, :2] > 0).all() and not noisy.perceived[4:].any()
    np.testing.assert_allclose(np.hypot(noisy.perceived[:4, 2], noisy.perceived[:4, 3]), 1.0,
                               atol=1e-6)


def test_other_strides():
    sc = tiny_scene()
    s = make_sample(sc, 10, CFG, stride=1)
    assert s.stride == 1 and s.rollout_steps.tolist() == list(range(10, 19))
    assert s.history_steps.tolist() == [7, 8, 9, 10]
    assert s.waypoint_stride == 5  # 2 Hz waypoints regardless of the rollout stride


@pytest.mark.parametrize("t", [-1, 0, 14, 31, 1000])
def test_bad_t_raises(t):
    with pytest.raises(MapleInputError, match="does not fit"):
        make_sample(tiny_scene(), t, CFG)


def test_bad_inputs_raise():
    sc = tiny_scene()
    with pytest.raises(MapleInputError, match="integer"):
        make_sample(sc, 20.5, CFG)  # type: ignore[arg-type]
    sc.agents.valid[0, 40] = False
    with pytest.raises(MapleInputError, match="ego is not valid"):
        make_sample(sc, 20, CFG)
    with pytest.raises(MapleInputError, match="stride"):
        make_sample(tiny_scene(), 20, CFG, stride=0)


def _assert_same_index(a, b):
    import dataclasses

    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
            assert va.dtype == vb.dtype, f.name
        elif f.name == "tree":
            np.testing.assert_array_equal(va.data, vb.data)
        else:
            assert va == vb, f.name


def test_scene_cache_for_a_cut_scene_equals_a_fresh_build():
    """``SceneCache.for_scene`` of a cut and padded copy (other steps and light states, same
    map: the closed-loop policy's input) equals the entry built from scratch for it, and so
    do its samples; the base scene's later light states do not reach it."""
    from maple.data.samples import SceneCache
    from maple.eval.policies import input_scene, scene_until

    cfg = SampleConfig()
    scene = tiny_scene()
    tl = scene.map.traffic_lights[0]
    tl.states[50:] = 3 - tl.states[50:]  # the light changes at step 50
    base = SceneCache.build(scene, cfg)
    assert base.static is not None
    for t in (5, 30, 70):
        padded, tp, _ = input_scene(scene_until(scene, t), cfg)
        derived, fresh = base.for_scene(padded), SceneCache.build(padded, cfg)
        _assert_same_index(derived.index, fresh.index)
        assert derived.index.seg_points is base.index.seg_points  # shared, not copied
        assert derived.static is base.static
        np.testing.assert_array_equal(derived.static.bits, fresh.static.bits)
        np.testing.assert_array_equal(derived.route_cum, fresh.route_cum)
        held = padded.map.traffic_lights[0].states
        np.testing.assert_array_equal(derived.index.light_states[0], held)
        if t < 50:  # what the base scene would have said after step 50
            assert (held[tp:] == tl.states[t]).all() and tl.states[t] != tl.states[60]
        a = make_sample(padded, tp, cfg, cache=derived)
        b = make_sample(padded, tp, cfg, cache=fresh)
        for name in ("map_light", "ts", "ms", "raster", "map_points", "edge_points",
                     "det_boxes", "ref_route"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_scene_cache_rejects_a_map_with_other_lights():
    from maple.data.samples import SceneCache

    scene = tiny_scene()
    base = SceneCache.build(scene, CFG)
    assert base.static is None  # CFG renders no rasters
    m = type(scene.map)(**{**scene.map.__dict__, "traffic_lights": []})
    with pytest.raises(ValueError, match="traffic lights"):
        base.for_scene(scene.replace(map=m))
    with pytest.raises(ValueError, match="static raster"):
        make_sample(scene, 30, SampleConfig(), cache=base)


def _lane_distance(scene: Scene, pts: np.ndarray) -> np.ndarray:
    from maple.geometry.planar import project

    return np.array([min(project(p, ln.centerline)[2] for ln in scene.map.lanes)
                     for p in pts])


def test_the_input_route_is_built_from_the_route_lanes_not_the_driven_path():
    """Issue 11, fault 3: the ego's route polyline was the expert's driven path, which tells
    the model where to swerve around the accident. By default it is the route lanes'
    centrelines; "driven" keeps the old, privileged input."""
    from maple.data.route import input_route, lane_route
    from maple.scene.generator import generate_scene

    sc = generate_scene("Accident", 7)
    driven = np.asarray(sc.route)
    lanes = input_route(sc, CFG)
    np.testing.assert_array_equal(lanes, lane_route(sc.map, list(sc.route_lanes)))
    # every point of the lane route lies on a lane centreline (the join points of a lane
    # change included); the driven path leaves them where the expert swerved
    assert _lane_distance(sc, lanes).max() < 1e-6
    assert _lane_distance(sc, driven).max() > 1.0  # between two lanes, mid-swerve
    np.testing.assert_array_equal(input_route(sc, SampleConfig(route_source="driven")), driven)
    # the sample's route is the lane route seen from the ego
    t = 30
    s_l = make_sample(sc, t, CFG)
    s_d = make_sample(sc, t, SampleConfig(render_raster=False, route_source="driven"))
    assert np.abs(s_l.route - s_d.route).max() > 1.0
    c, s_ = np.cos(sc.agents.states[0, t, 2]), np.sin(sc.agents.states[0, t, 2])
    back = s_l.route @ np.array([[c, s_], [-s_, c]]) + sc.agents.states[0, t, :2]  # world
    assert _lane_distance(sc, back[:20]).max() < 1e-3
    with pytest.raises(ValueError, match="route_source"):
        SampleConfig(route_source="expert")


def test_lane_route_changes_lane_halfway_along_the_shared_stretch():
    from maple.data.route import lane_route
    from maple.scene.types import Lane, SceneMap

    x = np.linspace(0.0, 100.0, 101)
    a = Lane(id=1, centerline=np.stack([x, np.zeros_like(x)], 1))
    b = Lane(id=2, centerline=np.stack([x, np.full_like(x, 3.5)], 1))
    c = Lane(id=3, centerline=np.stack([x + 100.0, np.full_like(x, 3.5)], 1))
    m = SceneMap(lanes=[a, b, c])
    r = lane_route(m, [1, 2, 3, 99])  # an unknown lane id is skipped
    on_a, on_b = r[r[:, 1] == 0.0], r[r[:, 1] == 3.5]
    assert on_a[:, 0].max() == pytest.approx(50.0) and on_b[:, 0].min() == pytest.approx(50.0)
    assert r[-1, 0] == pytest.approx(200.0) and np.all(np.diff(r[:, 0]) >= 0)
    assert lane_route(m, []) is None and lane_route(m, [7]) is None
