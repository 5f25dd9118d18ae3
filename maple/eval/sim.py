"""The built-in symbolic closed-loop simulator (CARLA cannot run here): numpy only, deterministic.

:func:`run_route` drives one scene's ego along its route with a :class:`Policy` and returns a
:class:`SimResult`. Units: metres, seconds, radians, m/s, m/s^2; world frame as
:mod:`maple.scene.types` (x east, y north, yaw counter-clockwise from +x).

Loop, at ``DT = 0.1`` s (10 Hz), step ``k`` at time ``k * DT``:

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

Scored route: generated scenes' route polylines run 60 m past where the logged ego gets to
in the scene's time (a look-ahead for planners), so by default (``route_end="log"``) the route
to complete ends at the projection of the logged ego's last valid position (at least 5 m);
``route_end="full"`` scores the whole polyline.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from maple.scene.checks import box_corners, boxes_overlap
from maple.scene.paths import arc_length, resample
from maple.scene.types import DT, AgentTracks, AgentType, LightState, Scene

AgentMode = Literal["reactive", "log"]
EventKind = Literal["collision_pedestrian", "collision_vehicle", "collision_static", "red_light",
                    "stop_sign", "timeout", "route_deviation", "blocked"]
Termination = Literal["completed", "route_deviation", "blocked", "timeout", "end_of_scene",
                      "max_steps"]
VEHICLES = (int(AgentType.CAR), int(AgentType.TRUCK))
_REPLAYED = (int(AgentType.PEDESTRIAN), int(AgentType.STATIC))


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


# --------------------------------------------------------------------------------------------
# Polyline helpers (numpy, one point at a time).


def _project(p: np.ndarray, pts: np.ndarray, cum: np.ndarray, lo: int = 0, hi: int | None = None):
    """Nearest point of polyline ``pts`` (P, 2) (segments ``lo..hi-1``) to ``p`` (2,):
    ``(arc, lateral, distance)``; lateral positive to the left."""
    hi = len(pts) if hi is None else hi
    a, b = pts[lo:hi - 1], pts[lo + 1:hi]
    d = b - a
    l2 = np.maximum((d * d).sum(1), 1e-12)
    t = np.clip(((p - a) * d).sum(1) / l2, 0.0, 1.0)
    q = a + t[:, None] * d
    dist = np.hypot(*(p - q).T)
    i = int(np.argmin(dist))
    ln = np.sqrt(l2[i])
    lat = (d[i, 0] * (p[1] - a[i, 1]) - d[i, 1] * (p[0] - a[i, 0])) / ln
    return float(cum[lo + i] + t[i] * ln), float(np.sign(lat) * dist[i]), float(dist[i])


def _points_dist(points: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` of ``points`` (N, 2) to polyline ``pts`` (P, 2)."""
    a, d = pts[:-1], np.diff(pts, axis=0)
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * d).sum(-1) / l2, 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * d, axis=-1).min(1)


def _at(cum: np.ndarray, pts: np.ndarray, s) -> np.ndarray:
    s = np.asarray(s, float)
    return np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)


def _dedup(pts: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts = pts[keep]
    return pts if len(pts) >= 2 else np.concatenate([pts, pts[-1:] + [[1e-3, 0.0]]])


def to_ego_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World ``(N, 2)`` -> frame of ``pose`` ``[x, y, yaw]`` (x forward, y left)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    r = points - pose[:2]
    return np.stack([c * r[:, 0] + s * r[:, 1], -s * r[:, 0] + c * r[:, 1]], -1)


def from_ego_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Frame of ``pose`` ``[x, y, yaw]`` -> world ``(N, 2)``."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * points[:, 0] - s * points[:, 1],
                     pose[1] + s * points[:, 0] + c * points[:, 1]], -1)


@dataclass(frozen=True)
class StopPoint:
    """A lane's stop line (the lane's end, as :mod:`maple.scene.checks`): ``point`` (2,) and the
    unit driving direction ``tangent`` (2,); ``light`` / ``sign`` index the map's lists."""

    lane_id: int
    point: np.ndarray
    tangent: np.ndarray
    light: int = -1
    sign: int = -1

    def front_offset(self, front: np.ndarray, heading: np.ndarray) -> tuple[float, float, bool]:
        """``(longitudinal, lateral, aligned)`` of a front point; lon < 0 before the line."""
        r = front - self.point
        lon = float(r @ self.tangent)
        lat = float(r[1] * self.tangent[0] - r[0] * self.tangent[1])
        return lon, lat, bool(heading @ self.tangent > 0.5)


