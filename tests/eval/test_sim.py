"""Closed-loop simulator: dynamics + controller, infractions, reactive agents, expert policy."""

from __future__ import annotations

import numpy as np
import pytest

from maple.eval.sim import (
    ConstantVelocityPolicy,
    ControllerState,
    ExpertPolicy,
    Observation,
    Policy,
    SimConfig,
    WorldPlan,
    bicycle_step,
    run_route,
    track_plan,
)
from maple.scene.types import (
    AgentTracks,
    AgentType,
    Command,
    Lane,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopSign,
    TrafficLight,
)

DT = 0.1
FULL = SimConfig(route_end="full")  # hand-built logs of a standing ego: score it all


def lane(lane_id, pts, **kw):
    pts = np.asarray(pts, float)
    return Lane(id=lane_id, centerline=pts, **kw)


def make_scene(others=(), S=151, ego_speed=10.0, route=None, lights=(), signs=(),
               lanes=None) -> Scene:
    """Ego at the origin heading +x at ``ego_speed``; ``others``: (x, y, speed, type) moving
    along +x. Lane 0 runs x -60..40, lane 1 (its successor) 40..300."""
    lanes = lanes or [lane(0, [[-60.0, 0.0], [40.0, 0.0]], successors=[1]),
                      lane(1, [[40.0, 0.0], [300.0, 0.0]], predecessors=[0])]
    t = np.arange(S) * DT
    rows = [(0.0, 0.0, ego_speed, AgentType.CAR)] + list(others)
    A = len(rows)
    states = np.zeros((A, S, 5))
    for a, (x, y, v, _) in enumerate(rows):
        states[a, :, 0] = x + v * t
        states[a, :, 1] = y
        states[a, :, 3] = v
    types = [r[3] for r in rows]
    size = [(0.5, 0.5) if ty == AgentType.PEDESTRIAN else (4.5, 2.0) for ty in types]
    agents = AgentTracks.build(ids=["ego"] + [f"a{i}" for i in range(1, A)], types=types,
                               length=[s[0] for s in size], width=[s[1] for s in size],
                               states=states, valid=np.ones((A, S), bool))
    m = SceneMap(lanes=lanes, traffic_lights=list(lights), stop_signs=list(signs))
    route = np.array([[-5.0, 0.0], [300.0, 0.0]]) if route is None else route
    return Scene(meta=SceneMeta(scene_id="t", source="test"), map=m, agents=agents,
                 ego_index=0, route_lanes=[ln.id for ln in lanes], route=route,
                 commands=np.full(S, int(Command.LANEFOLLOW), np.int8)).validate()


def light(state, S=151):
    return TrafficLight(id=7, position=np.array([40.0, -3.0]), stop_point=np.array([40.0, 0.0]),
                        lane_ids=[0], states=np.full(S, int(state), np.int8))


class Stopped:
    """Plans to stand still."""

    def reset(self, scene):
        pass

    def plan(self, obs):
        return np.zeros((obs.num_waypoints, 2))


def follow(plan_pts, v0, steps, yaw0=0.0):
    cfg = SimConfig()
    state = np.array([0.0, 0.0, yaw0, v0, 0.0])
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan_pts, axis=0), axis=1))])
    plan = WorldPlan(plan_pts, cum / v0, cum, 0.0)
    ctrl, out = ControllerState(), [state]
    for k in range(steps):
        st, ac = track_plan(state, plan, k * DT, ctrl, cfg)
        state = bicycle_step(state, st, ac, cfg)
        out.append(state)
    return np.array(out)


def test_controller_follows_straight_and_curve():
    x = np.linspace(0, 200, 101)
    traj = follow(np.stack([x, np.full_like(x, 1.0)], -1), 10.0, 100)  # 1 m offset line
    assert np.abs(traj[30:, 1] - 1.0).max() < 0.1
    assert np.abs(traj[10:, 3] - 10.0).max() < 0.3
    R, th = 80.0, np.linspace(0, 1.2, 200)
    arc = np.stack([R * np.sin(th), R * (1 - np.cos(th))], -1)  # left curve, radius 80 m
    traj = follow(arc, 8.0, 100)
    r = np.hypot(traj[:, 0], traj[:, 1] - R)
    assert np.abs(r - R).max() < 0.3
    assert traj[-1, 3] == pytest.approx(8.0, abs=0.3)


def test_policies_satisfy_protocol():
    assert isinstance(ExpertPolicy(), Policy) and isinstance(ConstantVelocityPolicy(), Policy)


