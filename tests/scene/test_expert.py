"""The rule-based expert on small hand-built situations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from maple.scene import roads
from maple.scene.behavior import BEHAVIOR_TABLE, PARAM_NAMES
from maple.scene.expert import (
    agent_poses,
    expert_step,
    init_state,
    localize,
    make_params,
    plan_trajectory,
)
from maple.scene.types import AgentType, Behavior, LightState, SceneMap, TrafficLight
from maple.scene.world import build_world

CAR = int(AgentType.CAR)
RC = int(Behavior.RULE_COMPLIANT)


def _run(world, st, P, steps, start=0):
    poses = [agent_poses(world, st, P)]
    for k in range(start, start + steps):
        st = expert_step(world, st, P, k)
        poses.append(agent_poses(world, st, P))
    return st, np.stack(poses, axis=1)  # (A, T, 5)


def _params(n, behavior=RC, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return make_params(rng, [CAR] * n, [behavior] * n, [4.6] * n, [1.9] * n, **kw)


def _gaps(poses, length=4.6):
    """Bumper gaps between consecutive agents on one straight lane (A-1, T)."""
    x = poses[:, :, 0]
    return x[:-1] - x[1:] - length


def test_behavior_table_covers_every_parameter():
    for cat, table in BEHAVIOR_TABLE.items():
        assert set(table) == set(PARAM_NAMES), cat
        assert all(lo <= hi for lo, hi in table.values())
    agg, cau = BEHAVIOR_TABLE[Behavior.AGGRESSIVE], BEHAVIOR_TABLE[Behavior.CAUTIOUS]
    assert agg["time_headway"][1] < cau["time_headway"][0]
    assert agg["speed_factor"][0] > cau["speed_factor"][1]


def test_idm_follows_leader_without_collision():
    lay = roads.straight_road(1, 0, length=600.0)
    w = build_world(lay.map)
    r = w.routes_from(lay.handles["fwd0"][0])[0]
    # three followers behind a leader that brakes hard to a stop
    st = init_state([r] * 4, [120.0, 95.0, 75.0, 55.0], [12.0, 13.0, 13.0, 13.0])
    P = _params(4, can_change_lanes=False, can_overtake=False)
    st, poses = _run(w, st, P, 30)
    st.a_force[0] = -7.0
    st, more = _run(w, st, P, 120, start=30)
    gaps = _gaps(np.concatenate([poses, more], axis=1))
    assert gaps.min() > 0.5
    assert st.v[0] == pytest.approx(0.0, abs=1e-6) and np.all(st.v < 0.5)


def _signal_world(state: LightState, num_steps=300):
    lay = roads.junction("ENWS", 1, 1, "lights")
    lights = [TrafficLight(id=i, position=g.position, stop_point=g.stop_point,
                           lane_ids=list(g.lane_ids),
                           states=np.full(num_steps, int(state), np.int8))
              for i, g in enumerate(lay.light_groups)]
    m = dataclasses.replace(lay.map, traffic_lights=lights)
    return lay, build_world(m, num_steps=num_steps)


def test_stops_before_stop_line_on_red():
    lay, w = _signal_world(LightState.RED)
    src = lay.handles["in_W0"][0]
    r = w.routes_through([src, lay.handles["turn_WE"][0]])[0]
    line = w.stop_s[r, 0]
    st = init_state([r], [line - 70.0], [12.0])
    P = _params(1)
    st, poses = _run(w, st, P, 200)
    front = st.s[0] + 2.3
    assert front < line and front > line - 4.0
    assert st.v[0] < 0.1
    assert np.all(np.diff(poses[0, :, 0]) >= -1e-9)  # never reverses


def test_goes_on_green():
    lay, w = _signal_world(LightState.GREEN)
    r = w.routes_through([lay.handles["in_W0"][0], lay.handles["turn_WE"][0]])[0]
    st = init_state([r], [w.stop_s[r, 0] - 40.0], [10.0])
    st, _ = _run(w, st, _params(1), 60)
    assert st.s[0] > w.stop_s[r, 0] + 10.0


def test_stop_sign_full_stop_then_go():
    lay = roads.junction("ENWS", 1, 1, "all_stop")
    w = build_world(lay.map)
    r = w.routes_through([lay.handles["in_W0"][0], lay.handles["turn_WE"][0]])[0]
    line = w.stop_s[r, 0]
    st = init_state([r], [line - 60.0], [11.0])
    st, poses = _run(w, st, _params(1), 200)
    s_front = poses[0, :, 0] + 2.3 - (-line)  # x grows along this route
    v = poses[0, :, 3]
    xline = lay.map.lane(lay.handles["in_W0"][0]).centerline[-1, 0]
    front = poses[0, :, 0] + 2.3
    near = (front > xline - 4.0) & (front < xline)
    assert near.any() and v[near].min() < 0.3  # came to a stop near the line
    assert front[-1] > xline + 10.0  # and went on
    del s_front


def test_lane_change_around_obstacle_is_smooth():
    lay = roads.straight_road(2, 0, length=400.0)
    w = build_world(lay.map)
    r0 = w.routes_from(lay.handles["fwd0"][0])[0]
    st = init_state([r0, r0], [20.0, 120.0], [11.0, 0.0])
    st.v_cap[1] = 0.0
    P = _params(2, passable=True)
    st, poses = _run(w, st, P, 140)
    y = poses[0, :, 1]
    x_obs = poses[1, 0, 0]
    beside = np.abs(poses[0, :, 0] - x_obs) < 5.0
    assert np.all(y[beside] - y[0] == pytest.approx(3.5, abs=0.05))  # in the left lane
    vy = np.diff(y) / 0.1
    assert np.abs(vy).max() < 2.5
    assert np.abs(np.diff(vy) / 0.1).max() < 4.0  # no lateral jumps
    assert poses[0, -1, 0] > 130.0  # passed the obstacle


def test_plan_trajectory_matches_rollout_and_localize():
    lay = roads.straight_road(1, 0)
    w = build_world(lay.map)
    r = w.routes_from(lay.handles["fwd0"][0])[0]
    st = init_state([r, r], [10.0, 40.0], [10.0, 8.0])
    P = _params(2)
    plan = plan_trajectory(w, st, P, agent=0, horizon_steps=20)
    assert plan.shape == (20, 2)
    _, poses = _run(w, st, P, 20)
    assert np.allclose(plan, poses[0, 1:, :2])
    assert st.s[0] == 10.0  # input state untouched
    loc = localize(w, poses[0, 5, :2], 0.0)
    assert loc is not None and loc[0] == r and abs(loc[2]) < 1e-6


def _free_flow(behavior: int, seed: int):
    lay = roads.straight_road(1, 0, length=600.0)
    w = build_world(lay.map)
    r = w.routes_from(lay.handles["fwd0"][0])[0]
    n = 6
    st = init_state([r] * n, 300.0 - 45.0 * np.arange(n), np.full(n, 10.0))
    P = _params(n, behavior=behavior, seed=seed, can_change_lanes=False)
    st, poses = _run(w, st, P, 150)
    gaps = _gaps(poses)[:, 100:]
    v = poses[1:, 100:, 3]
    return poses[:, 50:, 3].mean(), (gaps / np.maximum(v, 1.0)).mean()


def test_behavior_categories_differ():
    agg = [_free_flow(int(Behavior.AGGRESSIVE), s) for s in range(3)]
    cau = [_free_flow(int(Behavior.CAUTIOUS), s) for s in range(3)]
    assert np.mean([a[0] for a in agg]) > np.mean([c[0] for c in cau]) + 1.5
    assert np.mean([a[1] for a in agg]) < np.mean([c[1] for c in cau])


def test_empty_map_world_is_constructible():
    w = build_world(SceneMap(lanes=roads.straight_road(1, 0).map.lanes))
    assert w.num_routes == 1
