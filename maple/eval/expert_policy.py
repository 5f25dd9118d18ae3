"""The privileged rule-based expert policy of the closed-loop simulator (reads every agent's
state and the light states from the :class:`~maple.eval.observation.Observation`)."""

from __future__ import annotations

import numpy as np

from maple.eval.observation import Observation
from maple.eval.stops import stop_points
from maple.geometry.planar import (
    arc_length,
    dedup,
    point_at,
    points_dist,
    project,
    project_many,
    resample,
    to_frame,
)
from maple.scene import idm
from maple.scene.types import DT, AgentType, LightState, Scene


class ExpertPolicy:
    """Privileged rule-based planner: follows the route centerline at the lanes' speed limit
    (slowing for curves, ``lateral_accel``), IDM gap keeping to the nearest agent on the path
    ahead (and to crossing agents / pedestrians predicted onto it within 3 s), stopping before
    red lights (and yellow ones when a comfortable stop is possible) and at stop signs (a full
    stop, then go). Reads the whole :class:`Observation` (states of every agent, light states).

    The route it follows is the scene's route polyline: in generated and logged scenes the path
    the logged expert drove (privileged: it knows where to swerve). Subclasses change that
    (:meth:`route_points`) and whether agents are forecast onto the path (``forecast``):
    :class:`maple.eval.rule_planners.IdmPolicy` is the non-privileged form."""

    forecast: bool = True
    """Also brake for agents predicted onto the path within 3 s (cut-ins, crossers)."""

    def route_points(self, scene: Scene) -> np.ndarray:
        """The route polyline (K, 2) to follow, world frame: the scene's route."""
        return dedup(scene.route)

    def __init__(self, accel: float = 2.0, decel: float = 3.0, time_headway: float = 1.5,
                 min_gap: float = 3.0, line_gap: float = 1.0, lateral_accel: float = 2.0,
                 max_decel: float = 7.0):
        self.accel, self.decel, self.headway = accel, decel, time_headway
        self.min_gap, self.line_gap, self.lat_acc, self.max_decel = (min_gap, line_gap,
                                                                     lateral_accel, max_decel)

    def reset(self, scene: Scene) -> None:
        route = resample(self.route_points(scene), 1.0)
        d_end = route[-1] - route[-2]
        ext = route[-1] + np.outer(np.arange(1, 51), d_end / max(np.linalg.norm(d_end), 1e-9))
        self.route = np.concatenate([route, ext])
        self.cum = arc_length(self.route)
        d = np.diff(self.route, axis=0)
        self.heading = np.concatenate([np.arctan2(d[:, 1], d[:, 0]), [0.0]])
        self.heading[-1] = self.heading[-2]
        lanes = [scene.map.lane(i) for i in scene.route_lanes] or list(scene.map.lanes)
        if lanes:
            dist = np.stack([points_dist(self.route, ln.centerline) for ln in lanes])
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
            arc, _, dist = project(sp.point, self.route, self.cum)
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
        s = project(pos, self.route, self.cum, lo, max(hi, lo + 2))[0]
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
                arc, dist, seg = project_many(p, pts, cum)
                dpsi = st[:, 2] - self.heading[lo + seg]
                ext = (np.abs(ag.length[others] * np.cos(dpsi))
                       + np.abs(ag.width[others] * np.sin(dpsi))) / 2
                on = (dist < half) & (arc > s_e) & (arc < cum[-1] - 0.5)
                if tau == 0.0:
                    for n in np.flatnonzero(on):
                        out.append((arc[n] - ext[n], max(st[n, 3] * np.cos(dpsi[n]), 0.0),
                                    self.min_gap))
                    leaders = on
                    if not self.forecast:
                        break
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
                s_star = float(idm.desired_gap(v, v - v_obs, self.headway, s0, a_max, b))
                a = min(a, a_free - a_max * (s_star / gap) ** 2)
            a = max(a, -self.max_decel)
            v = max(v + a * dt, 0.0)
            s += v * dt
            if (k + 1) % n_sub == 0:
                out.append(s - self.length / 2)
        return to_frame(point_at(self.cum, self.route, np.array(out)), e[:3])