def test_collision_with_stopped_car_counted_once():
    sc = make_scene(others=[(40.0, 0.0, 0.0, AgentType.CAR)])
    r = run_route(sc, ConstantVelocityPolicy()).validate()
    kinds = [e.kind for e in r.events]
    assert kinds.count("collision_vehicle") == 1 and r.events[0].other == "a1"
    assert 3.0 < r.events[0].time < 3.8


def test_collision_kinds():
    sc = make_scene(others=[(30.0, 0.0, 0.0, AgentType.PEDESTRIAN),
                            (60.0, 0.0, 0.0, AgentType.STATIC)])
    r = run_route(sc, ConstantVelocityPolicy())
    assert [e.kind for e in r.events] == ["collision_pedestrian", "collision_static"]


@pytest.mark.parametrize("state,expected", [(LightState.RED, 1), (LightState.GREEN, 0)])
def test_red_light(state, expected):
    sc = make_scene(lights=[light(state)])
    r = run_route(sc, ConstantVelocityPolicy())
    reds = [e for e in r.events if e.kind == "red_light"]
    assert len(reds) == expected
    if expected:
        assert reds[0].other == "light:7" and 3.5 < reds[0].time < 4.0


def test_expert_stops_at_red_light():
    sc = make_scene(lights=[light(LightState.RED)])
    r = run_route(sc, ExpertPolicy(), config=SimConfig(blocked_s=5.0))
    assert not r.events  # held by the light: never blocked
    front = r.x + 2.25
    assert front.max() < 40.0 and front.max() > 36.0 and r.speed[-1] < 0.1


def test_stop_sign_violation_and_compliance():
    sign = StopSign(id=3, position=np.array([40.0, -3.0]), lane_ids=[0])
    sc = make_scene(signs=[sign])
    r = run_route(sc, ConstantVelocityPolicy())
    assert [(e.kind, e.other) for e in r.events] == [("stop_sign", "sign:3")]
    r = run_route(sc, ExpertPolicy())
    assert r.events == [] and r.x.max() > 50.0  # stopped, then went on
    assert r.speed[(r.x + 2.25 > 32.0) & (r.x + 2.25 < 40.0)].min() < 0.1


def test_route_deviation_ends_run():
    route = np.array([[-5.0, 0.0], [20.0, 0.0], [20.0, 300.0]])  # turns left at x = 20
    sc = make_scene(route=route)
    r = run_route(sc, ConstantVelocityPolicy(), config=SimConfig(route_end="full"))
    assert r.termination == "route_deviation" and r.events[-1].kind == "route_deviation"
    assert r.x[-1] - 20.0 > 29.0 and len(r.t) < 151


def test_blocked_ends_run():
    sc = make_scene(ego_speed=0.0)
    r = run_route(sc, Stopped(), config=SimConfig(blocked_s=3.0, route_end="full"))
    assert r.termination == "blocked" and r.events[-1].kind == "blocked"
    assert r.t[-1] == pytest.approx(1.5 + 3.0, abs=0.11)  # 3 s after the 1.5 s of history


def test_timeout():
    sc = make_scene(ego_speed=0.0)
    # the scored route runs from the ego (x = 0) to x = 300: budget 300 / 2 + margin = 5 s,
    # counted from the end of the 1.5 s of history
    cfg = SimConfig(route_end="full", timeout_margin=5.0 - 300.0 / 2)
    r = run_route(sc, Stopped(), config=cfg)
    assert r.termination == "timeout" and r.t[-1] == pytest.approx(1.5 + 5.0, abs=0.11)
    assert r.time_budget == pytest.approx(5.0) and r.route_length == pytest.approx(300.0)


def test_expert_completes_straight_route_behind_leader():
    sc = make_scene(others=[(25.0, 0.0, 8.0, AgentType.CAR), (10.0, 3.5, 10.0, AgentType.CAR)])
    r = run_route(sc, ExpertPolicy(), config=SimConfig(route_end="full"), max_steps=150)
    assert r.events == [] and r.off_route_share == 0.0
    gap = r.agent_states[1, :, 0] - r.x - 4.5
    assert gap.min() > 3.0
    sc = make_scene()
    r = run_route(sc, ExpertPolicy())
    assert r.termination == "completed" and r.events == [] and r.route_completion == 1.0
    assert r.progress >= r.route_length - 2.0