def stop_points(scene: Scene) -> list[StopPoint]:
    """Every light-controlled and stop-sign lane end of the map."""
    out = []
    m = scene.map
    for kind, items in (("light", m.traffic_lights), ("sign", m.stop_signs)):
        for i, item in enumerate(items):
            for lid in item.lane_ids:
                c = m.lane(lid).centerline
                t = c[-1] - c[-2]
                t = t / max(float(np.linalg.norm(t)), 1e-9)
                kw = {kind: i}
                out.append(StopPoint(lid, c[-1].copy(), t, **kw))
    return out


# --------------------------------------------------------------------------------------------
# Policy interface and observation.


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


# --------------------------------------------------------------------------------------------
# Ego dynamics and controller.


def bicycle_step(state: np.ndarray, steer: float, accel: float, cfg: SimConfig,
                 dt: float = DT) -> np.ndarray:
    """Kinematic bicycle (centre of the box at mid-wheelbase): ``state`` ``[x, y, yaw, speed,
    accel]`` -> next state; ``steer`` (rad, already limited) and ``accel`` (m/s^2, clipped here,
    speed kept >= 0)."""
    x, y, yaw, v = state[:4]
    a = float(np.clip(accel, -cfg.max_decel, cfg.max_accel))
    v1 = max(v + a * dt, 0.0)
    vm = 0.5 * (v + v1)
    beta = np.arctan(0.5 * np.tan(steer))
    yaw1 = yaw + vm / (0.5 * cfg.wheelbase) * np.sin(beta) * dt
    ym = yaw + 0.5 * (yaw1 - yaw) + beta
    out = np.array([x + vm * np.cos(ym) * dt, y + vm * np.sin(ym) * dt,
                    (yaw1 + np.pi) % (2 * np.pi) - np.pi, v1, (v1 - v) / dt])
    return out


@dataclass
class WorldPlan:
    """A plan in world coordinates: ``points`` (W + 1, 2) starting at the ego's position when it
    was made, ``times`` (W + 1,) seconds after ``t0``, ``cum`` arc length (W + 1,)."""

    points: np.ndarray
    times: np.ndarray
    cum: np.ndarray
    t0: float

    @staticmethod
    def from_ego(waypoints: np.ndarray, pose: np.ndarray, waypoint_dt: float, t0: float):
        wp = np.asarray(waypoints, float).reshape(-1, 2)
        pts = np.concatenate([pose[None, :2], from_ego_frame(wp, pose)], 0)
        times = np.arange(len(pts)) * waypoint_dt
        return WorldPlan(pts, times, arc_length(pts), t0)

    def speed_at(self, tau: float) -> float:
        """The plan's speed (m/s) ``tau`` s after it was made (segment means, interpolated)."""
        v = np.diff(self.cum) / np.diff(self.times)
        mid = 0.5 * (self.times[1:] + self.times[:-1])
        return float(np.interp(tau, mid, v))


@dataclass
class ControllerState:
    steer: float = 0.0
    integral: float = 0.0


