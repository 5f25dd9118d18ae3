"""Tactical decisions of the expert: MOBIL-like lane changes and passing obstacles.

Both functions work on the sparse neighbour pairs that :func:`maple.scene.expert.expert_step`
builds each step (``ii`` observer, ``jj`` observed, all ``(P,)``; ``q`` the pair's flat index
into the step's ``(n, width)`` pairwise tables, see :class:`~maple.scene.expert_state.Groups`):
``dsij`` arc-length offset of j along i's route, ``hl`` j's half extent along the route,
``lo_j`` / ``hi_j`` the lateral span j occupies now or soon, ``ok`` whether the projection is
valid, ``vlon`` j's speed along i's route. Agent arrays are ``(n,)`` over the active agents.
"""

from __future__ import annotations

import numpy as np

from maple.scene import idm


def time_to_cover(dist, v, a, vmax):
    """Time (s) to travel ``dist`` >= 0 from speed ``v`` accelerating at ``a`` up to ``vmax``."""
    vmax = np.maximum(vmax, np.maximum(v, 0.5))
    t1 = (vmax - v) / a
    d1 = v * t1 + 0.5 * a * t1 * t1
    t_acc = (-v + np.sqrt(v * v + 2 * a * dist)) / a
    return np.where(dist <= d1, t_acc, t1 + (dist - d1) / vmax)


def _nearest(grp, q, val, mask):
    """Per observer ``(n,)``: the smallest ``val`` over pairs in ``mask``, its observed agent
    and that agent's column (the first column of the observer's group when there is none)."""
    n = len(grp.start)
    D = np.full((n, grp.width), np.inf)
    D.ravel()[q[mask]] = val[mask]
    c = np.argmin(D, axis=1)
    return D[np.arange(n), c], c + grp.start, c


def lane_change_decisions(world, S, P, lane, cand, ii, jj, q, dsij, hl, lo_j, hi_j, ok, vlon,
                          a_cur, v0, grp):
    """MOBIL: returns ``go`` (n,) bool, ``side`` (n,) 0 left / 1 right, ``offset`` (n,) m.

    Incentive ``a_new - a_cur + p (a_follower_new - a_follower_now)`` must exceed the agent's
    threshold; safety: gaps of at least 1 m to the new leader and follower, and the new
    follower brakes at most ``min(3, 1.5 b_comf)``. Biases: for agents with a goal, +2 towards
    it (fewer lane changes to reach it), forbidden away from it; +3 to leave the lane of an
    emergency vehicle
    close behind.
    """
    n = len(grp.start)
    best = np.full(n, -np.inf)
    side = np.zeros(n, np.int64)
    offs = np.zeros(n)
    if not cand.any():
        return np.zeros(n, bool), side, offs
    L, W = P.length, P.width
    lane_ok = np.maximum(lane, 0)
    goal = np.where(P.goal >= 0, P.goal, world.route_goal[S.route])
    cost_now = world.lc_cost[np.maximum(goal, 0), lane_ok]
    own = ok & (hi_j > S.d[ii] - W[ii] / 2 - 0.3) & (lo_j < S.d[ii] + W[ii] / 2 + 0.3)
    ev_mask = own & P.is_emergency[jj] & (dsij < 0) & (dsij > -80.0)
    ev_behind = np.zeros(n, bool)
    ev_behind[ii[ev_mask]] = True
    for sd in (0, 1):
        o = world.nb_offset[lane_ok, sd]
        valid = (cand & (lane >= 0) & np.isfinite(o)
                 & ~world.lane_dead_end[np.maximum(world.nb_lane[lane_ok, sd], 0)])
        if not valid.any():
            continue
        o = np.where(valid, o, 0.0)
        half = W[ii] / 2 + 0.3
        ov = ok & valid[ii] & (hi_j > o[ii] - half) & (lo_j < o[ii] + half)
        ga, _, ca = _nearest(grp, q, dsij - hl - L[ii] / 2, ov & (dsij > 0))
        gb, jb, _ = _nearest(grp, q, -dsij - hl - L[ii] / 2, ov & (dsij <= 0))
        VL = np.zeros((n, grp.width))
        VL.ravel()[q] = vlon
        v_a = VL[np.arange(n), ca]
        a_new = idm.acceleration(S.v, v0, ga, S.v - v_a, P.time_headway, P.min_gap, P.max_accel,
                     P.comfort_decel)
        has_f = np.isfinite(gb)
        vf = S.v[jb]
        a_f_new = idm.acceleration(vf, v0[jb], gb, vf - S.v, P.time_headway[jb], P.min_gap[jb],
                       P.max_accel[jb], P.comfort_decel[jb])
        a_f_now = S.a[jb]
        safe = ((ga > 1.0) & (gb > 1.0)
                & (~has_f | (a_f_new > -np.minimum(3.0, 1.5 * P.comfort_decel[jb])))
                & (a_new > -P.comfort_decel))
        gain = a_new - a_cur + np.where(has_f, P.politeness * (a_f_new - a_f_now), 0.0)
        nb = world.nb_lane[lane_ok, sd]
        cost_nb = world.lc_cost[np.maximum(goal, 0), np.maximum(nb, 0)]
        bias = np.where(cost_nb < cost_now, 2.0, np.where(cost_nb > cost_now, -np.inf, 0.0))
        bias = np.where(P.goal >= 0, bias, 0.0)
        bias = bias + np.where(ev_behind, 3.0, 0.0)
        score = np.where(valid & safe, gain + bias - P.lc_threshold, -np.inf)
        better = score > best
        best = np.where(better, score, best)
        side = np.where(better, sd, side)
        offs = np.where(better, o, offs)
    return best > 0, side, offs


