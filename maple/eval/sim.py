"""The built-in symbolic closed-loop simulator (CARLA cannot run here): numpy only, deterministic.

:func:`run_route` drives one scene's ego along its route with a :class:`Policy` and returns a
:class:`SimResult`. Units: metres, seconds, radians, m/s, m/s^2; world frame as
:mod:`maple.scene.types` (x east, y north, yaw counter-clockwise from +x).

Loop, at ``DT = 0.1`` s (10 Hz), step ``k`` at time ``k * DT``. Steps ``0..start_step``
(:func:`start_step`: ``SimConfig.history_s``, 1.5 s) replay the log, so that every policy's
first plan sees a full history (a learned model's 4 input frames at 2 Hz), never a padded one;
the closed loop starts there:

1. Every ``round(10 / replan_hz)`` steps (default 5, i.e. 2 Hz) the policy gets an
   :class:`Observation` and returns ``(W, 2)`` waypoints in the ego frame (x forward, y left,
   origin at the ego's box centre) at times ``(1..W) * waypoint_dt`` ahead. The plan is stored in
   world coordinates, so between calls the controller keeps following it from the pose where it
   was made.
2. The controller (:func:`track_plan`): pure pursuit on the plan polyline for steering (look-ahead
   ``lookahead_min + lookahead_gain * speed`` from the rear axle) and a PI speed loop whose
   target is the plan's speed at the current time (plus a bounded along-path position
   correction, so that plans that stop are stopped on).
3. The ego moves with a kinematic bicycle model (:func:`bicycle_step`, reference point the box
   centre at mid-wheelbase) under steering, steering-rate and acceleration limits; no reversing.
4. Other agents: ``"log"`` replays them; ``"reactive"`` moves every vehicle and cyclist along its
   logged path (arc length) tracking its logged progress, but braking IDM-style for whatever is
   on its path ahead, the simulated ego included. Pedestrians and static objects replay.
   Traffic lights follow the scene's per-step states.
5. Infractions are checked every step (see :class:`SimEvent` and :class:`SimConfig`).

Scored route: it starts at the ego's position at ``start_step``. Generated scenes' route
polylines run 60 m past where the logged ego gets to in the scene's time (a look-ahead for
planners), so by default (``route_end="log"``) the route to complete ends at the projection of
the logged ego's position at ``route_end_step`` (default its last valid step; at least 5 m
along the route); ``route_end="full"`` scores the whole polyline. The time budget
(``route length / timeout_speed + timeout_margin``) counts from ``start_step``. A scene
with a goal region (a planning problem, e.g. CommonRoad: the ego has no logged future) is
completed when the ego is inside the region at a step of its time interval; its route to
score ends where the route polyline enters the region, and the navigation commands are
looked up along the route.

Modules: this one holds the loop, the scored route and the results (and re-exports the
names below); :mod:`~maple.eval.simconfig` the constants, :mod:`~maple.eval.observation`
what a policy sees and the :class:`Policy` protocol, :mod:`~maple.eval.control` the ego's
dynamics and controller, :mod:`~maple.eval.agents` the other agents,
:mod:`~maple.eval.expert_policy` the privileged expert, :mod:`~maple.eval.stops` the stop
lines and :mod:`~maple.geometry.planar` the numpy polyline helpers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from maple.eval.agents import AgentPaths, step_agents
from maple.eval.control import ControllerState, WorldPlan, bicycle_step, track_plan
from maple.eval.expert_policy import ExpertPolicy
from maple.eval.observation import ConstantVelocityPolicy, Observation, Policy
from maple.eval.simconfig import VEHICLES, AgentMode, SimConfig
from maple.eval.stops import StopPoint, stop_points
from maple.geometry.planar import (
    Segments,
    arc_length,
    box_corners,
    dedup,
    point_at,
    project,
)
from maple.scene.checks import boxes_overlap
from maple.scene.types import DT, AgentType, LightState, Scene

EventKind = Literal["collision_pedestrian", "collision_vehicle", "collision_static", "red_light",
                    "stop_sign", "timeout", "route_deviation", "blocked"]
Termination = Literal["completed", "route_deviation", "blocked", "timeout", "end_of_scene",
                      "max_steps"]


@dataclass(frozen=True)
class SimEvent:
    """One infraction: ``kind``, ``time`` (s) and ``step`` when detected, ``other`` the agent id
    (collisions), ``"light:<id>"`` / ``"sign:<id>"`` (red light / stop sign) or None."""

    kind: EventKind
    time: float
    step: int
    other: str | None = None


@dataclass
class SimResult:
    """One closed-loop route. Trajectory arrays are ``(T,)`` at 10 Hz, T = steps simulated + 1:
    ``t`` (s), ``x``, ``y`` (m, world), ``yaw`` (rad), ``speed`` (m/s), ``accel`` (m/s^2),
    ``steer`` (rad, front wheel); ``surround_speed`` (T,) mean speed (m/s) of the moving
    vehicles within ``surround_radius`` of the ego, NaN where there are none. ``agent_states``
    (A, T, 5) / ``agent_valid`` (A, T) every agent's simulated states (ego included).
    ``route_length``, ``progress``, ``driven`` in metres (the route and the progress from the
    ego's position at ``start_step``); ``off_route_share`` in [0, 1]; ``time_budget`` in s
    (counted from ``start_step``)."""

    scene_id: str
    scenario_type: str
    ability: str
    route_length: float
    progress: float
    termination: Termination
    events: list[SimEvent]
    off_route_share: float
    driven: float
    time_budget: float
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    steer: np.ndarray
    surround_speed: np.ndarray
    agent_states: np.ndarray = field(repr=False)
    agent_valid: np.ndarray = field(repr=False)

    commands: np.ndarray | None = field(default=None, repr=False)
    """(T,) int8 the navigation command the ego was given at each step (the simulator's,
    from its route progress; the same values as :attr:`Observation.command_history`)."""

    start_step: int = 0
    """The first simulated step: the arrays hold the logged states of steps ``0..start_step``
    (the history every policy sees at its first plan, :func:`start_step`) and the simulated
    ones after it; metrics read the arrays from here on."""

    @property
    def completed(self) -> bool:
        return self.termination == "completed"

    @property
    def route_completion(self) -> float:
        """Route completion in [0, 1] (1 when completed)."""
        if self.completed:
            return 1.0
        return float(np.clip(self.progress / max(self.route_length, 1e-9), 0.0, 1.0))

    def count(self, kind: EventKind) -> int:
        return sum(e.kind == kind for e in self.events)

    def validate(self) -> SimResult:
        T = len(self.t)
        for name in ("x", "y", "yaw", "speed", "accel", "steer", "surround_speed"):
            if getattr(self, name).shape != (T,):
                raise ValueError(f"SimResult.{name}: expected shape ({T},)")
        if self.agent_states.shape[1:] != (T, 5) or self.agent_valid.shape != \
                self.agent_states.shape[:2]:
            raise ValueError("SimResult.agent_states / agent_valid: expected (A, T, 5) / (A, T)")
        if not 0.0 <= self.off_route_share <= 1.0:
            raise ValueError("SimResult.off_route_share must be in [0, 1]")
        return self


_COLLISION_KIND = {int(AgentType.PEDESTRIAN): "collision_pedestrian",
                   int(AgentType.STATIC): "collision_static"}


class _Route:
    """The ego route polyline with monotone, windowed progress."""

    def __init__(self, scene: Scene, cfg: SimConfig, end_step: int | None = None):
        self.pts = dedup(np.asarray(scene.route, float))
        self.cum = arc_length(self.pts)
        self.lanes = Segments.of([scene.map.lane(i).centerline for i in scene.route_lanes])
        # the logged ego's progress per step (commands are looked up by route position)
        self.progress = 0.0
        self.update(scene.ego_states[0, :2], first=True)
        self.log_progress = np.array([self.update(p) for p in scene.ego_states[:, :2]])
        ok = np.flatnonzero(scene.agents.valid[scene.ego_index])
        self.log_valid = ok if len(ok) else np.array([0])
        full = float(self.cum[-1])
        self.length = full
        self.goal = scene.goal
        self.point_commands: np.ndarray | None = None
        if self.goal is not None:  # a planning problem: the route ends where the goal begins
            s_at = np.arange(0.0, full, 0.5)  # the first route point (every 0.5 m) inside
            pts = point_at(self.cum, self.pts, s_at)
            inside = [s for s, p in zip(s_at, pts, strict=True) if self.goal.contains(p)]
            self.length = float(inside[0]) if inside and inside[0] > 1.0 else full
            from maple.data.route import route_point_commands

            self.point_commands = route_point_commands(scene.map, self.pts, scene.route_lanes)
        elif cfg.route_end == "log":
            ok = self.log_valid if end_step is None else self.log_valid[self.log_valid <= end_step]
            last = ok[-1] if len(ok) else self.log_valid[-1]
            self.length = float(min(max(self.log_progress[last], 5.0), full))
        self.progress = 0.0
        self.update(scene.ego_states[0, :2], first=True)

    def update(self, pos: np.ndarray, first: bool = False) -> float:
        if first:
            lo, hi = 0, int(np.searchsorted(self.cum, 30.0)) + 2
        else:
            lo = max(int(np.searchsorted(self.cum, self.progress - 10.0)) - 1, 0)
            hi = int(np.searchsorted(self.cum, self.progress + 30.0)) + 2
        hi = min(max(hi, lo + 2), len(self.pts))
        lo = min(lo, hi - 2)
        self.progress = max(self.progress, project(pos, self.pts, self.cum, lo, hi)[0])
        return self.progress

    def distances(self, pos: np.ndarray) -> tuple[float, float]:
        """(distance to the route polyline, to the route polyline or its nearest lane)."""
        d = project(pos, self.pts, self.cum)[2]
        d_lane = min(d, float(self.lanes.dist(pos[None])[0]))
        return d, d_lane


def _ego_front(state: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    h = np.array([np.cos(state[2]), np.sin(state[2])])
    return state[:2] + h * length / 2, h


def start_step(scene: Scene, cfg: SimConfig | None = None) -> int:
    """The step the closed loop starts at: ``cfg.history_s`` into the scene, so that a policy's
    first plan sees that much logged history (a learned model's input window is full at its
    first replan, never padded), fewer where the logged ego is not valid that long, and 0 for
    a planning problem (a goal region, no logged ego future) or a scene too short to drive."""
    cfg = cfg or SimConfig()
    if scene.goal is not None or scene.num_steps < 2:
        return 0
    want = min(int(round(cfg.history_s / DT)), scene.num_steps - 2)
    ok = scene.agents.valid[scene.ego_index, :want + 1]
    return want if ok.all() else max(int(np.argmin(ok)) - 1, 0)


def run_route(scene: Scene, policy: Policy, *, agents: AgentMode = "reactive",
              replan_hz: float = 2.0, max_steps: int | None = None,
              on_step: Callable[[int, dict], None] | None = None,
              config: SimConfig | None = None, route_end_step: int | None = None) -> SimResult:
    """Drive ``scene``'s ego along its route with ``policy`` in closed loop (see module doc).

    Steps ``0..start_step`` (:func:`start_step`, ``cfg.history_s`` = 1.5 s by default) replay
    the log: every policy's first plan sees that much history. ``max_steps`` caps the number of
    0.1 s steps driven after it (default: to the scene's end). ``route_end_step``: the scored
    route ends at the logged ego's position at this step (default its last valid step; a
    scene that lasts longer than its route leaves a slower ego time to finish).
    ``on_step(step, state)`` is called at every step (step 0 included, the history steps
    with no plan) with a dict: ``time`` (s), ``ids``, ``types`` (A,), ``positions`` (A, 2),
    ``yaws`` (A,), ``sizes`` (A, 2) [length, width], ``valid`` (A,), ``ego_index``, ``plan``
    (W + 1, 2) the plan being followed in world coordinates (its first point where it was
    made), ``progress`` (m, from the route's start), ``events`` so far.
    """
    cfg = config or SimConfig()
    if agents not in ("reactive", "log"):
        raise ValueError(f"agents must be 'reactive' or 'log', got {agents!r}")
    ag, S, ego = scene.agents, scene.num_steps, scene.ego_index
    A = ag.num_agents
    k0 = start_step(scene, cfg)
    n_steps = S - 1 if max_steps is None else min(k0 + int(max_steps), S - 1)
    replan_every = max(int(round(1.0 / (replan_hz * DT))), 1)
    paths = AgentPaths.build(scene, agents)
    route = _Route(scene, cfg, route_end_step)
    stops = stop_points(scene)
    lights = scene.map.traffic_lights

    hist = np.zeros((A, n_steps + 1, 5))
    hval = np.zeros((A, n_steps + 1), bool)
    hist[:, :k0 + 1], hval[:, :k0 + 1] = ag.states[:, :k0 + 1], ag.valid[:, :k0 + 1]
    hval[ego, :k0 + 1] = True
    if k0 == 0:
        hist[ego, 0, 4] = 0.0
    cmd_hist = np.zeros(n_steps + 1, np.int8)
    s_ag = paths.s_log[:, k0].copy()
    v_ag = paths.v_log[:, k0].copy()
    steer = np.zeros(n_steps + 1)
    surround = np.full(n_steps + 1, np.nan)
    ctrl = ControllerState()
    policy.reset(scene)
    events: list[SimEvent] = []
    contact: set[int] = set()
    sign_stopped = [False] * len(stops)
    blocked_steps = 0
    driven = off = 0.0
    plan: WorldPlan | None = None
    termination: Termination = "max_steps" if n_steps < S - 1 else "end_of_scene"
    veh = np.isin(ag.types, VEHICLES)
    length_e = float(ag.length[ego])
    progress_log = np.zeros(k0 + 1)  # the route progress over the replayed history

    def command_at(progress: float) -> int:
        if route.point_commands is not None:  # no logged ego: the commands along the route
            k = min(int(np.searchsorted(route.cum, progress)), len(route.cum) - 1)
            return int(route.point_commands[k])
        ok = route.log_valid
        return int(scene.commands[ok[np.argmin(np.abs(route.log_progress[ok] - progress))]])

    def check(k: int) -> None:  # collisions at step k, surrounding speed
        cur, val = hist[:, k], hval[:, k]
        others = np.flatnonzero(val & (np.arange(A) != ego))
        d = np.hypot(*(cur[others, :2] - cur[ego, :2]).T)
        m = veh[others] & (d < cfg.surround_radius) & (cur[others, 3] > cfg.stop_speed)
        if m.any():
            surround[k] = float(cur[others[m], 3].mean())
        near = others[d < (np.hypot(ag.length[others], ag.width[others])
                           + np.hypot(length_e, ag.width[ego])) / 2]
        now: set[int] = set()
        if len(near):
            ce = box_corners(*cur[ego, :3], ag.length[ego], ag.width[ego])
            co = box_corners(cur[near, 0], cur[near, 1], cur[near, 2], ag.length[near],
                             ag.width[near])
            now = {int(j) for j in near[boxes_overlap(np.broadcast_to(ce, co.shape), co)]}
        for j in sorted(now - contact):
            kind = _COLLISION_KIND.get(int(ag.types[j]), "collision_vehicle")
            events.append(SimEvent(kind, k * DT, k, ag.ids[j]))
        contact.clear()
        contact.update(now)

    def emit(k: int, progress: float) -> None:
        if on_step is None:
            return
        cur = hist[:, k]
        on_step(k, {"time": k * DT, "ids": list(ag.ids), "types": ag.types.copy(),
                    "positions": cur[:, :2].copy(), "yaws": cur[:, 2].copy(),
                    "sizes": np.stack([ag.length, ag.width], -1), "valid": hval[:, k].copy(),
                    "ego_index": ego, "plan": None if plan is None else plan.points.copy(),
                    "progress": progress, "events": list(events)})

    for k in range(k0 + 1):  # the replayed history: commands and progress as the log drove
        progress_log[k] = route.update(hist[ego, k, :2]) if k else route.progress
        cmd_hist[k] = command_at(progress_log[k])
    s0 = route.progress  # the scored route starts where the ego is handed over
    budget = (route.length - s0) / cfg.timeout_speed + cfg.timeout_margin
    check(k0)
    for k in range(k0):
        emit(k, progress_log[k])
    k = k0
    for k in range(k0, n_steps):
        t = k * DT
        li = min(k, S - 1)
        if k % replan_every == (k0 % replan_every) or plan is None:
            obs = Observation(
                step=k, time=t, scene=scene, states=hist[:, k].copy(), valid=hval[:, k].copy(),
                history=hist[:, :k + 1].copy(), history_valid=hval[:, :k + 1].copy(),
                ego_index=ego, route=scene.route, command=int(cmd_hist[k]),
                light_states=np.array([tl.states[li] for tl in lights], np.int8),
                command_history=cmd_hist[:k + 1].copy(), waypoint_dt=cfg.waypoint_dt,
                num_waypoints=cfg.num_waypoints)
            wp = np.asarray(policy.plan(obs), float)
            plan = WorldPlan.from_ego(wp, hist[ego, k, :3], cfg.waypoint_dt, t)
        emit(k, route.progress)
        st, ac = track_plan(hist[ego, k], plan, t, ctrl, cfg)
        ego_next = bicycle_step(hist[ego, k], st, ac, cfg)
        nxt, nval = step_agents(paths, scene, k, hist[:, k], hval[:, k], s_ag, v_ag, cfg)
        nxt[ego], nval[ego] = ego_next, True
        hist[:, k + 1], hval[:, k + 1], steer[k + 1] = nxt, nval, st
        k1, t1 = k + 1, (k + 1) * DT
        # distance, route progress and off-route share
        step_len = float(np.hypot(*(ego_next[:2] - hist[ego, k, :2])))
        driven += step_len
        prog = route.update(ego_next[:2])
        d_route, d_lane = route.distances(ego_next[:2])
        if d_lane > cfg.off_route_dist:
            off += step_len
        cmd_hist[k1] = command_at(prog)
        check(k1)
        # lights and stop signs: crossings of the front over a lane's stop line
        f0, h0 = _ego_front(hist[ego, k], length_e)
        f1, h1 = _ego_front(ego_next, length_e)
        held = False
        light_state = [int(tl.states[min(k1, S - 1)]) for tl in lights]
        for n, sp in enumerate(stops):
            lon0, _, _ = sp.front_offset(f0, h0)
            lon1, lat1, aligned = sp.front_offset(f1, h1)
            inside = aligned and abs(lat1) < cfg.line_half_width
            crossed = inside and lon0 < 0.0 <= lon1
            if sp.light >= 0:
                state = light_state[sp.light]
                if crossed and state == int(LightState.RED):
                    events.append(SimEvent("red_light", t1, k1, f"light:{lights[sp.light].id}"))
                if inside and -cfg.held_dist <= lon1 <= 0.5 and state in (
                        int(LightState.RED), int(LightState.YELLOW)):
                    held = True
            else:
                if inside and -cfg.stop_sign_zone <= lon1 <= 0.5 and \
                        ego_next[3] < cfg.stop_speed:
                    sign_stopped[n] = True
                if crossed:
                    if not sign_stopped[n]:
                        sid = scene.map.stop_signs[sp.sign].id
                        events.append(SimEvent("stop_sign", t1, k1, f"sign:{sid}"))
                    sign_stopped[n] = False
        blocked_steps = blocked_steps + 1 if (ego_next[3] < cfg.stop_speed and not held) else 0
        # termination
        if route.goal is not None:
            done = route.goal.step_start <= k1 <= route.goal.step_end and \
                route.goal.contains(ego_next[:2])
        else:
            done = prog >= route.length - cfg.completion_margin
        if done:
            termination = "completed"
        elif d_route > cfg.deviation_dist:
            events.append(SimEvent("route_deviation", t1, k1))
            termination = "route_deviation"
        elif blocked_steps * DT >= cfg.blocked_s - 1e-9:
            events.append(SimEvent("blocked", t1, k1))
            termination = "blocked"
        elif t1 - k0 * DT >= budget - 1e-9:
            events.append(SimEvent("timeout", t1, k1))
            termination = "timeout"
        else:
            continue
        break
    T = k + 2 if n_steps > k0 else k0 + 1
    emit(T - 1, route.progress)
    e = hist[ego, :T]
    length = max(route.length - s0, 0.0)
    return SimResult(
        scene_id=scene.meta.scene_id, scenario_type=scene.meta.scenario_type,
        ability=scene.meta.ability.value, route_length=length,
        progress=float(np.clip(route.progress - s0, 0.0, length)), termination=termination,
        events=events,
        off_route_share=off / driven if driven > 0 else 0.0, driven=driven, time_budget=budget,
        t=np.arange(T) * DT, x=e[:, 0].copy(), y=e[:, 1].copy(), yaw=e[:, 2].copy(),
        speed=e[:, 3].copy(), accel=e[:, 4].copy(), steer=steer[:T].copy(),
        surround_speed=surround[:T].copy(), agent_states=hist[:, :T].copy(),
        agent_valid=hval[:, :T].copy(), commands=cmd_hist[:T].copy(), start_step=k0)



__all__ = ["DT", "VEHICLES", "AgentMode", "AgentPaths", "ConstantVelocityPolicy",
           "ControllerState", "EventKind", "ExpertPolicy", "Observation", "Policy", "SimConfig",
           "SimEvent", "SimResult", "StopPoint", "Termination", "WorldPlan", "bicycle_step",
           "run_route", "start_step", "step_agents", "stop_points", "track_plan"]