def track_plan(state: np.ndarray, plan: WorldPlan, t: float, ctrl: ControllerState,
               cfg: SimConfig, dt: float = DT) -> tuple[float, float]:
    """Pure pursuit + PI speed control: ``(steer rad, accel m/s^2)``; updates ``ctrl``."""
    x, y, yaw, v = state[:4]
    h = np.array([np.cos(yaw), np.sin(yaw)])
    pos = np.array([x, y])
    tau = t - plan.t0
    total = float(plan.cum[-1])
    # speed: the plan's speed now, corrected by where the plan says we should be
    s_ego = _project(pos, plan.points, plan.cum)[0] if total > 1e-3 else 0.0
    s_ref = float(np.interp(tau, plan.times, plan.cum))
    v_plan = plan.speed_at(tau + 0.5 * dt)
    v_ref = max(v_plan + np.clip(cfg.position_gain * (s_ref - s_ego), -2.0, 2.0), 0.0)
    err = v_ref - v
    if v_ref < 0.05 and v < 0.5:
        accel, ctrl.integral = -v / dt, 0.0  # hold at standstill
    else:
        ctrl.integral = float(np.clip(ctrl.integral + err * dt, -5.0, 5.0))
        a_ff = (plan.speed_at(tau + dt) - plan.speed_at(tau)) / dt
        accel = cfg.speed_kp * err + cfg.speed_ki * ctrl.integral + a_ff
    # steering: pure pursuit from the rear axle on the plan (extended along its last segment)
    steer = ctrl.steer
    if total > 0.5:
        d_end = plan.points[-1] - plan.points[-2]
        n_end = np.linalg.norm(d_end)
        ext = d_end / n_end if n_end > 1e-6 else h
        pts = np.concatenate([plan.points, plan.points[-1:] + 50.0 * ext], 0)
        cum = arc_length(pts)
        rear = pos - 0.5 * cfg.wheelbase * h
        s_rear = _project(rear, pts, cum)[0]
        ld = cfg.lookahead_min + cfg.lookahead_gain * v
        target = _at(cum, pts, s_rear + ld)
        loc = to_ego_frame(target[None], np.array([*rear, yaw]))[0]
        dist = max(float(np.hypot(*loc)), 1e-3)
        alpha = np.arctan2(loc[1], loc[0])
        steer = float(np.arctan(2.0 * cfg.wheelbase * np.sin(alpha) / dist))
    steer = float(np.clip(steer, ctrl.steer - cfg.max_steer_rate * dt,
                          ctrl.steer + cfg.max_steer_rate * dt))
    ctrl.steer = float(np.clip(steer, -cfg.max_steer, cfg.max_steer))
    return ctrl.steer, float(accel)


# --------------------------------------------------------------------------------------------
# Other agents: replay, or log paths with IDM braking ("reactive").


def _project_many(points: np.ndarray, pts: np.ndarray, cum: np.ndarray):
    """Arc length and distance ``(N,)`` of ``points`` (N, 2) on polyline ``pts`` (P, 2)."""
    a, d = pts[:-1], np.diff(pts, axis=0)
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * d).sum(-1) / l2, 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
    i = dist.argmin(1)
    n = np.arange(len(points))
    return cum[i] + t[n, i] * np.sqrt(l2[i]), dist[n, i], i


@dataclass
class AgentPaths:
    """Logged paths of all agents, arc-length parametrised and padded: ``pts`` (A, P, 2) at
    about 1 m spacing, ``cum`` (A, P) arc length, ``heading`` (A, P); ``s_log``, ``v_log``,
    ``a_log`` (A, S) logged arc length / its rate / its acceleration per step (extrapolated
    past the last valid step at the final speed); ``first`` / ``last`` (A,) valid span;
    ``reactive`` (A,) which agents the IDM drives; ``yaw_cum`` / ``yaw`` per agent (lists) the
    logged yaw by arc length."""

    pts: np.ndarray
    cum: np.ndarray
    heading: np.ndarray
    s_log: np.ndarray
    v_log: np.ndarray
    a_log: np.ndarray
    first: np.ndarray
    last: np.ndarray
    reactive: np.ndarray
    yaw_cum: list
    yaw: list

    @staticmethod
    def build(scene: Scene, mode: AgentMode) -> AgentPaths:
        ag = scene.agents
        A, S = ag.num_agents, ag.num_steps
        paths, yc, yw = [], [], []
        s_log, first, last = np.zeros((A, S)), np.zeros(A, int), np.full(A, -1)
        for i in range(A):
            idx = np.flatnonzero(ag.valid[i])
            if len(idx) == 0:
                paths.append(np.zeros((2, 2)) + [[0, 0], [1e-3, 0]])
                yc.append(np.zeros(1))
                yw.append(np.zeros(1))
                continue
            first[i], last[i] = idx[0], idx[-1]
            raw = ag.states[i, idx, :2]
            c = arc_length(raw)
            s_log[i] = np.interp(np.arange(S), idx, c)
            yc.append(c)
            yw.append(np.unwrap(ag.states[i, idx, 2]))
            p = _dedup(raw)
            paths.append(resample(p, 1.0) if arc_length(p)[-1] > 1.0 else p)
        P = max(len(p) for p in paths)
        pts = np.stack([np.concatenate([p, np.repeat(p[-1:], P - len(p), 0)]) for p in paths])
        cum = np.stack([np.concatenate([arc_length(p), np.full(P - len(p), arc_length(p)[-1])])
                        for p in paths])
        d = np.diff(pts, axis=1)
        heading = np.arctan2(d[..., 1], d[..., 0])
        heading = np.concatenate([heading, heading[:, -1:]], 1)
        v_log = np.gradient(s_log, DT, axis=1) if S > 1 else np.zeros((A, S))
        for i in range(A):  # keep the final speed past the last valid step
            if 0 <= last[i] < S - 1:
                v_end = v_log[i, max(last[i] - 1, 0)]
                v_log[i, last[i] + 1:] = v_end
                s_log[i, last[i] + 1:] = s_log[i, last[i]] + v_end * DT * np.arange(
                    1, S - last[i])
        a_log = np.gradient(v_log, DT, axis=1) if S > 1 else np.zeros((A, S))
        reactive = np.zeros(A, bool)
        if mode == "reactive":
            reactive = ~np.isin(ag.types, _REPLAYED)
            reactive[scene.ego_index] = False
        return AgentPaths(pts, cum, heading, s_log, v_log, a_log, first, last, reactive, yc, yw)

    def pose(self, i: int, s: float) -> tuple[float, float, float]:
        cum = self.cum[i]
        x, y = np.interp(s, cum, self.pts[i, :, 0]), np.interp(s, cum, self.pts[i, :, 1])
        yaw = float(np.interp(s, self.yaw_cum[i], self.yaw[i]))
        return float(x), float(y), (yaw + np.pi) % (2 * np.pi) - np.pi


