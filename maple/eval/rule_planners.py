"""Rule-based baselines a user would pick instead of a learned planner, for the closed-loop
simulator (:mod:`maple.eval.sim`): the baseline ladder of ``maple eval --policy``.

- :class:`IdmPolicy` (``idm``): a lane follower. The route lanes' centreline (the route a
  route planner gives, the one the MAPLE model reads: :func:`maple.data.route.input_route`) at
  the lanes' speed limit, slowing for curves; IDM gap keeping to the nearest agent whose box
  is on that path now; stops before red lights (and yellow ones when a comfortable stop is
  possible) and at stop signs (a full stop, then go). Non-privileged: it reads what the
  observation shows now (agents' current states, the light states, the map), never the
  logged future nor the path the logged expert drove.
- :class:`PdmPolicy` (``pdm``): the PDM-Closed recipe of Dauner et al., "Parting with
  Misconceptions about Learning-based Vehicle Motion Planning" (CoRL 2023), rebuilt here:
  IDM proposals along the route centreline at several fractions of the speed limit x lateral
  offsets of it, 4 s at 10 Hz, against the other agents forecast at constant velocity; each
  proposal scored by nuPlan-style multiplicative terms (no at-fault collision, drivable area,
  driving direction) times a weighted mean of progress, time-to-collision and comfort; the
  best proposal is driven. Non-privileged as :class:`IdmPolicy`.
- :class:`LogPolicy` (``log``): replays the logged ego path at its logged timing
  (privileged: the logged future); with reactive agents it shows what the simulator makes
  of the log itself.

Frames: plans are ``(W, 2)`` waypoints in the ego frame (x forward, y left, origin at the box
centre) ``waypoint_dt`` apart; metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple.data.config import SampleConfig
from maple.data.route import input_route
from maple.eval.expert_policy import ExpertPolicy
from maple.eval.observation import Observation
from maple.eval.stops import stop_points
from maple.geometry.planar import (
    Segments,
    arc_length,
    box_corners,
    dedup,
    point_at,
    points_dist,
    project,
    resample,
    to_frame,
    wrap_angle,
)
from maple.scene import idm
from maple.scene.checks import boxes_overlap
from maple.scene.types import DT, AgentType, LightState, Scene


class IdmPolicy(ExpertPolicy):
    """The lane-following IDM baseline (module docstring): the expert's longitudinal rules on
    the route lanes' centreline, braking for agents on that path now only (no forecast)."""

    forecast = False

    def route_points(self, scene: Scene) -> np.ndarray:
        """The route lanes' centreline (what the model is given), not the driven path."""
        return dedup(input_route(scene, SampleConfig()))


class LogPolicy:
    """Replays the logged ego: the plan is the logged positions ``(1..W) * waypoint_dt``
    ahead (past the log's end, its last valid state extrapolated at constant velocity), in
    the simulated ego's frame. Privileged (the logged future)."""

    def reset(self, scene: Scene) -> None:
        e = scene.ego_index
        self.states = scene.agents.states[e]
        ok = np.flatnonzero(scene.agents.valid[e])
        self.last = int(ok[-1]) if len(ok) else 0

    def plan(self, obs: Observation) -> np.ndarray:
        steps = obs.step + np.arange(1, obs.num_waypoints + 1) * int(round(obs.waypoint_dt / DT))
        k = np.minimum(steps, self.last)
        pts = self.states[k, :2].copy()
        beyond = steps > self.last
        if beyond.any():
            x, y, yaw, v = self.states[self.last, :4]
            dt = (steps[beyond] - self.last) * DT
            pts[beyond] = np.stack([x + v * dt * np.cos(yaw), y + v * dt * np.sin(yaw)], -1)
        return to_frame(pts, obs.ego_pose)


# --------------------------------------------------------------------------------------------
# PDM-Closed


