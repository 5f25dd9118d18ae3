"""The privileged rule-based expert driver, as a free function over explicit state.

Every agent (the ego included) follows a *route* of an :class:`~maple.scene.world.ExpertWorld`
at arc length ``s`` with a lateral offset ``d`` (left positive). One call of
:func:`expert_step` advances all agents by ``DT`` at once, vectorized over agents in numpy (the
agents of several independent scenes too: ``ExpertParams.group``, :mod:`maple.scene.batch`):

1. **Perception** (privileged): every nearby agent is projected onto each agent's route
   (arc-length gap, lateral offset, heading and speed along the route), so that leaders are
   found along the path across successor lanes and into junctions, including agents that are
   changing lanes (their target lane counts) or crossing (their motion over the next 0.5-1 s
   counts).
2. **Car following**: IDM towards the desired speed (speed limit x category factor, anticipating
   curves and lower limits) behind the nearest leader.
3. **Traffic control**: stop before the stop line on red, and on yellow when a comfortable stop
   is possible (the decision is kept until green); at a stop sign come to a full stop, then go.
4. **Conflicts**: at junction crossings and merges (and crosswalks) the agent gives way by rule
   (turn and control rank; pedestrians have priority) or first-come-first-served on ties, using
   gap acceptance on arrival and clearing times; agents that cannot stop any more, scripted
   actors and emergency vehicles are always given way to.
5. **Decisions** every 0.5 s: MOBIL-like lane changes (incentive with politeness and a
   threshold, a safety check on the new follower, a bias towards the agent's goal and away from
   an emergency vehicle behind), and passing a stopped or slow obstacle with a lateral offset
   (into the opposite lane when it is free of oncoming traffic).
6. **Dynamics**: reaction lag and jerk limits on normal accelerations (emergency braking up to
   ``max_decel`` is immediate), then integration; lateral manoeuvres follow a quintic
   smoothstep over ``lc_duration``.

:func:`plan_trajectory` rolls the expert forward to plan one agent's future positions (the
privileged baseline planner); :func:`agent_poses` gives ``[x, y, yaw, speed, accel]`` per agent.
Scripted actors are driven through the state's ``v_cap`` / ``a_force`` controls and the
``ignore_*`` parameters.
"""

from __future__ import annotations

import numpy as np

from maple.geometry.planar import wrap_angle_half_open
from maple.scene import idm
from maple.scene.decisions import lane_change_decisions, overtake_decisions, time_to_cover
from maple.scene.expert_state import (
    FLOAT_FIELDS,
    ExpertParams,
    ExpertState,
    init_state,
    make_params,
    select_params,
    select_state,
)
from maple.scene.types import DT, LightState
from maple.scene.world import A_LAT_REF, ExpertWorld

__all__ = [
    "DECIDE_EVERY", "FLOAT_FIELDS", "ExpertParams", "ExpertState", "agent_poses",
    "desired_speed", "expert_step", "init_state", "localize", "make_params", "plan_trajectory",
    "poses_of", "route_frame",
]

DECIDE_EVERY = 5  # steps between lane-change / overtaking decisions (0.5 s)
STOP_GAP = 1.0  # m, IDM gap kept before stop lines and yield points
SIGN_STOP_TIME = 0.8  # s standing still (below SIGN_STOPPED) to clear a stop sign
SIGN_STOPPED = 0.1  # m/s: "standing still" at a stop sign (the simulator's and CARLA's 0.1 m/s)
WEAVE_WAVELENGTH = 60.0  # m, distance over which a distracted agent sways once
WEAVE_K = 2 * np.pi / WEAVE_WAVELENGTH
WALKER_LOOK = 30.0  # m, how far pedestrians look for agents ahead




# ------------------------------------------------------------------------------------------
# Geometry helpers


