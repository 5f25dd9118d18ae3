"""Tiny hand-built scenes for unit tests (no generator needed)."""

from __future__ import annotations

import numpy as np

from maple.scene.types import (
    Ability,
    AgentTracks,
    AgentType,
    Behavior,
    Command,
    Lane,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopLine,
    StopSign,
    TrafficLight,
)


def straight_lane(lane_id: int, y: float, x0: float = -50.0, x1: float = 150.0, width: float = 3.5,
                  n: int = 21, **kw) -> Lane:
    xs = np.linspace(x0, x1, n)
    c = np.stack([xs, np.full(n, y)], axis=1)
    return Lane(
        id=lane_id,
        centerline=c,
        left_boundary=c + [0.0, width / 2],
        right_boundary=c - [0.0, width / 2],
        **kw,
    )


def tiny_scene(num_steps: int = 101, num_agents: int = 4, speed: float = 10.0) -> Scene:
    """Two parallel eastbound lanes (y = 0 and y = 3.5), the ego on lane 0 at x = 0, other cars
    ahead and beside it, all at constant speed; one traffic light (green) and one stop sign."""
    lanes = [
        straight_lane(0, 0.0, left_neighbor=1),
        straight_lane(1, 3.5, right_neighbor=0),
    ]
    S, A = num_steps, num_agents
    t = np.arange(S) * 0.1
    states = np.zeros((A, S, 5))
    for a in range(A):
        lane_y = 0.0 if a % 2 == 0 else 3.5
        x0 = 12.0 * a
        states[a, :, 0] = x0 + speed * t
        states[a, :, 1] = lane_y
        states[a, :, 3] = speed
    valid = np.ones((A, S), bool)
    types = [AgentType.CAR] * A
    agents = AgentTracks.build(
        ids=["ego"] + [f"a{i}" for i in range(1, A)],
        types=types,
        length=np.full(A, 4.5),
        width=np.full(A, 2.0),
        states=states,
        valid=valid,
        behavior=[Behavior.RULE_COMPLIANT] * A,
    )
    light = TrafficLight(
        id=0, position=np.array([140.0, -3.0]), stop_point=np.array([140.0, 0.0]), lane_ids=[0],
        states=np.full(S, int(LightState.GREEN), np.int8),
    )
    m = SceneMap(
        lanes=lanes,
        road_edges=[np.array([[-50.0, -1.75], [150.0, -1.75]]),
                    np.array([[-50.0, 5.25], [150.0, 5.25]])],
        drivable_areas=[np.array([[-50.0, -1.75], [150.0, -1.75], [150.0, 5.25], [-50.0, 5.25]])],
        crosswalks=[np.array([[100.0, -1.75], [104.0, -1.75], [104.0, 5.25], [100.0, 5.25]])],
        stop_lines=[StopLine(id=0, points=np.array([[140.0, -1.75], [140.0, 1.75]]), lane_ids=[0])],
        traffic_lights=[light],
        stop_signs=[StopSign(id=0, position=np.array([145.0, 7.0]), lane_ids=[1])],
    )
    return Scene(
        meta=SceneMeta(scene_id="tiny", source="test", scenario_type="Unlabeled",
                       ability=Ability.NONE, description="two straight lanes"),
        map=m,
        agents=agents,
        ego_index=0,
        route_lanes=[0],
        route=lanes[0].centerline.copy(),
        commands=np.full(S, int(Command.LANEFOLLOW), np.int8),
    )
