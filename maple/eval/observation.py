"""What a closed-loop policy sees (:class:`Observation`), the :class:`Policy` protocol and the
constant-velocity baseline."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from maple.scene.types import AgentTracks, Scene


@dataclass
class Observation:
    """What a policy sees at one planning step.

    ``states`` (A, 5) and ``valid`` (A,): current simulated world states ``[x, y, yaw, speed,
    accel]`` of every agent (agent order as ``scene.agents``, the ego at ``ego_index``).
    ``history`` (A, step + 1, 5) / ``history_valid`` (A, step + 1): every simulated state so far.
    ``light_states`` (L,) int8 :class:`LightState` per ``scene.map.traffic_lights`` entry now.
    ``command`` is the navigation command at the ego's current route position. ``scene`` is the
    static scene (map, sizes, route); its logged future is privileged: learned policies should
    build their input from :meth:`to_scene`.
    """

    step: int
    time: float
    scene: Scene
    states: np.ndarray
    valid: np.ndarray
    history: np.ndarray
    history_valid: np.ndarray
    ego_index: int
    route: np.ndarray
    command: int
    light_states: np.ndarray
    command_history: np.ndarray
    waypoint_dt: float = 0.5
    num_waypoints: int = 6

    @property
    def ego_pose(self) -> np.ndarray:
        """``[x, y, yaw]`` of the ego."""
        return self.states[self.ego_index, :3].copy()

    @property
    def ego_speed(self) -> float:
        return float(self.states[self.ego_index, 3])

    def to_scene(self) -> Scene:
        """The scene as simulated up to this step: agents' simulated history, light states and
        commands sliced to ``step + 1`` steps (ready for windowing / a learned model)."""
        n = self.step + 1
        ag = self.scene.agents
        agents = AgentTracks(ids=list(ag.ids), types=ag.types.copy(), length=ag.length.copy(),
                             width=ag.width.copy(), states=self.history.copy(),
                             valid=self.history_valid.copy(), behavior=ag.behavior.copy(),
                             role=ag.role.copy(), planner=ag.planner.copy())
        lights = [type(tl)(id=tl.id, position=tl.position, stop_point=tl.stop_point,
                           lane_ids=list(tl.lane_ids), states=tl.states[:n].copy())
                  for tl in self.scene.map.traffic_lights]
        m = type(self.scene.map)(**{**self.scene.map.__dict__, "traffic_lights": lights})
        return self.scene.replace(map=m, agents=agents, commands=self.command_history.copy())


@runtime_checkable
class Policy(Protocol):
    """A driving policy: ``reset`` once per route, then ``plan`` returns ``(W, 2)`` ego-frame
    waypoints at ``obs.waypoint_dt`` spacing (the first one ``waypoint_dt`` s ahead)."""

    def reset(self, scene: Scene) -> None: ...

    def plan(self, obs: Observation) -> np.ndarray: ...


class ConstantVelocityPolicy:
    """Keeps the current speed and heading."""

    def reset(self, scene: Scene) -> None:
        pass

    def plan(self, obs: Observation) -> np.ndarray:
        t = np.arange(1, obs.num_waypoints + 1) * obs.waypoint_dt
        return np.stack([max(obs.ego_speed, 0.0) * t, np.zeros_like(t)], -1)