def route_frame(world: ExpertWorld, r: np.ndarray, s: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centerline point ``(N, 2)``, unit tangent ``(N, 2)`` and point index ``(N,)`` at arc
    lengths ``s`` on routes ``r`` (linear extrapolation beyond the ends)."""
    u = s * world.inv_h[r]
    k = np.minimum(np.maximum(u.astype(np.int64), 0), world.k_max[r])
    f = (u - k)[:, None]
    flat = r * world.stride + k
    # np.take: row gathers of (M, 2) tables are much faster than fancy indexing
    p0 = np.take(world.pts_flat, flat, axis=0)
    return (p0 + f * np.take(world.seg_flat, flat, axis=0), np.take(world.tan_flat, flat, axis=0),
            k)


def _smooth(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u = np.minimum(np.maximum(u, 0.0), 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2


def _lateral(state: ExpertState, params: ExpertParams) -> tuple[np.ndarray, np.ndarray]:
    """Lateral offset including the distracted weave ``(A,)`` and its actual rate ``(A,)``.

    The weave is a sway over the distance driven (wavelength ``WEAVE_WAVELENGTH``), so that a
    stopped agent does not move sideways."""
    ph = WEAVE_K * state.odo + params.wobble_phase
    return (state.d + params.weave * np.sin(ph),
            state.d_rate + params.weave * WEAVE_K * state.v * np.cos(ph))


def agent_poses(world: ExpertWorld, state: ExpertState, params: ExpertParams) -> np.ndarray:
    """World states ``(A, 5)`` ``[x, y, yaw, speed, accel]`` of all agents (inactive ones too)."""
    return poses_of(world, state.route, state.s, state.d, state.d_rate, state.odo, state.v,
                    state.a, params.weave, params.wobble_phase)


def poses_of(world: ExpertWorld, route, s, d, d_rate, odo, v, a, weave, phase) -> np.ndarray:
    """:func:`agent_poses` from logged state fields of any shape ``(N,)`` (``weave`` and
    ``phase`` broadcast against them): ``(N, 5)``."""
    c, t, _ = route_frame(world, route, s)
    ph = WEAVE_K * odo + phase
    d = d + weave * np.sin(ph)
    rate = d_rate + weave * WEAVE_K * v * np.cos(ph)
    xy = c + d[:, None] * np.stack([-t[:, 1], t[:, 0]], axis=1)
    yaw = np.arctan2(t[:, 1], t[:, 0]) + np.arctan2(rate, np.maximum(v, 2.0))
    yaw = wrap_angle_half_open(yaw)
    return np.stack([xy[:, 0], xy[:, 1], yaw, v, a], axis=1)


def desired_speed(world: ExpertWorld, state: ExpertState, params: ExpertParams,
                  k: np.ndarray) -> np.ndarray:
    """Desired speed ``(A,)`` at the agents' route points ``k``."""
    r = state.route
    v_lim = params.speed_factor * world.vlim[r, k]
    v_curve = world.vcurve[r, k] * np.sqrt(params.lateral_accel / A_LAT_REF)
    v0 = np.where(params.is_walker, params.speed_factor, np.minimum(v_lim, v_curve))
    v0 = v0 * (1 + params.speed_wobble * np.sin(2 * np.pi * state.t / 9.0 + params.wobble_phase))
    return np.maximum(np.minimum(v0, state.v_cap), 0.01)


# ------------------------------------------------------------------------------------------
# The step


def expert_step(world: ExpertWorld, state: ExpertState, params: ExpertParams, step: int,
                decide: bool = True) -> ExpertState:
    """Advances every active agent by one step of ``DT`` and returns the new state.

    ``step`` indexes ``world.light_states`` (clipped to its length); ``decide`` enables the
    lane-change / overtaking decisions (each agent decides every ``DECIDE_EVERY`` steps).
    The input state is not modified. Agents of different ``params.group`` (several scenes
    stepped at once, on a :func:`~maple.scene.stack.stack_worlds` world) never interact: each
    agent's result is the same as when its scene is stepped alone.
    """
    new = state.copy()
    act = np.flatnonzero(state.active & ~state.done)
    if len(act) == 0:
        new.t = state.t + DT
        return new
    P, grp = select_params(params, act)
    S = select_state(state, act)
    n = len(act)
    ar = np.arange(n)
    r, s, v = S.route, S.s, S.v
    c, tng, k = route_frame(world, r, s)
    d_eff, lat_rate = _lateral(S, P)
    nrm = np.stack([-tng[:, 1], tng[:, 0]], axis=1)
    xy = c + d_eff[:, None] * nrm
    yaw = np.arctan2(tng[:, 1], tng[:, 0]) + np.arctan2(lat_rate, np.maximum(v, 2.0))
    hdg = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    v0 = desired_speed(world, S, P, k)
    L, W = P.length, P.width
    front = s + L / 2

    # --- 1. perception: project neighbours onto each agent's route --------------------------
    # pairwise tables are (n, width): column c of row i is agent start[i] + c of i's group
    x, y = xy[:, 0], xy[:, 1]
    dx = grp.take(x) - x[:, None]
    dy = grp.take(y) - y[:, None]
    dist2 = dx * dx + dy * dy
    look = np.minimum(np.maximum(25.0 + 4.0 * v, 60.0), 100.0)  # fast followers count
    lane_k = world.lane_at[r, k]
    two_way = (P.can_overtake & (lane_k >= 0) & np.isfinite(world.opp_offset[lane_k])
               & ~np.isfinite(world.nb_offset[lane_k, 0]))
    look = np.where(two_way, 150.0, look)  # passing needs to see oncoming traffic far ahead
    look = np.where(P.is_walker, WALKER_LOOK, look)
    # agents held in place (parked, waiting for a script) perceive nothing: they cannot move
    held = (S.v_cap <= 0) & (v < 1e-3)
    look = np.where(held, 0.0, look)
    cand = grp.mask(dist2 < (look ** 2)[:, None])
    cand[ar, grp.diag] = False
    q = np.flatnonzero(cand)  # the pairs, as flat indices into the (n, width) tables
    ii = q // grp.width  # observer
    jl = q - ii * grp.width  # observed's column
    jj = jl + grp.start[ii]  # observed
    # one gather per side: observed j [x, y, hdg x, hdg y, L, W, v, lat_to - d, walker] and
    # observer i [s, tng x, tng y, W, walker, x, y]
    walker_f = P.is_walker.astype(float)
    Fj = np.take(np.stack([x, y, hdg[:, 0], hdg[:, 1], L, W, v, S.lat_to - S.d, walker_f],
                          axis=1), jj, axis=0)
    Fi = np.take(np.stack([s, tng[:, 0], tng[:, 1], W, walker_f, x, y], axis=1), ii, axis=0)
    ri, si = r[ii], Fi[:, 0]
    pjx, pjy = Fj[:, 0], Fj[:, 1]
    s_est = si + ((pjx - Fi[:, 5]) * Fi[:, 1] + (pjy - Fi[:, 6]) * Fi[:, 2])
    cc, tt, _ = route_frame(world, ri, s_est)
    corr = (pjx - cc[:, 0]) * tt[:, 0] + (pjy - cc[:, 1]) * tt[:, 1]
    s_est = s_est + corr
    bend = np.flatnonzero(np.abs(corr) > 1e-6)  # refine where the route bends
    if len(bend):
        cb, tb, _ = route_frame(world, ri[bend], s_est[bend])
        s_est[bend] += (pjx[bend] - cb[:, 0]) * tb[:, 0] + (pjy[bend] - cb[:, 1]) * tb[:, 1]
    cc, tt, _ = route_frame(world, ri, s_est)
    ex, ey = pjx - cc[:, 0], pjy - cc[:, 1]
    res = ex * tt[:, 0] + ey * tt[:, 1]
    lat = tt[:, 0] * ey - tt[:, 1] * ex
    ok = (np.abs(res) < 1.0) & (s_est > -5.0) & (s_est < world.length[ri] + 5.0)
    dsij = s_est + res - si
    hj_x, hj_y, L_j, W_j, v_j = Fj[:, 2], Fj[:, 3], Fj[:, 4], Fj[:, 5], Fj[:, 6]
    cosd = hj_x * tt[:, 0] + hj_y * tt[:, 1]
    sind = tt[:, 0] * hj_y - tt[:, 1] * hj_x
    acos, asin = np.abs(cosd), np.abs(sind)
    hl = 0.5 * (acos * L_j + asin * W_j)
    hw = 0.5 * (asin * L_j + acos * W_j)
    vlon = v_j * cosd
    lat_fut = lat + Fj[:, 7] * cosd
    lat_pred = lat + v_j * sind * (0.5 + 0.5 * Fj[:, 8])
    lo_j = np.minimum(np.minimum(lat, lat_fut), lat_pred) - hw
    hi_j = np.maximum(np.maximum(lat, lat_fut), lat_pred) + hw
    margin = 0.3 + 0.2 * np.maximum(Fj[:, 8], Fi[:, 4])
    half_i = Fi[:, 3] / 2 + margin

    def overlaps(center: np.ndarray) -> np.ndarray:
        return ok & (hi_j > center - half_i) & (lo_j < center + half_i)

    # while manoeuvring laterally, the footprint 0.5 s ahead counts (so a car pulling out from
    # behind an obstacle is not held by the obstacle it is steering away from)
    moving = S.lat_t < S.lat_T
    rate_t = np.where(moving, np.maximum(np.minimum(1.0, v / 2), 0.5), 0.0)
    q_pred, _ = _smooth((S.lat_t + 0.5 * rate_t) / S.lat_T)
    d_pred = np.where(moving, S.lat_from + (S.lat_to - S.lat_from) * q_pred, S.d)
    in_lane = overlaps(d_pred[ii]) | overlaps(S.lat_to[ii])
    lead_gap = np.where(in_lane & (dsij > 0), dsij - hl - L[ii] / 2, np.inf)
    G = np.full((n, grp.width), np.inf)
    G.ravel()[q] = lead_gap
    VL = np.zeros((n, grp.width))
    VL.ravel()[q] = vlon
    lead_c = np.argmin(G, axis=1)
    gap_l = G[ar, lead_c]
    v_l = VL[ar, lead_c]
    lead = lead_c + grp.start

    # --- 2/3. traffic control ---------------------------------------------------------------
    stop_s = world.stop_s[r]
    sl_idx = world.stop_light[r]
    sign = world.stop_sign[r]
    ahead = (stop_s > front[:, None] - 0.05) & ~(sign & (stop_s <= S.sign_cleared[:, None] + 0.01))
    dstop_all = np.where(ahead, stop_s - front[:, None], np.inf)
    m_first = np.argmin(dstop_all, axis=1)
    d_stop = dstop_all[ar, m_first]
    s_line = stop_s[ar, m_first]
    li = sl_idx[ar, m_first]
    is_sign = sign[ar, m_first] & np.isfinite(d_stop)
    has_light = (li >= 0) & np.isfinite(d_stop) & (world.light_states.shape[0] > 0)
    st_step = min(step, world.light_states.shape[1] - 1) if world.light_states.size else 0
    lstate = np.where(has_light, world.light_states[np.maximum(li, 0), st_step]
                      if world.light_states.size else int(LightState.GREEN), int(LightState.GREEN))
    red = lstate == int(LightState.RED)
    yellow = lstate == int(LightState.YELLOW)
    comfy = d_stop > v * v / (2 * np.maximum(P.comfort_decel, 3.0)) + 0.5
    must_light = has_light & ~P.ignore_lights & (red | (yellow & (S.light_stop | comfy)))
    must_sign = is_sign & ~P.ignore_signs
    at_line = must_sign & (d_stop < 3.0) & (v < SIGN_STOPPED)
    timer = np.where(at_line, S.stop_timer + DT, 0.0)
    cleared = at_line & (timer >= SIGN_STOP_TIME)
    must_sign = must_sign & ~cleared
    must_stop = must_light | must_sign
    stop_front = np.where(must_stop, s_line, np.inf)

    # --- 4. conflicts ------------------------------------------------------------------------
    # evaluated at 5 Hz (odd steps keep the yield points of the step before); only pairs both
    # of which are within reach of the conflict point (40 m + 5 s of travel), not past it yet
    if step % 2 == 1 or not world.has_conflicts:
        ci_ = np.zeros(0, np.int64)
        yield_front = S.yield_front.copy() if world.has_conflicts else np.full(n, np.inf)
    else:
        r_c = grp.take(r)
        CS = world.conf_s[r[:, None], r_c]
        reach = 40.0 + 5.0 * v
        rear = s - L / 2
        CT = world.conf_s[r_c, r[:, None]]  # (i, c): the conflict point on the column's route
        with np.errstate(invalid="ignore"):
            near = grp.mask((CS - front[:, None] < reach[:, None])
                            & (CT - grp.take(front) < grp.take(reach))
                            & (CS - rear[:, None] > -10.0) & (CT - grp.take(rear) > -10.0))
        ci_, cjl = np.nonzero(near)
        cj_ = cjl + grp.start[ci_]
        yield_front = np.full(n, np.inf)
    if len(ci_):
        a_, b_ = ci_, cj_
        c_i = CS[a_, cjl]
        c_j = world.conf_s[r[b_], r[a_]]
        sn = np.maximum(world.conf_sin[r[a_], r[b_]], 0.25)
        cs = np.sqrt(np.maximum(1 - sn * sn, 0.0))
        mg = np.where(P.is_walker[a_] | P.is_walker[b_], 1.2, 0.8)
        z_i = np.minimum(np.maximum((0.5 * W[b_] + mg + 0.5 * W[a_] * cs) / sn, 1.5), 10.0)
        z_j = np.minimum(np.maximum((0.5 * W[a_] + mg + 0.5 * W[b_] * cs) / sn, 1.5), 10.0)
        din_i = c_i - z_i - front[a_]
        din_j = c_j - z_j - front[b_]
        dout_i = c_i + z_i - (s[a_] - L[a_] / 2)
        dout_j = c_j + z_j - (s[b_] - L[b_] / 2)
        live = (dout_i > 0) & (dout_j > 0)
        in_i = (din_i <= 0) & live
        in_j = (din_j <= 0) & live
        t_in_i = time_to_cover(np.maximum(din_i, 0), v[a_], P.max_accel[a_], v0[a_])
        t_out_i = time_to_cover(np.maximum(dout_i, 0), v[a_], P.max_accel[a_], v0[a_])
        t_in_j = time_to_cover(np.maximum(din_j, 0), v[b_], P.max_accel[b_], v0[b_])
        t_out_j = time_to_cover(np.maximum(dout_j, 0), v[b_], P.max_accel[b_], v0[b_])
        can_stop_j = din_j > v[b_] ** 2 / (2 * P.max_decel[b_])
        j_stops = ((np.minimum(stop_front[b_], S.yield_front[b_]) <= c_j - z_j + 0.5)
                   & can_stop_j & ~in_j & ~P.ignore_yield[b_])
        t_in_j = np.where(j_stops, np.inf, t_in_j)
        g = P.critical_gap[a_]
        # i must be clear 1 s before j arrives (and never accepts a gap below its critical
        # gap), or arrive 1 s after j has left
        conflict = live & (t_in_i < t_out_j + 1.0) & (t_in_j < np.maximum(t_out_i + 1.0, g))
        can_stop_i = din_i > v[a_] ** 2 / (2 * P.max_decel[a_]) - 0.5
        committed_j = in_j | P.ignore_yield[b_] | (
            (din_j < v[b_] ** 2 / (2 * P.comfort_decel[b_])) & (v[b_] > 1.0) & ~j_stops)
        tie = world.conf_tie[r[a_], r[b_]]
        first = (t_in_j + 0.3 < t_in_i) | ((np.abs(t_in_j - t_in_i) <= 0.3) & (b_ < a_))
        prio_j = world.conf_yield[r[a_], r[b_]] | (tie & first)
        Y = (conflict & can_stop_i & ~in_i & ~P.ignore_yield[a_]
             & (committed_j | prio_j) & ~(j_stops & ~in_j))
        # both giving way to each other: the lower index goes
        Yd = np.zeros((n, grp.width), bool)
        Yd[a_, cjl] = Y
        Y = Y & ~(Y & Yd[b_, grp.diag[a_]] & (a_ < b_))
        target = np.where(Y, c_i - z_i, np.inf)
        np.minimum.at(yield_front, a_, target)

    # --- IDM combination ---------------------------------------------------------------------
    T, s0, am, bc = P.time_headway, P.min_gap, P.max_accel, P.comfort_decel
    ratio = v / v0
    a_free = np.where(ratio <= 1, am * (1 - ratio ** 4), -np.minimum(bc, am * (ratio ** 4 - 1)))
    # one IDM call for: the leader, the stop line, the yield point and a dead end
    gaps = np.stack([gap_l, np.where(must_stop, d_stop, np.inf), yield_front - front,
                     np.where(world.dead_end[r], world.length[r] - front, np.inf)])
    dvs = np.stack([v - v_l, v, v, v])
    s0s = np.stack([s0, np.full(n, STOP_GAP), np.full(n, STOP_GAP), np.full(n, STOP_GAP)])
    t_lead, t_stop, t_yield, t_end = idm.interaction(v, gaps, dvs, T, s0s, am, bc)
    t_lead = np.minimum(t_lead, t_end)
    a_cur = a_free + t_lead
    a_cmd = a_free + np.minimum(np.minimum(t_lead, t_stop), t_yield)
    a_cmd = np.where(np.isnan(S.a_force), a_cmd, np.minimum(a_cmd, S.a_force))

    # --- 5. decisions ------------------------------------------------------------------------
    lat_from, lat_to, lat_t, lat_T = S.lat_from, S.lat_to, S.lat_t, S.lat_T
    route_new, s_new_base, d_base = r.copy(), s.copy(), S.d.copy()
    lc_side, overtake, cooldown = S.lc_side.copy(), S.overtake.copy(), S.cooldown - DT
    if decide and step % DECIDE_EVERY == 0:
        idle = (lat_t >= lat_T) & (cooldown <= 0) & ~P.is_walker & (S.v_cap > 0)
        lane = world.lane_at[r, k]
        lc_go, side_go, off_go = lane_change_decisions(world, S, P, lane, idle & P.can_change_lanes
                                        & ~world.lane_is_junction[np.maximum(lane, 0)],
                                        ii, jj, q, dsij, hl, lo_j, hi_j, ok, vlon, a_cur,
                                        v0, grp)
        if lc_go.any():  # two agents changing into the same gap at once: the lower index goes
            both = lc_go[ii] & lc_go[jj] & ok & (jj < ii)
            tgt_j = lat + off_go[jj] * cosd
            clash = both & (np.abs(tgt_j - off_go[ii]) < 0.5 * (W[ii] + W[jj]) + 0.5) & (
                np.abs(dsij) < hl + L[ii] / 2 + 5.0 + 1.5 * np.abs(v[ii] - vlon))
            lc_go = lc_go.copy()
            lc_go[ii[clash]] = False
        if lc_go.any():
            w_ = np.flatnonzero(lc_go)
            sd = side_go[w_]
            nb = world.lc_target(r[w_], lane[w_], sd, P.goal[w_])
            good = nb >= 0
            w_, sd, nb = w_[good], sd[good], nb[good]
            nbl = world.nb_lane[lane[w_], sd]
            s_new = s[w_] - world.lane_start[r[w_], lane[w_]] + world.lane_start[nb, nbl]
            off = off_go[w_]
            route_new[w_] = nb
            s_new_base[w_] = s_new
            lat_from = lat_from.copy()
            lat_to = lat_to.copy()
            lat_t = lat_t.copy()
            lat_T = lat_T.copy()
            lat_from[w_] = S.d[w_] - off
            d_base[w_] = S.d[w_] - off
            lat_to[w_] = 0.0
            lat_t[w_] = 0.0
            lat_T[w_] = P.lc_duration[w_]
            lc_side[w_] = np.where(sd == 0, 1, -1)
            cooldown[w_] = 4.0
        idle = idle & ~lc_go
        lat_from, lat_to, lat_t, lat_T, overtake = overtake_decisions(
            world, S, P, lane, idle & P.can_overtake & P.passable[lead]
            & (world.junction_ahead[r, k] > 60.0), gap_l, v_l, v0, ii, jj, dsij, hl, lo_j,
            hi_j, ok, vlon, lat_from, lat_to, lat_t, lat_T, overtake, n)

    # --- 6. dynamics ---------------------------------------------------------------------------
    a_prev = S.a
    emergency = a_cmd < -bc
    lag = np.minimum(1.0, DT / np.maximum(P.reaction_time, DT))
    a_lag = a_prev + (a_cmd - a_prev) * lag
    a_lag = np.minimum(np.maximum(a_lag, a_prev - P.max_jerk * DT * 2), a_prev + P.max_jerk * DT)
    a_new = np.where(emergency, np.minimum(a_cmd, a_lag), a_lag)
    a_new = np.minimum(np.maximum(a_new, -P.max_decel), am * 1.2)
    v_next = v + a_new * DT
    stopped = v_next < 0
    travel = np.where(stopped, v * v / (2 * np.maximum(-a_new, 1e-6)),
                      v * DT + 0.5 * a_new * DT ** 2)
    v_next = np.maximum(v_next, 0.0)
    hold = (S.v_cap <= 0) & (v < 1e-3)
    v_next = np.where(hold, 0.0, v_next)
    travel = np.where(hold, 0.0, travel)
    # side guard: hold the lateral motion while it would sweep into an agent alongside
    rate_t = np.where(lat_t < lat_T, np.maximum(np.minimum(1.0, v / 2), 0.5), 1.0)
    q_now, dq_now = _smooth(lat_t / lat_T)
    # kinematic cap: lateral speed at most 0.4 v + 0.1 m/s (no sideways motion at standstill)
    lat_speed = np.abs(lat_to - lat_from) * np.maximum(dq_now, 0.2) / lat_T
    rate_t = np.minimum(rate_t, (0.4 * v + 0.1) / np.maximum(lat_speed, 1e-6))
    q_next, _ = _smooth((lat_t + 0.5 * rate_t) / lat_T)
    d_now = lat_from + (lat_to - lat_from) * q_now
    d_next = lat_from + (lat_to - lat_from) * q_next
    shift = np.abs(d_next - d_now) > 1e-3
    if shift.any():
        side = ok & shift[ii] & (np.abs(dsij) < hl + L[ii] / 2 + 1.0)
        tilt_i = np.abs(lat_rate[ii]) / np.maximum(v[ii], 2.0)
        tilt_j = np.abs(lat_rate[jj]) / np.maximum(v[jj], 2.0)
        half = (0.5 * (np.abs(sind) + tilt_j) * L[jj] + 0.5 * np.abs(cosd) * W[jj]
                + 0.5 * (W[ii] + tilt_i * L[ii]) + 0.3)
        lat_next = lat + lat_rate[jj] * 0.5 * cosd
        gap_next = np.abs(lat_next - d_next[ii])
        closing = gap_next < np.abs(lat - d_now[ii])
        blocked = np.zeros(n, bool)
        blocked[ii[side & closing & (gap_next < half)]] = True
        rate_t = np.where(blocked, 0.0, rate_t)
    lat_t = lat_t + DT * rate_t
    qn, _ = _smooth(lat_t / lat_T)
    d_new = lat_from + (lat_to - lat_from) * qn
    lc_side = np.where(lat_t >= lat_T, 0, lc_side).astype(np.int8)
    s_next = s_new_base + travel

    idx = act
    new.route[idx] = route_new
    new._packed()[:, idx] = np.stack([  # the float fields, in FLOAT_FIELDS order
        s_next, d_new, v_next, (v_next - v) / DT, lat_from, lat_to, lat_t, lat_T,
        np.where(cleared, s_line, S.sign_cleared), timer, cooldown, yield_front, S.v_cap,
        S.a_force, (d_new - d_base) / DT, S.odo + travel])
    new.lc_side[idx], new.overtake[idx] = lc_side, overtake
    new.light_stop[idx] = must_light
    new.done[idx] = (s_next > world.length[route_new] - 0.5) & ~world.dead_end[route_new]
    new.active[idx] = ~new.done[idx]
    new.t = state.t + DT
    return new


def plan_trajectory(world: ExpertWorld, state: ExpertState, params: ExpertParams, agent: int,
                    horizon_steps: int, step: int = 0) -> np.ndarray:
    """The expert's plan for ``agent``: positions ``(H, 2)`` over the next ``horizon_steps``.

    Rolls every agent forward with :func:`expert_step` from ``state`` (not modified), so the
    plan reacts to what the others will do under the expert; rows are the positions after
    steps ``1..H``. This is the privileged baseline planner of closed-loop evaluation.
    """
    out = np.zeros((horizon_steps, 2))
    st = state
    for h in range(horizon_steps):
        st = expert_step(world, st, params, step + h)
        out[h] = agent_poses(world, st, params)[agent, :2]
    return out


def localize(world: ExpertWorld, xy, yaw: float, vehicle: bool = True,
             max_dist: float = 3.0) -> tuple[int, float, float] | None:
    """The route, arc length and lateral offset best matching a pose ``xy`` (2,) / ``yaw``.

    Picks the nearest route point whose heading is within 60 degrees of ``yaw`` (vehicle
    routes, or walk paths when ``vehicle`` is False); None when nothing is within
    ``max_dist`` metres. Used to start the expert from a logged scene state.
    """
    xy = np.asarray(xy, float)
    cand = np.flatnonzero(world.is_walk != vehicle)
    best = None
    for r in cand:
        n = world.n_pts[r]
        p = world.pts[r, :n]
        t = world.tan[r, :n]
        d2 = ((p - xy) ** 2).sum(1)
        ok = (t @ np.array([np.cos(yaw), np.sin(yaw)])) > 0.5
        if not ok.any():
            continue
        d2 = np.where(ok, d2, np.inf)
        k = int(np.argmin(d2))
        if best is None or d2[k] < best[0]:
            e = xy - p[k]
            s = k / world.inv_h[r] + float(e @ t[k])
            lat = float(t[k, 0] * e[1] - t[k, 1] * e[0])
            best = (float(d2[k]), int(r), float(s), lat)
    if best is None or best[0] > max_dist ** 2:
        return None
    return best[1], best[2], best[3]