def _idm_interaction(v, v_lead, gap, cfg: SimConfig):
    """IDM interaction acceleration ``a (1 - (s*/gap)^2)`` (broadcasting)."""
    a, b = cfg.agent_accel, cfg.agent_decel
    s_star = cfg.agent_min_gap + np.maximum(
        0.0, v * cfg.agent_time_headway + v * (v - v_lead) / (2 * np.sqrt(a * b)))
    return a * (1.0 - (s_star / np.maximum(gap, 0.05)) ** 2)


def step_agents(paths: AgentPaths, scene: Scene, step: int, cur: np.ndarray, cur_valid: np.ndarray,
                s: np.ndarray, v: np.ndarray, cfg: SimConfig):
    """Advance every non-ego agent from ``step`` to ``step + 1``.

    ``cur`` (A, 5) / ``cur_valid`` (A,) are the current states (the ego's already at its current
    state); ``s``, ``v`` (A,) the reactive agents' arc length and speed (updated in place).
    Returns the next ``(states (A, 5), valid (A,))`` without the ego (left as in ``cur``).
    """
    ag = scene.agents
    S = ag.num_steps
    t1 = min(step + 1, S - 1)
    nxt, nval = cur.copy(), cur_valid.copy()
    log = ~paths.reactive
    log[scene.ego_index] = False
    nxt[log] = ag.states[log, t1]
    nval[log] = ag.valid[log, t1]
    r = np.flatnonzero(paths.reactive & cur_valid)
    if len(r):
        # leaders: agents whose box centre lies on the path ahead (window of agent_look metres)
        spacing = np.maximum(paths.cum[r, -1] / np.maximum(
            (paths.cum[r] < paths.cum[r, -1:]).sum(1), 1), 1e-3)
        k0 = np.floor(s[r] / spacing).astype(int)
        K = int(cfg.agent_look) + 1
        kk = np.minimum(k0[:, None] + np.arange(K)[None], paths.pts.shape[1] - 1)  # (R, K)
        win = paths.pts[r[:, None], kk]  # (R, K, 2)
        d = np.linalg.norm(win[:, None] - cur[None, :, None, :2], axis=-1)  # (R, A, K)
        kmin = d.argmin(-1)
        dmin = np.take_along_axis(d, kmin[..., None], -1)[..., 0]  # (R, A)
        arc = paths.cum[r[:, None], np.take_along_axis(kk, kmin, 1)]  # (R, A)
        head = paths.heading[r[:, None], np.take_along_axis(kk, kmin, 1)]
        on = (dmin < (ag.width[r, None] + ag.width[None]) / 2 + 0.3) & cur_valid[None]
        on &= arc > s[r, None] + 0.1
        on[np.arange(len(r)), r] = False
        gap = arc - s[r, None] - (ag.length[r, None] + ag.length[None]) / 2
        v_lead = np.maximum(cur[None, :, 3] * np.cos(cur[None, :, 2] - head), 0.0)
        a_int = np.where(on, _idm_interaction(v[r, None], v_lead, gap, cfg), np.inf).min(1)
        # log tracking: the logged speed, plus a bounded catch-up towards the logged position
        ls, lv, la = paths.s_log[r, step], paths.v_log[r, step], paths.a_log[r, step]
        v_ref = np.maximum(lv + np.clip(0.5 * (ls - s[r]), -10.0, cfg.agent_catch_up), 0.0)
        a_track = la + 1.5 * (v_ref - v[r])
        acc = np.clip(np.minimum(a_track, a_int), -cfg.max_decel, cfg.max_accel)
        v1 = np.maximum(v[r] + acc * DT, 0.0)
        s[r] = np.minimum(s[r] + 0.5 * (v[r] + v1) * DT, paths.cum[r, -1])
        for n, i in enumerate(r):
            x, y, yaw = paths.pose(i, s[i])
            nxt[i] = [x, y, yaw, v1[n], (v1[n] - v[i]) / DT]
        v[r] = v1
        done = (step + 1 > paths.last[r]) & (s[r] >= paths.cum[r, -1] - 0.3)
        nval[r] = ~done
    # reactive agents appearing at their first logged step start from the log
    born = np.flatnonzero(paths.reactive & ~cur_valid & (paths.first == step + 1))
    for i in born:
        s[i], v[i] = paths.s_log[i, step + 1], paths.v_log[i, step + 1]
        nxt[i], nval[i] = ag.states[i, step + 1], True
    return nxt, nval