@dataclass(frozen=True)
class PdmConfig:
    """The proposals and the scoring of :class:`PdmPolicy`. Proposal speeds and offsets, the
    4 s horizon at 10 Hz and the score weights follow PDM-Closed (Dauner et al. 2023) and
    nuPlan's metrics; the IDM constants are the expert's."""

    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    """IDM target speeds as fractions of the route's allowed speed (the lane's limit, lower in
    curves)."""
    offsets: tuple[float, ...] = (-1.0, 0.0, 1.0)
    """Lateral offsets of the route centreline (m, left positive)."""
    horizon_s: float = 4.0
    """Proposal length (s), simulated at the scene's 0.1 s step."""
    accel: float = 2.0
    decel: float = 3.0
    time_headway: float = 1.5
    min_gap: float = 3.0
    line_gap: float = 1.0
    max_decel: float = 7.0
    lateral_accel: float = 2.0
    """m/s^2: the allowed speed in curves, sqrt(lateral_accel / curvature)."""
    offset_distance: float = 12.0
    """m (at least; 2.5 s at speed): the proposal reaches its offset over this distance."""
    margin: float = 0.4
    """m added to the half widths of the ego and an agent for 'on the path' (1.0 for
    pedestrians)."""
    ttc_threshold: float = 0.95
    """s: a proposal fails the TTC term when a constant-velocity projection of the ego and of
    an agent ahead overlaps within this time (nuPlan's threshold)."""
    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfort_weight: float = 2.0
    """nuPlan's weights of the weighted part of the score."""
    static_collision: float = 0.5
    """nuPlan's multiplier for a collision with a static object (0 for moving agents)."""
    direction_bad: float = 6.0
    direction_warn: float = 2.0
    """m driven against the lane direction over the horizon: 0 beyond ``direction_bad``, 0.5
    beyond ``direction_warn`` (nuPlan's thresholds)."""
    accel_bounds: tuple[float, float] = (-4.05, 2.40)
    jerk_bound: float = 4.13
    """nuPlan's comfort bounds on the longitudinal acceleration (m/s^2) and jerk (m/s^3)."""
    drivable_tolerance: float = 0.3
    """m beyond a lane's half width a box corner may reach and still be on the drivable
    area."""


@dataclass
class Proposals:
    """The proposals of one plan call: ``offset``, ``fraction`` (P,); ``s`` (P, K + 1) arc
    length of the ego's centre along the route, ``v`` (P, K + 1) speed, ``pose`` (P, K + 1, 3)
    world poses; ``score`` (P,) and its parts ``collision``, ``drivable``, ``direction``,
    ``progress``, ``ttc``, ``comfort`` (P,)."""

    offset: np.ndarray
    fraction: np.ndarray
    s: np.ndarray
    v: np.ndarray
    pose: np.ndarray
    score: np.ndarray | None = None
    parts: dict[str, np.ndarray] | None = None