def test_reactive_agent_brakes_for_ego():
    sc = make_scene(ego_speed=0.0, others=[(-30.0, 0.0, 10.0, AgentType.CAR)])
    r_log = run_route(sc, Stopped(), agents="log", max_steps=80, config=FULL)
    assert [e.kind for e in r_log.events] == ["collision_vehicle"]
    r = run_route(sc, Stopped(), agents="reactive", max_steps=80, config=FULL)
    assert r.events == []
    gap = r.x - r.agent_states[1, :, 0] - 4.5
    assert gap.min() > 0.5 and r.agent_states[1, -1, 3] < 0.5


def test_observation_and_on_step():
    sc = make_scene(others=[(25.0, 3.5, 8.0, AgentType.CAR)])
    seen: list[Observation] = []
    steps = []

    class Spy(ConstantVelocityPolicy):
        def plan(self, obs):
            seen.append(obs)
            return super().plan(obs)

    r = run_route(sc, Spy(), max_steps=20, on_step=lambda k, s: steps.append((k, s)))
    # the first plan at 1.5 s (the logged history before it), then 2 Hz for 20 driven steps
    assert r.start_step == 15 and [o.step for o in seen] == [15, 20, 25, 30]
    first = seen[0]
    np.testing.assert_allclose(first.history, sc.agents.states[:, :16])  # the log's history
    assert first.history_valid.all()
    o = seen[-1]
    assert o.history.shape == (2, 31, 5) and o.light_states.shape == (0,)
    sub = o.to_scene().validate()
    assert sub.num_steps == 31 and np.allclose(sub.agents.states[0, -1], o.states[0])
    assert [k for k, _ in steps] == list(range(36))  # every step, the history's included
    assert steps[0][1]["plan"] is None and steps[15][1]["plan"] is not None
    assert steps[-1][1]["positions"].shape == (2, 2)
    assert len(r.t) == 36 and np.all(r.surround_speed[15:] == pytest.approx(8.0))


@pytest.mark.parametrize("name", ["HighwayCutIn", "ParkedObstacle", "SignalizedJunctionLeftTurn"])
def test_expert_on_generated_scenes(name):
    from maple.scene.generator import generate_scene

    # (HighwayCutIn seed 0 is not used: there a reactive agent changes into the ego's lane
    # beside it, and reactive agents do not look for the ego before a lane change)
    r = run_route(generate_scene(name, 1), ExpertPolicy()).validate()
    assert not [e for e in r.events if e.kind.startswith("collision")]
    assert r.route_completion > 0.8 and r.off_route_share < 0.05


def _goal_scene(x0: float, x1: float, step_start: int, step_end: int) -> Scene:
    from maple.scene.types import GoalRegion

    sc = make_scene(S=101)
    valid = sc.agents.valid.copy()
    valid[0, 1:] = False  # a planning problem: no logged future
    agents = AgentTracks.build(sc.agents.ids, sc.agents.types, sc.agents.length,
                               sc.agents.width, sc.agents.states, valid)
    goal = GoalRegion(polygons=[np.array([[x0, -2.0], [x1, -2.0], [x1, 2.0], [x0, 2.0]])],
                      step_start=step_start, step_end=step_end, lane_ids=[1])
    return sc.replace(agents=agents, goal=goal).validate()


def test_goal_region_completes_a_planning_problem_in_its_time_window():
    """A scene with a goal (CommonRoad): completed when the ego is inside the region at a step
    of its interval; the scored route ends where the route enters the region."""
    cv = ConstantVelocityPolicy()  # 10 m/s along +x: inside x in [50, 70] from 5.0 s to 7.0 s
    r = run_route(_goal_scene(50.0, 70.0, 0, 100), cv)
    # the ego starts at x = 0 (a goal scene has no history to replay): 50 m to the region
    assert r.start_step == 0
    assert r.termination == "completed" and r.route_length == pytest.approx(50.0, abs=2.0)
    assert r.t[-1] == pytest.approx(5.0, abs=0.25)
    late = run_route(_goal_scene(50.0, 70.0, 60, 100), cv)  # there at 6.0 s: completed then
    assert late.termination == "completed" and late.t[-1] == pytest.approx(6.0, abs=0.05)
    missed = run_route(_goal_scene(50.0, 70.0, 80, 100), cv)  # gone by 8.0 s
    assert missed.termination == "end_of_scene" and missed.progress < missed.route_length + 1e-9
    assert missed.progress == pytest.approx(missed.route_length)