# --------------------------------------------------------------------------------------------
# The privileged expert policy.


class ExpertPolicy:
    """Privileged rule-based planner: follows the route centerline at the lanes' speed limit
    (slowing for curves, ``lateral_accel``), IDM gap keeping to the nearest agent on the path
    ahead (and to crossing agents / pedestrians predicted onto it within 3 s), stopping before
    red lights (and yellow ones when a comfortable stop is possible) and at stop signs (a full
    stop, then go). Reads the whole :class:`Observation` (states of every agent, light states)."""

    def __init__(self, accel: float = 2.0, decel: float = 3.0, time_headway: float = 1.5,
                 min_gap: float = 3.0, line_gap: float = 1.0, lateral_accel: float = 2.0,
                 max_decel: float = 7.0):
        self.accel, self.decel, self.headway = accel, decel, time_headway
        self.min_gap, self.line_gap, self.lat_acc, self.max_decel = (min_gap, line_gap,
                                                                     lateral_accel, max_decel)

    def reset(self, scene: Scene) -> None:
        route = resample(_dedup(scene.route), 1.0)
        d_end = route[-1] - route[-2]
        ext = route[-1] + np.outer(np.arange(1, 51), d_end / max(np.linalg.norm(d_end), 1e-9))
        self.route = np.concatenate([route, ext])
        self.cum = arc_length(self.route)
        d = np.diff(self.route, axis=0)
        self.heading = np.concatenate([np.arctan2(d[:, 1], d[:, 0]), [0.0]])
        self.heading[-1] = self.heading[-2]
        lanes = [scene.map.lane(i) for i in scene.route_lanes] or list(scene.map.lanes)
        if lanes:
            dist = np.stack([_points_dist(self.route, ln.centerline) for ln in lanes])
            v_lim = np.array([ln.speed_limit for ln in lanes])[dist.argmin(0)]
        else:
            v_lim = np.full(len(self.route), 13.9)
        kappa = np.abs(np.gradient(np.unwrap(self.heading), self.cum))
        kappa = np.convolve(kappa, np.ones(7) / 7, mode="same")
        v = np.minimum(v_lim, np.sqrt(self.lat_acc / np.maximum(kappa, 1e-4)))
        for k in range(len(v) - 2, -1, -1):  # look ahead: brake comfortably for slower parts
            v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * 1.5 * (self.cum[k + 1] - self.cum[k])))
        self.v_allow = v
        self.stops = []
        for sp in stop_points(scene):
            arc, _, dist = _project(sp.point, self.route, self.cum)
            h = self.heading[min(np.searchsorted(self.cum, arc), len(self.cum) - 1)]
            if dist < 2.5 and np.cos(h) * sp.tangent[0] + np.sin(h) * sp.tangent[1] > 0.5:
                self.stops.append((arc, sp))
        self.length = float(scene.agents.length[scene.ego_index])
        self.width = float(scene.agents.width[scene.ego_index])
        self.s = None
        self.cleared: set[int] = set()
        self.go_on_yellow: set[int] = set()

    def _progress(self, pos: np.ndarray) -> float:
        if self.s is None:
            hi = len(self.cum)
            lo = 0
        else:
            lo = max(int(np.searchsorted(self.cum, self.s - 10.0)) - 1, 0)
            hi = min(int(np.searchsorted(self.cum, self.s + 30.0)) + 1, len(self.cum))
        s = _project(pos, self.route, self.cum, lo, max(hi, lo + 2))[0]
        self.s = s if self.s is None else max(self.s, s)
        return self.s

    def _obstacles(self, obs: Observation, s_e: float,
                   v: float) -> list[tuple[float, float, float]]:
        """``(arc of the obstacle's near end, its speed along the route, min gap)`` ahead."""
        out = []
        s_front = s_e + self.length / 2
        ag = obs.scene.agents
        others = np.flatnonzero(obs.valid & (np.arange(len(obs.valid)) != obs.ego_index))
        lo = max(int(np.searchsorted(self.cum, s_e - 5.0)) - 1, 0)
        hi = min(int(np.searchsorted(self.cum, s_e + 80.0 + 2 * v)) + 1, len(self.cum))
        pts, cum = self.route[lo:hi], self.cum[lo:hi]
        if len(others) and len(pts) >= 2:
            st = obs.states[others]
            ped = ag.types[others] == int(AgentType.PEDESTRIAN)
            margin = np.where(ped, 1.0, 0.4)
            half = (self.width + ag.width[others]) / 2 + margin
            vel = st[:, 3:4] * np.stack([np.cos(st[:, 2]), np.sin(st[:, 2])], -1)
            n_back = min(5, obs.history.shape[1] - 1)
            if n_back > 0:  # measured velocity (catches lateral motion: cut-ins)
                ok = obs.history_valid[others, -1 - n_back]
                past = obs.history[others, -1 - n_back, :2]
                vel[ok] = (st[ok, :2] - past[ok]) / (n_back * DT)
            for tau in (0.0, 0.5, 1.0, 2.0, 3.0):
                p = st[:, :2] + tau * vel
                arc, dist, seg = _project_many(p, pts, cum)
                dpsi = st[:, 2] - self.heading[lo + seg]
                ext = (np.abs(ag.length[others] * np.cos(dpsi))
                       + np.abs(ag.width[others] * np.sin(dpsi))) / 2
                on = (dist < half) & (arc > s_e) & (arc < cum[-1] - 0.5)
                if tau == 0.0:
                    for n in np.flatnonzero(on):
                        out.append((arc[n] - ext[n], max(st[n, 3] * np.cos(dpsi[n]), 0.0),
                                    self.min_gap))
                    leaders = on
                else:  # agents predicted onto the path: cut-ins, crossers, pedestrians
                    along = (np.cos(dpsi) > 0.87) & ~ped
                    reach = arc - ext - s_front < v * (tau + 1.0) + 8.0
                    for n in np.flatnonzero(on & ~leaders & reach):
                        v_obs = max(st[n, 3] * np.cos(dpsi[n]), 0.0) if along[n] else 0.0
                        # a cut-in keeps its speed: its position now, moving along the route
                        s_obs = arc[n] - ext[n] - (v_obs * tau if along[n] else 0.0)
                        if s_obs > s_e:
                            out.append((s_obs, v_obs, 2.0))
                    leaders = leaders | on
        for k, (arc, sp) in enumerate(self.stops):
            gap = arc - s_front
            if gap < -0.5:
                continue
            if sp.light >= 0:
                state = int(obs.light_states[sp.light])
                if state == int(LightState.GREEN):
                    self.go_on_yellow.discard(k)
                elif state == int(LightState.YELLOW):
                    if k in self.go_on_yellow or v * v / (2 * self.decel) > gap:
                        self.go_on_yellow.add(k)
                    else:
                        out.append((arc, 0.0, self.line_gap))
                elif state == int(LightState.RED) and v * v / (2 * self.max_decel) < gap + 1.0:
                    out.append((arc, 0.0, self.line_gap))
            elif k not in self.cleared:
                if v < 0.05 and gap < 8.0:
                    self.cleared.add(k)
                else:
                    out.append((arc, 0.0, self.line_gap))
        return out

    def plan(self, obs: Observation) -> np.ndarray:
        e = obs.states[obs.ego_index]
        v = max(float(e[3]), 0.0)
        s_e = self._progress(e[:2])
        obstacles = self._obstacles(obs, s_e, v)
        s, dt, a_max, b = s_e + self.length / 2, DT, self.accel, self.decel
        n_sub = int(round(obs.waypoint_dt / dt))
        out = []
        for k in range(obs.num_waypoints * n_sub):
            tau = k * dt
            v0 = max(float(np.interp(s, self.cum, self.v_allow)), 0.5)
            a_free = float(np.clip(a_max * (1 - (v / v0) ** 4), -b, a_max))
            a = a_free
            for s_obs, v_obs, s0 in obstacles:
                gap = max(s_obs + v_obs * tau - s, 0.05)
                dyn = v * self.headway + v * (v - v_obs) / (2 * np.sqrt(a_max * b))
                a = min(a, a_free - a_max * ((s0 + max(0.0, dyn)) / gap) ** 2)
            a = max(a, -self.max_decel)
            v = max(v + a * dt, 0.0)
            s += v * dt
            if (k + 1) % n_sub == 0:
                out.append(s - self.length / 2)
        return to_ego_frame(_at(self.cum, self.route, np.array(out)), e[:3])


