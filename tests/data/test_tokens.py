"""State tokens: DYN, MS (map segment, none = M) and TS (traffic status) on tiny scenes."""

from __future__ import annotations

import numpy as np

from maple.data.config import SampleConfig
from maple.data.mapindex import MapIndex
from maple.data.samples import make_sample
from maple.data.tokens import IGNORE_INDEX, dyn_tokens
from maple.scene.types import AgentType, LightState, TrafficStatus
from tests.helpers import tiny_scene

CFG = SampleConfig(render_raster=False)
T = 20  # ego at x = 20 on lane 0; a1 at x = 32 (lane 1), a2 at 44 (lane 0), a3 at 56 (lane 1)


def _scene(light=LightState.RED):
    sc = tiny_scene()
    tl = sc.map.traffic_lights[0]
    tl.stop_point = np.array([60.0, 0.0])
    tl.states[:] = int(light)
    sc.map.stop_signs[0].position = np.array([70.0, 7.0])  # lane 1, 38 m ahead of a1
    return sc


def test_dyn_tokens():
    st = np.array([[1.0, 2.0, np.pi / 2, 3.0, -1.0]])
    np.testing.assert_allclose(dyn_tokens(st), [[1.0, 2.0, 0.0, 1.0, 3.0, -1.0]], atol=1e-12)


def test_locate_many_points():
    sc = tiny_scene()
    idx = MapIndex.build(sc.map, CFG, sc.num_steps)
    xy = np.array([[0.0, 3.4], [77.0, 0.2], [10.0, 9.0], [10.0, 0.0]])
    yaw = np.array([0.0, 0.1, 0.0, np.pi])
    lane, s, seg = idx.locate(xy, yaw, np.array([True, True, True, True]))
    assert lane.tolist() == [1, 0, -1, -1]  # off-road and wrong-way points are on no lane
    np.testing.assert_allclose(s[:2], [50.0, 127.0], atol=0.51)
    assert idx.seg_lane[seg[0]] == 1 and idx.seg_lane[seg[1]] == 0
    lane, _, _ = idx.locate(xy, yaw, np.array([True, True, True, False]))
    assert lane[3] == 0  # the heading check can be switched off (pedestrians)


def test_ms_points_to_the_agents_lane_segment():
    s = make_sample(_scene(), T, CFG).validate()
    pts = s.map_points
    for slot, lane_id in ((0, 0), (1, 1), (2, 0), (3, 1)):
        for d in range(9):
            x = s.rollout[slot, d, 0]
            covers = s.map_mask & (s.map_lane_id == lane_id) & (pts[:, 0, 0] - 0.6 <= x) & (
                x <= pts[:, -1, 0] + 0.6)
            if covers.any():
                assert covers[s.ms[slot, d]], (slot, d)
            else:  # the segment under the agent is not among the tokens (near the ego at t)
                assert s.ms[slot, d] == CFG.ms_none and x > CFG.map_radius
    assert (s.ms[4:] == IGNORE_INDEX).all()
    assert s.map_lane_id[s.ms[0, 0]] == 0 and s.map_lane_id[s.ms[1, 0]] == 1


def test_ms_none_class_and_pedestrians():
    sc = _scene()
    sc.agents.types[3] = int(AgentType.PEDESTRIAN)
    sc.agents.states[3, :, :2] = [40.0, 20.0]  # off the road
    sc.agents.states[3, :, 3] = 0.0
    sc.agents.types[2] = int(AgentType.PEDESTRIAN)
    sc.agents.states[2, :, 2] = np.pi / 2  # walking across lane 0: on it, no heading check
    sc.agents.states[1, :, 2] = np.pi  # a car facing against lane 1: on no lane
    s = make_sample(sc, T, CFG).validate()
    slot = {sid: i for i, sid in enumerate(s.agent_ids)}
    assert (s.ms[slot["a3"]] == CFG.ms_none).all()
    assert (s.ts[slot["a3"]] == int(TrafficStatus.NONE)).all()
    assert s.map_lane_id[s.ms[slot["a2"], 0]] == 0
    assert (s.ts[slot["a2"]] == int(TrafficStatus.NONE)).all()  # lights regulate vehicles
    assert s.ms[slot["a1"], 0] == CFG.ms_none


def test_red_light_on_the_controlled_lane():
    s = make_sample(_scene(LightState.RED), T, CFG)
    red, none = int(TrafficStatus.RED), int(TrafficStatus.NONE)
    assert s.ts[0, 0] == red  # ego 40 m before the stop point on lane 0
    # a2 on lane 0 at x = 44 + 5 d: red until it passes the stop point (x = 60)
    assert s.ts[2].tolist() == [red] * 4 + [none] * 5
    tokens = np.flatnonzero(s.map_mask & (s.map_lane_id == 0))
    assert (s.map_light[tokens] == int(LightState.RED)).all()
    assert (s.map_light[s.map_mask & (s.map_lane_id == 1)] == 0).all()
    assert (s.ts[1, :3] == int(TrafficStatus.STOP_SIGN)).all()  # a1 on lane 1, sign ahead


def test_light_states_follow_the_rollout_steps():
    sc = _scene(LightState.GREEN)
    sc.map.traffic_lights[0].states[35:] = int(LightState.YELLOW)
    sc.map.traffic_lights[0].states[40:] = int(LightState.RED)
    s = make_sample(sc, T, CFG)
    g, y, r = (int(TrafficStatus.GREEN), int(TrafficStatus.YELLOW), int(TrafficStatus.RED))
    assert s.ts[0, :6].tolist() == [g, g, g, y, r, r]  # steps 20, 25, ..., 45
    m = s.ms[0, 0]
    assert s.map_light[m, :5].tolist() == [3, 3, 3, 2, 1]


def test_light_beyond_lookahead_does_not_apply():
    sc = _scene(LightState.RED)
    sc.map.traffic_lights[0].stop_point = np.array([140.0, 0.0])  # 120 m ahead of the ego
    s = make_sample(sc, T, CFG)
    assert s.ts[0, 0] == int(TrafficStatus.NONE)