class PdmPolicy:
    """PDM-Closed (module docstring). ``last`` holds the :class:`Proposals` of the latest plan
    (for inspection and tests)."""

    def __init__(self, config: PdmConfig | None = None):
        self.cfg = config or PdmConfig()
        self.last: Proposals | None = None

    # ---- route and map, once per route --------------------------------------------------------
    def reset(self, scene: Scene) -> None:
        c = self.cfg
        route = resample(dedup(input_route(scene, SampleConfig())), 1.0)
        d_end = route[-1] - route[-2]
        ext = route[-1] + np.outer(np.arange(1, 81), d_end / max(np.linalg.norm(d_end), 1e-9))
        self.route = np.concatenate([route, ext])
        self.cum = arc_length(self.route)
        d = np.diff(self.route, axis=0)
        head = np.arctan2(d[:, 1], d[:, 0])
        self.heading = np.unwrap(np.concatenate([head, head[-1:]]))
        lanes = [scene.map.lane(i) for i in scene.route_lanes] or list(scene.map.lanes)
        if lanes:
            dist = np.stack([points_dist(self.route, ln.centerline) for ln in lanes])
            v_lim = np.array([ln.speed_limit for ln in lanes])[dist.argmin(0)]
        else:
            v_lim = np.full(len(self.route), 13.9)
        kappa = np.abs(np.gradient(self.heading, self.cum))
        kappa = np.convolve(kappa, np.ones(7) / 7, mode="same")
        v = np.minimum(v_lim, np.sqrt(c.lateral_accel / np.maximum(kappa, 1e-4)))
        for k in range(len(v) - 2, -1, -1):  # brake comfortably ahead of slower parts
            v[k] = min(v[k], np.sqrt(v[k + 1] ** 2 + 2 * 1.5 * (self.cum[k + 1] - self.cum[k])))
        self.v_allow = v
        self.stops = []
        for sp in stop_points(scene):
            arc, _, dist = project(sp.point, self.route, self.cum)
            h = self._heading_at(np.array([arc]))[0]
            if dist < 2.5 and np.cos(h) * sp.tangent[0] + np.sin(h) * sp.tangent[1] > 0.5:
                self.stops.append((arc, sp))
        all_lanes = list(scene.map.lanes)
        self.lanes = Segments.of([np.asarray(ln.centerline, float) for ln in all_lanes])
        self.lane_half = np.array([_half_width(ln) for ln in all_lanes])
        self.lane_heading = self.lanes.heading
        self.areas = [np.asarray(p, float) for p in scene.map.drivable_areas]
        ag = scene.agents
        self.types, self.length, self.width = ag.types, ag.length, ag.width
        self.ego_length = float(ag.length[scene.ego_index])
        self.ego_width = float(ag.width[scene.ego_index])
        self.s: float | None = None
        self.cleared: set[int] = set()
        self.go_on_yellow: set[int] = set()
        self.last = None

    def _heading_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.cum, self.heading)

    def _progress(self, pos: np.ndarray) -> float:
        if self.s is None:
            lo, hi = 0, len(self.cum)
        else:
            lo = max(int(np.searchsorted(self.cum, self.s - 10.0)) - 1, 0)
            hi = min(int(np.searchsorted(self.cum, self.s + 30.0)) + 1, len(self.cum))
        s = project(pos, self.route, self.cum, lo, max(hi, lo + 2))[0]
        self.s = s if self.s is None else max(self.s, s)
        return self.s

    # ---- the plan ----------------------------------------------------------------------------
    def plan(self, obs: Observation) -> np.ndarray:
        c = self.cfg
        e = obs.states[obs.ego_index]
        v0 = max(float(e[3]), 0.0)
        s_e = self._progress(e[:2])
        lat0 = _lateral(e[:2], self.route, self.cum, s_e)
        K = int(round(c.horizon_s / DT))
        fc = self._forecast(obs, K)
        props = self._rollouts(obs, s_e, lat0, v0, fc, K)
        self._score(props, fc, s_e)
        self.last = props
        best = int(np.argmax(props.score))
        n_sub = int(round(obs.waypoint_dt / DT))
        ks = np.minimum(np.arange(1, obs.num_waypoints + 1) * n_sub, K)
        pts = props.pose[best, ks, :2].copy()
        beyond = np.arange(1, obs.num_waypoints + 1) * n_sub > K
        if beyond.any():  # past the horizon: on along the path at the last speed
            t_over = (np.arange(1, obs.num_waypoints + 1)[beyond] * n_sub - K) * DT
            s_over = props.s[best, K] + props.v[best, K] * t_over
            pts[beyond] = self._path_points(s_over, np.full(len(s_over),
                                                            props.offset[best]))
        return to_frame(pts, e[:3])

    def _forecast(self, obs: Observation, K: int) -> dict[str, np.ndarray]:
        """The other valid agents at constant velocity for K steps: ``idx`` (N,), ``xy`` (N,
        K + 1, 2), ``yaw`` (N,), ``speed`` (N,) along their heading, their route coordinates
        ``s`` / ``lat`` (N, K + 1) and heading relative to the route ``dpsi`` (N, K + 1)."""
        others = np.flatnonzero(obs.valid & (np.arange(len(obs.valid)) != obs.ego_index))
        st = obs.states[others]
        vel = st[:, 3:4] * np.stack([np.cos(st[:, 2]), np.sin(st[:, 2])], -1)
        n_back = min(5, obs.history.shape[1] - 1)
        if n_back > 0 and len(others):  # measured velocity (catches lateral motion)
            ok = obs.history_valid[others, -1 - n_back]
            past = obs.history[others, -1 - n_back, :2]
            vel[ok] = (st[ok, :2] - past[ok]) / (n_back * DT)
        t = np.arange(K + 1) * DT
        xy = st[:, None, :2] + t[None, :, None] * vel[:, None, :]
        N = len(others)
        if N:
            s, lat = _project_rows(xy.reshape(-1, 2), self.route, self.cum)
            s, lat = s.reshape(N, K + 1), lat.reshape(N, K + 1)
        else:
            s = lat = np.zeros((0, K + 1))
        dpsi = wrap_angle(st[:, None, 2] - self._heading_at(s)) if N else s
        return {"idx": others, "xy": xy, "yaw": st[:, 2], "speed": np.hypot(*vel.T) if N
                else np.zeros(0), "s": s, "lat": lat, "dpsi": dpsi}

    def _offset_at(self, s: np.ndarray, s_e: float, lat0: float, offset: np.ndarray,
                   v0: float) -> np.ndarray:
        """Lateral offset of each proposal's path at arc lengths ``s`` (P, ...): from the
        ego's offset ``lat0`` to the proposal's ``offset`` over the transition distance."""
        L = max(self.cfg.offset_distance, 2.5 * v0)
        u = np.clip((s - s_e) / L, 0.0, 1.0)
        w = u * u * (3 - 2 * u)  # smoothstep
        off = offset.reshape((-1,) + (1,) * (s.ndim - 1))
        return lat0 + (off - lat0) * w

    def _path_points(self, s: np.ndarray, lat: np.ndarray) -> np.ndarray:
        base = point_at(self.cum, self.route, s)
        h = self._heading_at(s)
        return base + lat[..., None] * np.stack([-np.sin(h), np.cos(h)], -1)

    def _rollouts(self, obs: Observation, s_e: float, lat0: float, v0: float,
                  fc: dict[str, np.ndarray], K: int) -> Proposals:
        c = self.cfg
        off = np.repeat(np.asarray(c.offsets, float), len(c.speed_fractions))
        frac = np.tile(np.asarray(c.speed_fractions, float), len(c.offsets))
        P = len(off)
        s = np.full(P, s_e)
        v = np.full(P, v0)
        S, V = [s.copy()], [v.copy()]
        # agents on each proposal's path, per step: (P, N, K + 1)
        n = len(fc["idx"])
        if n:
            ped = self.types[fc["idx"]] == int(AgentType.PEDESTRIAN)
            half = (self.ego_width + self.width[fc["idx"]]) / 2 + np.where(ped, 1.0, c.margin)
            lat_path = self._offset_at(fc["s"][None], s_e, lat0, off, v0)  # (P, N, K + 1)
            on = np.abs(fc["lat"][None] - lat_path) < half[None, :, None]
            ext = (np.abs(self.length[fc["idx"], None] * np.cos(fc["dpsi"]))
                   + np.abs(self.width[fc["idx"], None] * np.sin(fc["dpsi"]))) / 2
            near_end = fc["s"] - ext  # (N, K + 1) arc of the box's near end
            v_along = np.maximum(fc["speed"][:, None] * np.cos(fc["dpsi"]), 0.0)
        lines = self._stop_lines(obs, s_e, v0)
        half_l = self.ego_length / 2
        for k in range(K):
            front = s + half_l
            a_free = np.clip(c.accel * (1 - (v / np.maximum(
                frac * np.interp(s, self.cum, self.v_allow), 0.5)) ** 4), -c.decel, c.accel)
            a = a_free.copy()
            if n:
                ahead = on[:, :, k] & (fc["s"][None, :, k] > s[:, None])  # (P, N)
                gap = np.where(ahead, near_end[None, :, k] - front[:, None], np.inf)
                gap = np.maximum(gap, 0.05)
                s_star = idm.desired_gap(v[:, None], v[:, None] - v_along[None, :, k],
                                         c.time_headway, c.min_gap, c.accel, c.decel)
                a_int = np.where(ahead, a_free[:, None] - c.accel * (s_star / gap) ** 2, np.inf)
                a = np.minimum(a, a_int.min(1))
            for arc in lines:
                gap = np.maximum(arc - front, 0.05)
                s_star = idm.desired_gap(v, v, c.time_headway, c.line_gap, c.accel, c.decel)
                a = np.where(arc > front - 0.5, np.minimum(a, a_free - c.accel *
                                                          (s_star / gap) ** 2), a)
            a = np.maximum(a, -c.max_decel)
            v_new = np.maximum(v + a * DT, 0.0)
            s = s + 0.5 * (v + v_new) * DT
            v = v_new
            S.append(s.copy())
            V.append(v.copy())
        s_all, v_all = np.stack(S, 1), np.stack(V, 1)  # (P, K + 1)
        lat = self._offset_at(s_all, s_e, lat0, off, v0)
        xy = self._path_points(s_all, lat)
        ds = np.gradient(s_all, axis=1)
        dl = np.gradient(lat, axis=1)
        rel = np.arctan2(dl, np.maximum(ds, 1e-3))
        yaw = self._heading_at(s_all) + np.where(ds > 1e-3, rel, 0.0)
        yaw[:, 0] = obs.states[obs.ego_index, 2]
        pose = np.concatenate([xy, yaw[..., None]], -1)
        return Proposals(off, frac, s_all, v_all, pose)

    def _stop_lines(self, obs: Observation, s_e: float, v: float) -> list[float]:
        """Arc lengths of the stop lines ahead the ego must stop at now: red lights it can
        still stop for, yellow ones when a comfortable stop is possible, stop signs until
        it has stopped at them (the expert's rules)."""
        c = self.cfg
        out = []
        front = s_e + self.ego_length / 2
        for k, (arc, sp) in enumerate(self.stops):
            gap = arc - front
            if gap < -0.5:
                continue
            if sp.light >= 0:
                state = int(obs.light_states[sp.light])
                if state == int(LightState.GREEN):
                    self.go_on_yellow.discard(k)
                elif state == int(LightState.YELLOW):
                    if k in self.go_on_yellow or v * v / (2 * c.decel) > gap:
                        self.go_on_yellow.add(k)
                    else:
                        out.append(arc)
                elif state == int(LightState.RED) and v * v / (2 * c.max_decel) < gap + 1.0:
                    out.append(arc)
            elif k not in self.cleared:
                if v < 0.05 and gap < 8.0:
                    self.cleared.add(k)
                else:
                    out.append(arc)
        return out

    # ---- scoring -----------------------------------------------------------------------------
    def _score(self, props: Proposals, fc: dict[str, np.ndarray], s_e: float) -> None:
        c = self.cfg
        P, K1 = props.s.shape
        pose = props.pose
        sub = np.arange(0, K1, 5)  # every 0.5 s for the map terms
        corners = box_corners(pose[:, sub, 0], pose[:, sub, 1], pose[:, sub, 2],
                              self.ego_length, self.ego_width)  # (P, k, 4, 2)
        collision = self._collisions(props, fc)
        drivable = self._on_road(corners.reshape(-1, 2)).reshape(P, -1).all(1)
        direction = self._direction(pose[:, sub], props.s[:, sub])
        prog = props.s[:, -1] - s_e
        mult = collision * drivable * direction
        best = prog[mult > 0].max() if (mult > 0).any() else prog.max()
        progress = np.clip(prog / best, 0.0, 1.0) if best > 0.1 else np.ones(P)
        ttc = self._ttc_ok(props, fc)
        acc = np.diff(props.v, axis=1) / DT
        jerk = np.diff(acc, axis=1) / DT
        comfort = ((acc >= c.accel_bounds[0]) & (acc <= c.accel_bounds[1])).all(1) & (
            np.abs(jerk) <= c.jerk_bound).all(1)
        w = c.progress_weight + c.ttc_weight + c.comfort_weight
        weighted = (c.progress_weight * progress + c.ttc_weight * ttc
                    + c.comfort_weight * comfort) / w
        props.score = mult * weighted
        props.parts = {"collision": collision, "drivable": drivable.astype(float),
                       "direction": direction, "progress": progress,
                       "ttc": ttc.astype(float), "comfort": comfort.astype(float)}

    def _agent_corners(self, fc: dict[str, np.ndarray]) -> np.ndarray:
        idx = fc["idx"]
        K1 = fc["xy"].shape[1]
        yaw = np.repeat(fc["yaw"][:, None], K1, 1)
        return box_corners(fc["xy"][..., 0], fc["xy"][..., 1], yaw, self.length[idx, None],
                           self.width[idx, None])  # (N, K + 1, 4, 2)

    def _collisions(self, props: Proposals, fc: dict[str, np.ndarray]) -> np.ndarray:
        """(P,) 1 without an at-fault collision over the horizon, 0 for one with a moving
        agent or a road user, ``static_collision`` for one with a static object. At fault:
        not being hit from behind (the other's centre behind the ego's rear quarter)."""
        P, K1 = props.s.shape
        out = np.ones(P)
        n = len(fc["idx"])
        if not n:
            return out
        pose = props.pose
        d = np.linalg.norm(pose[:, None, :, :2] - fc["xy"][None], axis=-1)  # (P, N, K + 1)
        reach = (np.hypot(self.ego_length, self.ego_width)
                 + np.hypot(self.length[fc["idx"]], self.width[fc["idx"]])) / 2
        close = d < reach[None, :, None]
        if not close.any():
            return out
        p_i, a_i, k_i = np.nonzero(close)
        ego_c = box_corners(pose[p_i, k_i, 0], pose[p_i, k_i, 1], pose[p_i, k_i, 2],
                            self.ego_length, self.ego_width)
        oth_c = self._agent_corners(fc)[a_i, k_i]
        hit = boxes_overlap(ego_c, oth_c)
        rel = to_frame(fc["xy"][a_i, k_i], pose[p_i, k_i])
        hit &= rel[:, 0] > -self.ego_length / 4  # hit from behind: not the ego's fault
        static = self.types[fc["idx"][a_i]] == int(AgentType.STATIC)
        val = np.where(static, self.cfg.static_collision, 0.0)
        for p, v_ in zip(p_i[hit], val[hit], strict=True):
            out[p] = min(out[p], v_)
        return out

    def _on_road(self, pts: np.ndarray) -> np.ndarray:
        """(N,) whether points are within a lane's half width (+ tolerance) of its centreline
        or inside a drivable-area polygon."""
        if len(self.lanes.a) == 0:
            return np.ones(len(pts), bool)
        rel = pts[:, None, :] - self.lanes.a[None]
        t = np.clip((rel * self.lanes.d).sum(-1) / self.lanes.l2, 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * self.lanes.d, axis=-1)  # (N, segs)
        limit = self.lane_half[self.lanes.owner] + self.cfg.drivable_tolerance
        ok = (dist <= limit[None]).any(1)
        for poly in self.areas:
            if ok.all():
                break
            ok |= _inside(pts, poly)
        return ok

    def _direction(self, pose: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(P,) nuPlan's driving-direction term from the distance driven while on a lane
        against its direction (no lane of the ego's direction under it)."""
        c = self.cfg
        P, k = pose.shape[:2]
        pts = pose[..., :2].reshape(-1, 2)
        yaw = pose[..., 2].reshape(-1)
        if len(self.lanes.a) == 0:
            return np.ones(P)
        rel = pts[:, None, :] - self.lanes.a[None]
        t = np.clip((rel * self.lanes.d).sum(-1) / self.lanes.l2, 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * self.lanes.d, axis=-1)
        inside = dist <= self.lane_half[self.lanes.owner][None]
        same = np.cos(self.lane_heading[None] - yaw[:, None]) > 0.0
        against = (inside & ~same).any(1) & ~(inside & same).any(1)
        against = against.reshape(P, k)
        ds = np.diff(s, axis=1, prepend=s[:, :1])
        dist_against = (ds * against).sum(1)
        return np.where(dist_against > c.direction_bad, 0.0,
                        np.where(dist_against > c.direction_warn, 0.5, 1.0))

    def _ttc_ok(self, props: Proposals, fc: dict[str, np.ndarray]) -> np.ndarray:
        """(P,) bool: no constant-velocity projection of the moving ego (every 0.2 s of the
        proposal) overlaps an agent ahead of it within ``ttc_threshold``."""
        P, K1 = props.s.shape
        n = len(fc["idx"])
        ok = np.ones(P, bool)
        if not n:
            return ok
        taus = np.array([0.3, 0.6, self.cfg.ttc_threshold])
        steps = np.arange(0, K1, 2)
        pose = props.pose[:, steps]  # (P, k, 3)
        v = props.v[:, steps]
        shift = np.round(taus / DT).astype(int)
        ks = np.minimum(steps[:, None] + shift[None], K1 - 1)  # (k, tau)
        ego_xy = pose[..., None, :2] + (v[..., None] * taus)[..., None] * np.stack(
            [np.cos(pose[..., 2]), np.sin(pose[..., 2])], -1)[..., None, :]  # (P, k, tau, 2)
        oth_xy = fc["xy"][:, ks]  # (N, k, tau, 2)
        d = np.linalg.norm(ego_xy[:, None] - oth_xy[None], axis=-1)  # (P, N, k, tau)
        reach = (np.hypot(self.ego_length, self.ego_width)
                 + np.hypot(self.length[fc["idx"]], self.width[fc["idx"]])) / 2
        close = (d < reach[None, :, None, None]) & (v[:, None, :, None] > 0.1)
        if not close.any():
            return ok
        p_i, a_i, k_i, t_i = np.nonzero(close)
        yaw = pose[p_i, k_i, 2]
        ego_c = box_corners(ego_xy[p_i, k_i, t_i, 0], ego_xy[p_i, k_i, t_i, 1], yaw,
                            self.ego_length, self.ego_width)
        oth = oth_xy[a_i, k_i, t_i]
        oth_c = box_corners(oth[:, 0], oth[:, 1], fc["yaw"][a_i], self.length[fc["idx"][a_i]],
                            self.width[fc["idx"][a_i]])
        hit = boxes_overlap(ego_c, oth_c)
        now = fc["xy"][a_i, ks[k_i, 0]]
        rel = to_frame(now, pose[p_i, k_i])
        hit &= rel[:, 0] > self.ego_length / 2  # agents ahead of the ego
        ok[np.unique(p_i[hit])] = False
        return ok


def _half_width(lane) -> float:
    """Half the width of a lane from its boundaries (1.75 m without them)."""
    left, right = np.asarray(lane.left_boundary, float), np.asarray(lane.right_boundary, float)
    cl = np.asarray(lane.centerline, float)
    if len(left) < 2 or len(right) < 2 or len(cl) < 2:
        return 1.75
    dl, dr = points_dist(cl, left), points_dist(cl, right)
    w = float(np.median(dl + dr)) / 2
    return w if np.isfinite(w) and w > 0.5 else 1.75


def _lateral(p: np.ndarray, route: np.ndarray, cum: np.ndarray, s: float) -> float:
    """Signed lateral offset (left positive) of ``p`` from the route near arc length ``s``."""
    lo = max(int(np.searchsorted(cum, s - 10.0)) - 1, 0)
    hi = min(int(np.searchsorted(cum, s + 10.0)) + 2, len(cum))
    return project(p, route, cum, lo, max(hi, lo + 2))[1]


def _project_rows(points: np.ndarray, pts: np.ndarray, cum: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and signed lateral offset (left positive) of ``points`` (N, 2) on polyline
    ``pts``."""
    a, d = pts[:-1], np.diff(pts, axis=0)
    l2 = np.maximum((d * d).sum(1), 1e-12)
    out_s = np.empty(len(points))
    out_l = np.empty(len(points))
    for lo in range(0, len(points), 256):  # bounded memory
        q = points[lo:lo + 256]
        rel = q[:, None, :] - a[None]
        t = np.clip((rel * d).sum(-1) / l2, 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * d, axis=-1)
        i = dist.argmin(1)
        n = np.arange(len(q))
        out_s[lo:lo + 256] = cum[i] + t[n, i] * np.sqrt(l2[i])
        cross = d[i, 0] * rel[n, i, 1] - d[i, 1] * rel[n, i, 0]
        out_l[lo:lo + 256] = np.sign(cross) * dist[n, i]
    return out_s, out_l


def _inside(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test of ``pts`` (N, 2) in ``poly`` (V, 2)."""
    x, y = pts[:, 0:1], pts[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (cond & (x < xi)).sum(1) % 2 == 1


__all__ = ["IdmPolicy", "LogPolicy", "PdmConfig", "PdmPolicy", "Proposals"]