def overtake_decisions(world, S, P, lane, cand, gap_l, v_l, v0, ii, jj, dsij, hl, lo_j, hi_j,
                       ok, vlon, lat_from, lat_to, lat_t, lat_T, overtake, n):
    """Start or end passing a stopped or slow obstacle ahead with a lateral offset.

    Candidates (``cand``) are agents behind a ``passable`` leader (parked or crashed vehicles,
    cyclists) away from junctions. Starts when the leader is within 40 m and slower than
    ``max(1, 0.5 v0)``, there is no
    same-direction lane on the left, the needed offset fits (up to the opposite lane, or within
    the own lane when there is none) and the passing band is free: oncoming traffic must stay
    beyond the passing distance plus what it covers meanwhile (+10 m). Returns to the lane
    centre once the original lane is free from just behind to 20 m ahead. Returns the updated
    ``lat_from, lat_to, lat_t, lat_T, overtake``.
    """
    L, W = P.length, P.width
    lane_ok = np.maximum(lane, 0)
    lat_from, lat_to = lat_from.copy(), lat_to.copy()
    lat_t, lat_T, overtake = lat_t.copy(), lat_T.copy(), overtake.copy()
    # end of a pass
    back = cand & overtake
    if back.any():
        band = ok & (hi_j > -W[ii] / 2 - 0.3) & (lo_j < W[ii] / 2 + 0.3)
        near = band & (dsij > -(L[ii] / 2 + hl + 3.0)) & (dsij < 20.0 + hl)
        blocked = np.zeros(n, bool)
        blocked[ii[near & back[ii]]] = True
        go_back = back & ~blocked
        lat_from = np.where(go_back, S.d, lat_from)
        lat_to = np.where(go_back, 0.0, lat_to)
        lat_T = np.where(go_back, np.minimum(np.maximum(P.lc_duration * 0.8, 2.0), 4.0), lat_T)
        lat_t = np.where(go_back, 0.0, lat_t)
        overtake = overtake & ~go_back
    start = (cand & ~overtake & (gap_l < 40.0) & (v_l < np.maximum(1.0, 0.5 * v0))
             & (lane >= 0) & ~np.isfinite(world.nb_offset[lane_ok, 0]))
    if not start.any():
        return lat_from, lat_to, lat_t, lat_T, overtake
    own = ok & (hi_j > S.d[ii] - W[ii] / 2 - 0.3) & (lo_j < S.d[ii] + W[ii] / 2 + 0.3)
    obst = own & start[ii] & (dsij > 0) & P.passable[jj] & (
        vlon < np.maximum(1.0, 0.5 * v0[ii])) & (
        dsij - hl - L[ii] / 2 < gap_l[ii] + 30.0)
    block_end = np.full(n, -np.inf)
    left_edge = np.full(n, -np.inf)
    np.maximum.at(block_end, ii[obst], (dsij + hl)[obst])
    np.maximum.at(left_edge, ii[obst], hi_j[obst])
    d_pass = left_edge + W / 2 + 0.8
    opp = world.opp_offset[lane_ok]
    limit = np.where(np.isfinite(opp), opp + 0.5, 1.75 - W / 2 + 0.6)
    start &= np.isfinite(block_end) & (d_pass <= limit)
    if not start.any():
        return lat_from, lat_to, lat_t, lat_T, overtake
    d_need = block_end + L / 2 + 8.0
    t_need = time_to_cover(np.maximum(d_need, 0.0), S.v, P.max_accel, v0) + 1.0
    band = (ok & start[ii] & (hi_j > d_pass[ii] - W[ii] / 2 - 0.5)
            & (lo_j < d_pass[ii] + W[ii] / 2 + 0.5))
    oncoming = (band & (vlon < -0.5) & (dsij + hl > -L[ii] / 2)
                & (dsij - hl < d_need[ii] + np.abs(vlon) * t_need[ii] + 10.0))
    other = band & (vlon >= -0.5) & (dsij > -15.0) & (dsij < d_need[ii] + 10.0)
    blocked = np.zeros(n, bool)
    blocked[ii[oncoming | other]] = True
    go = start & ~blocked
    lat_from = np.where(go, S.d, lat_from)
    lat_to = np.where(go, d_pass, lat_to)
    lat_t = np.where(go, 0.0, lat_t)
    lat_T = np.where(go, np.minimum(np.maximum(P.lc_duration * 0.8, 2.0), 4.0), lat_T)
    overtake = overtake | go
    return lat_from, lat_to, lat_t, lat_T, overtake
