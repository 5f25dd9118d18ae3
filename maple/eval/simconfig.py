"""Constants of the closed-loop simulator (:mod:`maple.eval.sim`), defaults in this one place."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from maple.scene.types import AgentType

AgentMode = Literal["reactive", "log"]
VEHICLES = (int(AgentType.CAR), int(AgentType.TRUCK))
REPLAYED = (int(AgentType.PEDESTRIAN), int(AgentType.STATIC))
"""Agent types that replay their log in ``"reactive"`` mode too."""


@dataclass(frozen=True)
class SimConfig:
    """Simulator constants (defaults in this one place)."""

    wheelbase: float = 2.8  # m, ego kinematic bicycle
    max_steer: float = 0.6  # rad, front wheel angle limit
    max_steer_rate: float = 1.5  # rad/s
    max_accel: float = 4.0  # m/s^2
    max_decel: float = 8.0  # m/s^2 (braking limit, positive)
    lookahead_min: float = 3.0  # m, pure-pursuit look-ahead at standstill
    lookahead_gain: float = 0.5  # s, look-ahead growth with speed
    speed_kp: float = 2.0  # 1/s, speed loop proportional gain
    speed_ki: float = 0.2  # 1/s^2, speed loop integral gain
    position_gain: float = 0.5  # 1/s, along-path position error -> target speed correction
    history_s: float = 1.5  # s of logged states before the first plan (sim.start_step)
    waypoint_dt: float = 0.5  # s between the policy's waypoints
    num_waypoints: int = 6  # W
    route_end: Literal["log", "full"] = "log"  # scored route end (see the module doc)
    completion_margin: float = 2.0  # m, completed when progress >= route length - margin
    off_route_dist: float = 1.75  # m (half a lane) from the route and every route lane
    deviation_dist: float = 30.0  # m from the route polyline ends the run
    stop_speed: float = 0.1  # m/s, "stopped" (stop signs, blocked)
    stop_sign_zone: float = 8.0  # m before a stop-sign line where the ego must stop
    line_half_width: float = 2.0  # m, lateral extent of a lane's stop line
    blocked_s: float = 18.0  # s below stop_speed (not held by a red light) ends the run
    held_dist: float = 20.0  # m before a red / yellow light's line counting as "held"
    timeout_speed: float = 2.0  # m/s, time budget = route length / timeout_speed + margin
    timeout_margin: float = 20.0  # s
    surround_radius: float = 50.0  # m, efficiency reference vehicles
    # reactive agents: IDM interaction and log tracking
    agent_time_headway: float = 0.8  # s
    agent_min_gap: float = 1.5  # m
    agent_accel: float = 2.0  # m/s^2
    agent_decel: float = 3.0  # m/s^2, comfortable
    agent_catch_up: float = 3.0  # m/s above the log speed at most when behind the log
    agent_look: float = 50.0  # m of path ahead searched for leaders