# --------------------------------------------------------------------------------------------
# Results and the closed loop.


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
    ``route_length``, ``progress``, ``driven`` in metres; ``off_route_share`` in [0, 1];
    ``time_budget`` in s."""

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

    def __init__(self, scene: Scene, cfg: SimConfig):
        self.pts = _dedup(np.asarray(scene.route, float))
        self.cum = arc_length(self.pts)
        self.lanes = [scene.map.lane(i).centerline for i in scene.route_lanes]
        # the logged ego's progress per step (commands are looked up by route position)
        self.progress = 0.0
        self.update(scene.ego_states[0, :2], first=True)
        self.log_progress = np.array([self.update(p) for p in scene.ego_states[:, :2]])
        ok = np.flatnonzero(scene.agents.valid[scene.ego_index])
        self.log_valid = ok if len(ok) else np.array([0])
        full = float(self.cum[-1])
        self.length = full
        if cfg.route_end == "log":
            self.length = float(min(max(self.log_progress[self.log_valid[-1]], 5.0), full))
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
        self.progress = max(self.progress, _project(pos, self.pts, self.cum, lo, hi)[0])
        return self.progress

    def distances(self, pos: np.ndarray) -> tuple[float, float]:
        """(distance to the route polyline, to the route polyline or its nearest lane)."""
        d = _project(pos, self.pts, self.cum)[2]
        d_lane = min([d] + [float(_points_dist(pos[None], c)[0]) for c in self.lanes])
        return d, d_lane


def _ego_front(state: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    h = np.array([np.cos(state[2]), np.sin(state[2])])
    return state[:2] + h * length / 2, h


def run_route(scene: Scene, policy: Policy, *, agents: AgentMode = "reactive",
              replan_hz: float = 2.0, max_steps: int | None = None,
              on_step: Callable[[int, dict], None] | None = None,
              config: SimConfig | None = None) -> SimResult:
    """Drive ``scene``'s ego along its route with ``policy`` in closed loop (see module doc).

    ``max_steps`` caps the number of 0.1 s steps (default: the scene's ``num_steps - 1``).
    ``on_step(step, state)`` is called at every step (step 0 included) with a dict: ``time``
    (s), ``ids``, ``types`` (A,), ``positions`` (A, 2), ``yaws`` (A,), ``sizes`` (A, 2) [length,
    width], ``valid`` (A,), ``ego_index``, ``plan`` (W + 1, 2) the plan being followed in world
    coordinates (its first point where it was made), ``progress`` (m), ``events`` so far.
    """
    cfg = config or SimConfig()
    if agents not in ("reactive", "log"):
        raise ValueError(f"agents must be 'reactive' or 'log', got {agents!r}")
    ag, S, ego = scene.agents, scene.num_steps, scene.ego_index
    A = ag.num_agents
    n_steps = S - 1 if max_steps is None else min(int(max_steps), S - 1)
    replan_every = max(int(round(1.0 / (replan_hz * DT))), 1)
    paths = AgentPaths.build(scene, agents)
    route = _Route(scene, cfg)
    budget = route.length / cfg.timeout_speed + cfg.timeout_margin
    stops = stop_points(scene)
    lights = scene.map.traffic_lights

    hist = np.zeros((A, n_steps + 1, 5))
    hval = np.zeros((A, n_steps + 1), bool)
    hist[:, 0], hval[:, 0] = ag.states[:, 0], ag.valid[:, 0]
    hval[ego, 0] = True
    hist[ego, 0, 4] = 0.0
    cmd_hist = np.zeros(n_steps + 1, np.int8)
    s_ag = paths.s_log[:, 0].copy()
    v_ag = paths.v_log[:, 0].copy()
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

    def command_at(progress: float) -> int:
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

    def emit(k: int) -> None:
        if on_step is None:
            return
        cur = hist[:, k]
        on_step(k, {"time": k * DT, "ids": list(ag.ids), "types": ag.types.copy(),
                    "positions": cur[:, :2].copy(), "yaws": cur[:, 2].copy(),
                    "sizes": np.stack([ag.length, ag.width], -1), "valid": hval[:, k].copy(),
                    "ego_index": ego, "plan": None if plan is None else plan.points.copy(),
                    "progress": route.progress, "events": list(events)})

    cmd_hist[0] = command_at(route.progress)
    check(0)
    k = 0
    for k in range(n_steps):
        t = k * DT
        li = min(k, S - 1)
        if k % replan_every == 0 or plan is None:
            obs = Observation(
                step=k, time=t, scene=scene, states=hist[:, k].copy(), valid=hval[:, k].copy(),
                history=hist[:, :k + 1].copy(), history_valid=hval[:, :k + 1].copy(),
                ego_index=ego, route=scene.route, command=int(cmd_hist[k]),
                light_states=np.array([tl.states[li] for tl in lights], np.int8),
                command_history=cmd_hist[:k + 1].copy(), waypoint_dt=cfg.waypoint_dt,
                num_waypoints=cfg.num_waypoints)
            wp = np.asarray(policy.plan(obs), float)
            plan = WorldPlan.from_ego(wp, hist[ego, k, :3], cfg.waypoint_dt, t)
        emit(k)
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
        if prog >= route.length - cfg.completion_margin:
            termination = "completed"
        elif d_route > cfg.deviation_dist:
            events.append(SimEvent("route_deviation", t1, k1))
            termination = "route_deviation"
        elif blocked_steps * DT >= cfg.blocked_s - 1e-9:
            events.append(SimEvent("blocked", t1, k1))
            termination = "blocked"
        elif t1 >= budget - 1e-9:
            events.append(SimEvent("timeout", t1, k1))
            termination = "timeout"
        else:
            continue
        break
    T = (k + 1 if n_steps > 0 else 0) + 1
    emit(T - 1)
    e = hist[ego, :T]
    return SimResult(
        scene_id=scene.meta.scene_id, scenario_type=scene.meta.scenario_type,
        ability=scene.meta.ability.value, route_length=route.length,
        progress=min(route.progress, route.length), termination=termination, events=events,
        off_route_share=off / driven if driven > 0 else 0.0, driven=driven, time_budget=budget,
        t=np.arange(T) * DT, x=e[:, 0].copy(), y=e[:, 1].copy(), yaw=e[:, 2].copy(),
        speed=e[:, 3].copy(), accel=e[:, 4].copy(), steer=steer[:T].copy(),
        surround_speed=surround[:T].copy(), agent_states=hist[:, :T].copy(),
        agent_valid=hval[:, :T].copy())
