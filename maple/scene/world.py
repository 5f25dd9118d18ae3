"""The expert's precomputed view of a map: :class:`ExpertWorld`.

An :class:`ExpertWorld` holds every *route* an agent can follow (a source-to-sink lane sequence,
or a pedestrian walk path) as an arc-length-parametrised polyline resampled every ``ds`` metres,
and the tables the vectorized expert (:mod:`maple.scene.expert`) gathers from each step:

- ``pts`` (R, L, 2), ``tan`` (R, L, 2) unit segment tangents, ``length`` (R,), ``n_pts`` (R,);
- ``vlim`` (R, L): the speed limit, lowered ahead of slower lanes so that a car at the limit can
  slow down at 1.5 m/s^2; ``vcurve`` (R, L): the anticipatory curve speed at a lateral
  acceleration of ``A_LAT_REF`` (scaled per agent by ``sqrt(a_lat / A_LAT_REF)``);
- ``lane_at`` (R, L) lane index (into ``map.lanes``; -1 on walk paths), ``lane_start``
  (R, NL) arc length where a lane starts on a route (NaN where absent);
- ``stop_s`` (R, M) stop-line arc lengths on each route (inf padding), ``stop_light`` (R, M)
  index into ``light_states`` (-1: a stop sign or none), ``stop_sign`` (R, M) bool;
- conflicts between routes: ``conf_s`` (R, R) arc length on route r of its first conflict with
  route q (NaN: none), ``conf_sin`` (R, R) |sin| of the crossing angle (small for merges),
  ``conf_yield`` (R, R) True when r must give way to q by rule, ``conf_tie`` (R, R) equal rank
  (first come, first served);
- lane changes: ``nb_offset`` (NL, 2) lateral offset of the left / right neighbour lane,
  ``nb_lane`` (NL, 2) their lane indices (-1: none), ``lc_route`` (R, NL, 2, G + 1) the
  route to switch to (column 0: keep the sink if possible, column g + 1: reach sink g),
  ``lc_cost`` (G, NL) lane changes still needed to reach sink g; ``route_goal`` (R,) sink
  index of each route (-1: walk path); ``opp_offset`` (NL,) offset of the adjacent
  opposite-direction lane on the left (NaN: none);
- ``dead_end`` (R,) routes whose last lane ends beside another lane (an acceleration lane):
  agents stop at the end unless they change lanes; ``lane_dead_end`` (NL,) lanes only such
  routes use (never a lane-change target);
- ``junction_ahead`` (R, L) distance (m) from each route point to the next intersection lane;
- ``lane_turn`` (NL,) int8 :class:`~maple.scene.types.Command` (LEFT / RIGHT / STRAIGHT) of
  intersection lanes, 0 elsewhere; ``light_states`` (NT, S) the map's traffic-light states.

Build it with :func:`build_world`; routes are enumerated from the lane graph, so any
:class:`~maple.scene.types.SceneMap` with connectivity works (the closed-loop simulator builds
one from a loaded scene).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maple.geometry.planar import arc_length, lane_controls, resample, wrap_angle_half_open
from maple.scene import paths
from maple.scene.types import Command, LightState, SceneMap

DS = 1.0  # route resampling step (m)
A_LAT_REF = 2.0  # m/s^2, reference lateral acceleration of ``vcurve``
B_REF = 1.5  # m/s^2, deceleration used to anticipate lower limits
MAX_ROUTES = 256


@dataclass
class ExpertWorld:
    """Map plus precomputed routes and conflict tables (see the module docstring for shapes)."""

    map: SceneMap
    routes: list[tuple[int, ...]]
    is_walk: np.ndarray
    pts: np.ndarray
    tan: np.ndarray
    length: np.ndarray
    n_pts: np.ndarray
    vlim: np.ndarray
    vcurve: np.ndarray
    lane_at: np.ndarray
    lane_start: np.ndarray
    stop_s: np.ndarray
    stop_light: np.ndarray
    stop_sign: np.ndarray
    conf_s: np.ndarray
    conf_sin: np.ndarray
    conf_yield: np.ndarray
    conf_tie: np.ndarray
    nb_offset: np.ndarray
    nb_lane: np.ndarray
    lc_route: np.ndarray
    lc_cost: np.ndarray
    sinks: np.ndarray
    route_sink: np.ndarray
    route_goal: np.ndarray
    opp_offset: np.ndarray
    lane_turn: np.ndarray
    lane_is_junction: np.ndarray
    junction_ahead: np.ndarray
    dead_end: np.ndarray
    lane_dead_end: np.ndarray
    light_states: np.ndarray
    ds: float = DS

    def __post_init__(self) -> None:
        self.inv_h = (self.n_pts - 1) / np.maximum(self.length, 1e-9)  # (R,) 1 / point spacing
        # flat views for fast gathers: point (r, k) is row r * stride + k
        self.stride = self.pts.shape[1]
        self.pts_flat = self.pts.reshape(-1, 2)
        self.tan_flat = self.tan.reshape(-1, 2)
        # segment vectors: row f is pts_flat[f + 1] - pts_flat[f] (the last row unused)
        self.seg_flat = np.concatenate([np.diff(self.pts_flat, axis=0), np.zeros((1, 2))])
        self.k_max = self.n_pts - 2  # (R,) last segment index
        self.has_conflicts = bool(np.isfinite(self.conf_s).any())

    @property
    def num_routes(self) -> int:
        return len(self.routes)

    def routes_from(self, lane_id: int) -> list[int]:
        """Indices of vehicle routes whose first lane is ``lane_id``."""
        return [r for r, lanes in enumerate(self.routes) if lanes and lanes[0] == lane_id]

    def routes_through(self, lane_ids: list[int]) -> list[int]:
        """Indices of vehicle routes that contain every lane in ``lane_ids``."""
        return [r for r, lanes in enumerate(self.routes)
                if lanes and all(lid in lanes for lid in lane_ids)]

    def lc_target(self, r, lane, side, goal):
        """The route to switch to from route ``r`` on lane index ``lane`` towards ``side``
        (0 left, 1 right) for an agent with goal sink ``goal`` (-1: keep the route's sink);
        -1 where there is none. Arguments broadcast (ints or arrays)."""
        return self.lc_route[r, lane, side, np.asarray(goal) + 1]

    def with_lights(self, states: np.ndarray) -> ExpertWorld:
        """A shallow copy with other per-step light states ``(NT, S)``."""
        import dataclasses
        return dataclasses.replace(self, light_states=np.asarray(states, np.int8))


def _turn_of(centerline: np.ndarray) -> int:
    t = paths.tangents(centerline)
    a0, a1 = np.arctan2(t[0, 1], t[0, 0]), np.arctan2(t[-1, 1], t[-1, 0])
    dpsi = wrap_angle_half_open(a1 - a0)
    if dpsi > np.deg2rad(30):
        return int(Command.LEFT)
    if dpsi < -np.deg2rad(30):
        return int(Command.RIGHT)
    return int(Command.STRAIGHT)


def _enumerate_routes(m: SceneMap) -> list[tuple[int, ...]]:
    idx = m.lane_index()
    lanes = m.lanes
    sources = [ln.id for ln in lanes if not any(p in idx for p in ln.predecessors)]
    out: list[tuple[int, ...]] = []
    stack = [(s,) for s in reversed(sources)]
    while stack and len(out) < MAX_ROUTES:
        r = stack.pop()
        succ = [s for s in lanes[idx[r[-1]]].successors if s in idx and s not in r]
        if not succ:
            out.append(r)
            continue
        for s in reversed(succ):
            stack.append(r + (s,))
    return out


def build_world(m: SceneMap, walk_paths: list[np.ndarray] | None = None,
                num_steps: int = 1, ds: float = DS) -> ExpertWorld:
    """Precomputes routes and tables for ``m`` (plus pedestrian ``walk_paths``).

    Light states come from ``m.traffic_lights`` (``(NT, S)``); without lights the table is
    ``(0, num_steps)``.
    """
    idx = m.lane_index()
    NL = len(m.lanes)
    vehicle_routes = _enumerate_routes(m)
    walk_paths = list(walk_paths or [])
    routes = vehicle_routes + [() for _ in walk_paths]
    R = len(routes)
    polys, lane_runs = [], []
    for r, lanes in enumerate(routes):
        if lanes:
            pts_l, runs, s0 = [], [], 0.0
            for k, lid in enumerate(lanes):
                cl = m.lanes[idx[lid]].centerline
                if k > 0 and np.linalg.norm(cl[0] - pts_l[-1][-1]) < 1e-6:
                    cl = cl[1:]
                pts_l.append(cl)
                seg_len = arc_length(m.lanes[idx[lid]].centerline)[-1]
                runs.append((idx[lid], s0, s0 + seg_len))
                s0 += seg_len
            poly = np.concatenate(pts_l, axis=0)
        else:
            poly = walk_paths[r - len(vehicle_routes)]
            runs = []
        polys.append(resample(poly, ds))
        lane_runs.append(runs)
    L = max(len(p) for p in polys) if polys else 2
    pts = np.zeros((R, L, 2))
    tan = np.zeros((R, L, 2))
    n_pts = np.zeros(R, np.int64)
    length = np.zeros(R)
    vlim = np.zeros((R, L))
    vcurve = np.zeros((R, L))
    lane_at = np.full((R, L), -1, np.int64)
    lane_start = np.full((R, NL), np.nan)
    for r, p in enumerate(polys):
        n = len(p)
        n_pts[r] = n
        pts[r, :n] = p
        pts[r, n:] = p[-1]
        seg = np.diff(p, axis=0)
        seg_len = np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-9)
        t = seg / seg_len
        tan[r, : n - 1] = t
        tan[r, n - 1:] = t[-1]
        s = arc_length(p)
        length[r] = s[-1]
        step = s[-1] / (n - 1)
        lim = np.full(n, 1.5 if not routes[r] else 13.9)
        for li, a, b in lane_runs[r]:
            sel = (s >= a - 1e-6) & (s <= b + 1e-6)
            lane_at[r, :n][sel] = li
            lim[sel] = m.lanes[li].speed_limit
            if np.isnan(lane_start[r, li]):
                lane_start[r, li] = a
        lane_at[r, n:] = lane_at[r, n - 1]
        psi = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
        kappa = np.abs(np.gradient(psi)) / step if len(psi) > 1 else np.zeros(1)
        kappa = np.concatenate([kappa, kappa[-1:]])
        vc = np.sqrt(A_LAT_REF / np.maximum(kappa, 1e-4))
        # anticipate: reachable at B_REF from what lies ahead (a sequential pass, on Python
        # floats: the same IEEE operations as on numpy scalars, much faster)
        lim_l, vc_l, acc = lim.tolist(), vc.tolist(), float(2 * B_REF * step)
        for k in range(n - 2, -1, -1):
            lim_l[k] = min(lim_l[k], math.sqrt(lim_l[k + 1] ** 2 + acc))
            vc_l[k] = min(vc_l[k], math.sqrt(vc_l[k + 1] ** 2 + acc))
        lim, vc = np.array(lim_l), np.array(vc_l)
        vlim[r, :n], vlim[r, n:] = lim, lim[-1]
        vcurve[r, :n], vcurve[r, n:] = vc, vc[-1]

    # stop lines from traffic lights and stop signs (at the end of each controlled lane)
    controls: dict[int, list[tuple[int, bool]]] = {}  # lane row -> (light index or -1, sign)
    for c in lane_controls(m):
        controls.setdefault(c.lane, []).append((c.index, False) if c.kind == "light"
                                               else (-1, True))
    M = 2
    stop_s = np.full((R, M), np.inf)
    stop_light = np.full((R, M), -1, np.int64)
    stop_sign = np.zeros((R, M), bool)
    for r in range(R):
        k = 0
        for li, _a, b in lane_runs[r]:
            for ti, is_sign in controls.get(li, []):
                if k < M:
                    stop_s[r, k], stop_light[r, k], stop_sign[r, k] = b, ti, is_sign
                    k += 1

    # lane-level conflicts
    cl = [resample(ln.centerline, 1.0) for ln in m.lanes]
    lane_len = np.array([arc_length(c)[-1] for c in cl])
    sign_lanes = {c.lane for c in lane_controls(m) if c.kind == "sign"}
    turn = np.zeros(NL, np.int8)
    is_junc = np.array([ln.is_intersection for ln in m.lanes], bool)
    rank = np.zeros((NL, 2), np.int64)  # (control level, turn rank)
    for i, ln in enumerate(m.lanes):
        preds = [idx[p] for p in ln.predecessors if p in idx]
        if ln.is_intersection:
            turn[i] = _turn_of(ln.centerline)
            rank[i, 1] = {int(Command.STRAIGHT): 0, int(Command.RIGHT): 1,
                          int(Command.LEFT): 2}[int(turn[i])]
            rank[i, 0] = 1 if any(p in sign_lanes for p in preds) else 0
        elif _merges(m, idx, i) and _lateral_shift(ln.centerline) > 1.0:
            rank[i, 0] = 1  # a merge taper gives way to the through lane
    lane_conf: dict[tuple[int, int], tuple[float, float, float]] = {}
    succ_sets = [{idx[s] for s in ln.successors if s in idx} for ln in m.lanes]
    pred_sets = [{idx[p] for p in ln.predecessors if p in idx} for ln in m.lanes]
    for a in range(NL):
        for b in range(a + 1, NL):
            if b in succ_sets[a] or a in succ_sets[b]:
                continue
            if succ_sets[a] & succ_sets[b]:
                lane_conf[(a, b)] = (lane_len[a], lane_len[b], 0.1)
                continue
            if pred_sets[a] & pred_sets[b] or not (is_junc[a] and is_junc[b]):
                continue
            hit = paths.first_crossing(cl[a], cl[b])
            if hit is not None:
                ta = _tangent_at(cl[a], hit[0])
                tb = _tangent_at(cl[b], hit[1])
                lane_conf[(a, b)] = (hit[0], hit[1], abs(ta[0] * tb[1] - ta[1] * tb[0]))
    walk_conf: dict[tuple[int, int], tuple[float, float, float]] = {}
    lo_l = np.array([c.min(0) for c in cl]).reshape(-1, 2)
    hi_l = np.array([c.max(0) for c in cl]).reshape(-1, 2)
    for w, wp in enumerate(walk_paths):
        wr = resample(wp, 1.0)
        lo_w, hi_w = wr.min(0), wr.max(0)
        for a in range(NL):
            if (lo_w > hi_l[a] + 1e-6).any() or (hi_w < lo_l[a] - 1e-6).any():
                continue  # bounding boxes apart: no crossing
            hit = paths.first_crossing(wr, cl[a])
            if hit is not None:
                ta, tb = _tangent_at(wr, hit[0]), _tangent_at(cl[a], hit[1])
                walk_conf[(w, a)] = (hit[0], hit[1], abs(ta[0] * tb[1] - ta[1] * tb[0]))

    conf_s = np.full((R, R), np.nan)
    conf_sin = np.ones((R, R))
    conf_yield = np.zeros((R, R), bool)
    conf_tie = np.zeros((R, R), bool)
    nv = len(vehicle_routes)
    for r in range(R):
        for q in range(r + 1, R):
            best = None
            if r < nv and q < nv:
                lr, lq = set(routes[r]), set(routes[q])
                for a in routes[r]:
                    ia = idx[a]
                    for b in routes[q]:
                        ib = idx[b]
                        if a == b or a in lq or b in lr:
                            continue
                        key = (min(ia, ib), max(ia, ib))
                        if key not in lane_conf:
                            continue
                        sa, sb, sn = lane_conf[key]
                        if ia > ib:
                            sa, sb = sb, sa
                        cand = (lane_start[r, ia] + sa, lane_start[q, ib] + sb, sn, ia, ib)
                        if best is None or cand[0] + cand[1] < best[0] + best[1]:
                            best = cand
            elif r < nv <= q:
                for a in routes[r]:
                    ia = idx[a]
                    hit = walk_conf.get((q - nv, ia))
                    if hit is not None:
                        cand = (lane_start[r, ia] + hit[1], hit[0], hit[2], ia, -1)
                        if best is None or cand[0] < best[0]:
                            best = cand
            if best is None:
                continue
            conf_s[r, q], conf_s[q, r] = best[0], best[1]
            conf_sin[r, q] = conf_sin[q, r] = best[2]
            ia, ib = best[3], best[4]
            if ib < 0:  # vehicle route r vs walk path q: the vehicle gives way
                conf_yield[r, q] = True
            else:
                ra, rb = tuple(rank[ia]), tuple(rank[ib])
                conf_yield[r, q] = ra > rb
                conf_yield[q, r] = rb > ra
                conf_tie[r, q] = conf_tie[q, r] = ra == rb

    # neighbours, lane changes, opposite lanes
    nb_offset = np.full((NL, 2), np.nan)
    nb_lane = np.full((NL, 2), -1, np.int64)
    mid = np.array([c[len(c) // 2] for c in cl])
    mid_t = np.array([_tangent_at(c, arc_length(c)[-1] / 2) for c in cl])
    for i, ln in enumerate(m.lanes):
        for side, nb in ((0, ln.left_neighbor), (1, ln.right_neighbor)):
            if nb is not None and nb in idx:
                e = mid[idx[nb]] - mid[i]
                nb_offset[i, side] = mid_t[i, 0] * e[1] - mid_t[i, 1] * e[0]
                nb_lane[i, side] = idx[nb]
    opp_offset = np.full(NL, np.nan)
    for i in range(NL):
        if is_junc[i]:
            continue
        e = mid - mid[i]
        lat = mid_t[i, 0] * e[:, 1] - mid_t[i, 1] * e[:, 0]
        lon = mid_t[i, 0] * e[:, 0] + mid_t[i, 1] * e[:, 1]
        opp = (mid_t @ mid_t[i] < -0.9) & (lat > 2.0) & (lat < 5.0) & (np.abs(lon) < 2.0)
        if opp.any():
            opp_offset[i] = lat[opp].min()
    route_sink = np.array([idx[lanes[-1]] if lanes else -1 for lanes in routes], np.int64)
    sinks = np.unique(route_sink[route_sink >= 0])
    G = len(sinks)
    route_goal = np.array([int(np.searchsorted(sinks, k)) if k >= 0 else -1
                           for k in route_sink], np.int64)
    lc_cost = np.full((G, NL), 99, np.int64)
    for g, sk in enumerate(sinks):
        lc_cost[g, sk] = 0
        for _ in range(NL):
            changed = False
            for i, ln in enumerate(m.lanes):
                c = min([lc_cost[g, j] for j in succ_sets[i]] + [lc_cost[g, i]])
                for nb in (ln.left_neighbor, ln.right_neighbor):
                    if nb is not None and nb in idx:
                        c = min(c, lc_cost[g, idx[nb]] + 1)
                if c < lc_cost[g, i]:
                    lc_cost[g, i] = c
                    changed = True
            if not changed:
                break
    lc_route = np.full((R, NL, 2, G + 1), -1, np.int64)
    by_lane: dict[int, list[int]] = {}
    for r, lanes in enumerate(routes):
        for lid in lanes:
            by_lane.setdefault(idx[lid], []).append(r)
    for r, lanes in enumerate(routes):
        for k, lid in enumerate(lanes):
            i = idx[lid]
            for side, nb in ((0, m.lanes[i].left_neighbor), (1, m.lanes[i].right_neighbor)):
                if nb is None or nb not in idx:
                    continue
                cands = by_lane.get(idx[nb], [])
                if not cands:
                    continue
                rest = set(lanes[k + 1:])
                for g in range(-1, G):
                    want = route_sink[r] if g < 0 else sinks[g]
                    lc_route[r, i, side, g + 1] = min(
                        cands, key=lambda q, want=want, rest=rest: (
                            route_sink[q] != want, -len(rest & set(routes[q])), q))
    junction_ahead = np.full((R, L), np.inf)
    for r in range(R):
        n = n_pts[r]
        h = length[r] / (n - 1)
        jl = lane_at[r, :n]
        isj = ((jl >= 0) & is_junc[np.maximum(jl, 0)]).tolist()
        nxt, h, ahead = np.inf, float(h), [0.0] * n
        for kk in range(n - 1, -1, -1):
            nxt = 0.0 if isj[kk] else nxt + h
            ahead[kk] = nxt
        junction_ahead[r, :n] = ahead
    lights = (np.stack([tl.states for tl in m.traffic_lights]).astype(np.int8)
              if m.traffic_lights else np.zeros((0, num_steps), np.int8))
    lights = np.where(lights == int(LightState.UNKNOWN), int(LightState.GREEN), lights)
    dead_end = np.array([bool(lanes) and _dead_end(m, idx, idx[lanes[-1]]) for lanes in routes],
                        bool)
    lane_dead_end = np.zeros(NL, bool)
    for i in range(NL):
        on = [r for r in by_lane.get(i, [])]
        lane_dead_end[i] = bool(on) and all(dead_end[r] for r in on)
    return ExpertWorld(
        map=m, routes=routes, is_walk=np.array([not lanes for lanes in routes], bool), pts=pts,
        tan=tan, length=length, n_pts=n_pts, vlim=vlim, vcurve=vcurve, lane_at=lane_at,
        lane_start=lane_start, stop_s=stop_s, stop_light=stop_light, stop_sign=stop_sign,
        conf_s=conf_s, conf_sin=conf_sin, conf_yield=conf_yield, conf_tie=conf_tie,
        nb_offset=nb_offset, nb_lane=nb_lane, lc_route=lc_route, lc_cost=lc_cost, sinks=sinks,
        route_sink=route_sink, route_goal=route_goal, opp_offset=opp_offset, lane_turn=turn,
        lane_is_junction=is_junc,
        junction_ahead=junction_ahead,
        dead_end=dead_end, lane_dead_end=lane_dead_end,
        light_states=lights.astype(np.int8), ds=ds)


def _dead_end(m: SceneMap, idx: dict[int, int], i: int) -> bool:
    """A sink lane whose neighbour lane continues (it ends beside the road, not at its edge)."""
    ln = m.lanes[i]
    if any(s in idx for s in ln.successors):
        return False
    nbs = [n for n in (ln.left_neighbor, ln.right_neighbor) if n is not None and n in idx]
    return any(any(s in idx for s in m.lanes[idx[n]].successors) for n in nbs)


def _merges(m: SceneMap, idx: dict[int, int], i: int) -> bool:
    """True when lane ``i``'s successor also has another predecessor (a merge taper)."""
    succ = [idx[s] for s in m.lanes[i].successors if s in idx]
    return any(len([p for p in m.lanes[s].predecessors if p in idx]) > 1 for s in succ)


def _lateral_shift(cl: np.ndarray) -> float:
    """Lateral displacement (m) of a lane's end relative to its start tangent."""
    t = paths.tangents(cl)[0]
    e = cl[-1] - cl[0]
    return float(abs(t[0] * e[1] - t[1] * e[0]))


def _tangent_at(pts: np.ndarray, s: float) -> np.ndarray:
    sl = arc_length(pts)
    k = int(np.clip(np.searchsorted(sl, s) - 1, 0, len(pts) - 2))
    d = pts[k + 1] - pts[k]
    return d / max(np.linalg.norm(d), 1e-12)
