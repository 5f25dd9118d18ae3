"""Other agents of the closed-loop simulator: replay, or their logged paths driven with IDM
braking for whatever is ahead (``"reactive"``, the simulated ego included)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple.eval.simconfig import REPLAYED, AgentMode, SimConfig
from maple.geometry.planar import arc_length, dedup, interp_rows, resample, wrap_angle
from maple.scene import idm
from maple.scene.types import DT, Scene


@dataclass
class AgentPaths:
    """Logged paths of all agents, arc-length parametrised and padded: ``pts`` (A, P, 2) at
    about 1 m spacing, ``cum`` (A, P) arc length, ``heading`` (A, P); ``s_log``, ``v_log``,
    ``a_log`` (A, S) logged arc length / its rate / its acceleration per step (extrapolated
    past the last valid step at the final speed); ``first`` / ``last`` (A,) valid span;
    ``reactive`` (A,) which agents the IDM drives; ``yaw_cum`` / ``yaw`` (A, Q) the logged yaw
    by arc length at each valid logged step (rows padded by repeating their last entry);
    ``spacing`` (A,) the mean spacing of each path's points (m)."""

    pts: np.ndarray
    cum: np.ndarray
    heading: np.ndarray
    s_log: np.ndarray
    v_log: np.ndarray
    a_log: np.ndarray
    first: np.ndarray
    last: np.ndarray
    reactive: np.ndarray
    yaw_cum: np.ndarray
    yaw: np.ndarray
    spacing: np.ndarray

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
            p = dedup(raw)
            paths.append(resample(p, 1.0) if arc_length(p)[-1] > 1.0 else p)
        P = max(len(p) for p in paths)
        pts = np.stack([np.concatenate([p, np.repeat(p[-1:], P - len(p), 0)]) for p in paths])
        cum = np.stack([np.concatenate([arc_length(p), np.full(P - len(p), arc_length(p)[-1])])
                        for p in paths])
        d = np.diff(pts, axis=1)
        heading = np.arctan2(d[..., 1], d[..., 0])
        heading = np.concatenate([heading, heading[:, -1:]], 1)
        v_log = _span_rate(s_log, first, last)
        for i in range(A):  # keep the final speed past the last valid step
            if 0 <= last[i] < S - 1:
                v_end = v_log[i, max(last[i] - 1, 0)]
                v_log[i, last[i] + 1:] = v_end
                s_log[i, last[i] + 1:] = s_log[i, last[i]] + v_end * DT * np.arange(
                    1, S - last[i])
        # v_log is defined from the first valid step on (extrapolated past the last)
        a_log = _span_rate(v_log, first, np.where(last >= 0, S - 1, -1))
        reactive = np.zeros(A, bool)
        if mode == "reactive":
            reactive = ~np.isin(ag.types, REPLAYED)
            reactive[scene.ego_index] = False
        yc, yw = _pad_rows(yc), _pad_rows(yw)
        spacing = np.maximum(cum[:, -1] / np.maximum((cum < cum[:, -1:]).sum(1), 1), 1e-3)
        return AgentPaths(pts, cum, heading, s_log, v_log, a_log, first, last, reactive, yc, yw,
                          spacing)

    def poses(self, idx: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, yaw)`` (N,) of agents ``idx`` (N,) at arc lengths ``s`` (N,) along their
        paths (yaw wrapped to (-pi, pi])."""
        xy = interp_rows(s, self.cum[idx], self.pts[idx])
        yaw = interp_rows(s, self.yaw_cum[idx], self.yaw[idx])
        return xy[:, 0], xy[:, 1], wrap_angle(yaw)


def _span_rate(x: np.ndarray, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Rate of change per second of ``x`` (A, S) over each row's valid span ``first..last``:
    central differences inside the span, one-sided ones at its ends. (``np.gradient`` over the
    whole row would take a central difference against the padding at a span's first and last
    step: an agent that appears during the log would start at half its speed.) Outside the
    span: ``np.gradient`` of the padding (0 where it is constant)."""
    A, S = x.shape
    if S < 2:
        return np.zeros((A, S))
    g = np.gradient(x, DT, axis=1)
    rows = np.flatnonzero((last > first) & (first >= 0))
    f, la = first[rows], last[rows]
    g[rows, f] = (x[rows, f + 1] - x[rows, f]) / DT
    g[rows, la] = (x[rows, la] - x[rows, la - 1]) / DT
    one = np.flatnonzero((last == first) & (first >= 0))
    g[one, first[one]] = 0.0  # a single valid step: no rate to measure
    return g


def _pad_rows(rows: list[np.ndarray]) -> np.ndarray:
    """1-D arrays -> (len(rows), max length), each row padded by repeating its last value."""
    n = max(len(r) for r in rows)
    return np.stack([np.concatenate([r, np.full(n - len(r), r[-1])]) for r in rows])


def _idm_interaction(v, v_lead, gap, cfg: SimConfig):
    """IDM interaction acceleration ``a (1 - (s*/gap)^2)`` (broadcasting)."""
    a, b = cfg.agent_accel, cfg.agent_decel
    s_star = idm.desired_gap(v, v - v_lead, cfg.agent_time_headway, cfg.agent_min_gap, a, b)
    return a * (1.0 - (s_star / np.maximum(gap, 0.05)) ** 2)


DENSE_PAIRS = 40_000
"""Above this many (reactive agent, agent) pairs a step finds the pairs near each path window
with a k-d tree instead of testing them all."""


def _window_pairs(lo: np.ndarray, hi: np.ndarray, pos: np.ndarray, valid: np.ndarray,
                  r: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ri, ai)`` (N,): every pair of reactive agent row ``ri`` (into ``r``) and valid other
    agent ``ai`` whose position ``pos[ai]`` lies in the box ``lo[ri]..hi[ri]`` (R, 2) widened
    by the pair's reach ``(width[r[ri]] + width[ai]) / 2 + 0.3``; sorted by (ri, ai)."""
    R, A = len(r), len(pos)
    if R * A <= DENSE_PAIRS:
        reach = (width[r, None] + width[None]) / 2 + 0.3  # (R, A)
        near = ((pos[None] >= lo[:, None] - reach[..., None])
                & (pos[None] <= hi[:, None] + reach[..., None])).all(-1)
        near &= valid[None]
        near[np.arange(R), r] = False
        return np.nonzero(near)
    from scipy.spatial import cKDTree

    cand = np.flatnonzero(valid)
    if len(cand) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tree = cKDTree(pos[cand])
    # a ball around each box holding the box widened by the widest reach: a superset
    wide = (width[r] + width[cand].max()) / 2 + 0.3  # (R,)
    centre = (lo + hi) / 2
    radius = np.hypot(*((hi - lo) / 2 + wide[:, None]).T) + 1e-6
    hits = tree.query_ball_point(centre, radius, return_sorted=True)
    counts = np.fromiter((len(h) for h in hits), np.int64, R)
    ri = np.repeat(np.arange(R), counts)
    ai = cand[np.concatenate([np.asarray(h, np.int64) for h in hits])] if counts.sum() \
        else np.zeros(0, np.int64)
    reach = (width[r[ri]] + width[ai]) / 2 + 0.3
    keep = ((pos[ai] >= lo[ri] - reach[:, None]) & (pos[ai] <= hi[ri] + reach[:, None])).all(-1)
    keep &= ai != r[ri]
    return ri[keep], ai[keep]


def _leader_accel(paths: AgentPaths, ag, r: np.ndarray, kk: np.ndarray, cur: np.ndarray,
                  cur_valid: np.ndarray, s: np.ndarray, v: np.ndarray, cfg: SimConfig
                  ) -> np.ndarray:
    """The IDM interaction acceleration (R,) of reactive agents ``r`` with the most limiting
    agent whose box centre lies on their path window ``kk`` (R, K) of point indices ahead
    (``inf`` where none): an agent is on the path when its distance to the window's nearest
    point is below half the two widths + 0.3 m and that point is ahead of the agent.

    Distances are computed only for the (agent, other) pairs whose other lies in the window's
    bounding box widened by that threshold (+1 m): no pair outside can be on the path. Those
    pairs come from :func:`_window_pairs` (a dense test for small scenes, a k-d tree over the
    agents beyond :data:`DENSE_PAIRS`: the same pairs, near-linear in the number of agents)."""
    win = paths.pts[r[:, None], kk]  # (R, K, 2)
    pos = cur[:, :2]
    lo, hi = win.min(1) - 1.0, win.max(1) + 1.0  # (R, 2)
    ri, ai = _window_pairs(lo, hi, pos, cur_valid, r, ag.width)
    a_int = np.full(len(r), np.inf)
    if len(ri) == 0:
        return a_int
    reach_p = (ag.width[r[ri]] + ag.width[ai]) / 2 + 0.3  # (N,)
    d = np.linalg.norm(win[ri] - pos[ai, None], axis=-1)  # (N, K)
    kmin = d.argmin(-1)
    n = np.arange(len(ri))
    dmin = d[n, kmin]
    agent = r[ri]
    k = kk[ri, kmin]
    arc, head = paths.cum[agent, k], paths.heading[agent, k]
    on = (dmin < reach_p) & (arc > s[agent] + 0.1)
    if not on.any():
        return a_int
    gap = arc - s[agent] - (ag.length[agent] + ag.length[ai]) / 2
    v_lead = np.maximum(cur[ai, 3] * np.cos(cur[ai, 2] - head), 0.0)
    acc = _idm_interaction(v[agent], v_lead, gap, cfg)
    np.minimum.at(a_int, ri[on], acc[on])
    return a_int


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
        k0 = np.floor(s[r] / paths.spacing[r]).astype(int)
        K = int(cfg.agent_look) + 1
        kk = np.minimum(k0[:, None] + np.arange(K)[None], paths.pts.shape[1] - 1)  # (R, K)
        a_int = _leader_accel(paths, ag, r, kk, cur, cur_valid, s, v, cfg)
        # log tracking: the logged speed, plus a bounded catch-up towards the logged position
        ls, lv, la = paths.s_log[r, step], paths.v_log[r, step], paths.a_log[r, step]
        v_ref = np.maximum(lv + np.clip(0.5 * (ls - s[r]), -10.0, cfg.agent_catch_up), 0.0)
        a_track = la + 1.5 * (v_ref - v[r])
        acc = np.clip(np.minimum(a_track, a_int), -cfg.max_decel, cfg.max_accel)
        v1 = np.maximum(v[r] + acc * DT, 0.0)
        s[r] = np.minimum(s[r] + 0.5 * (v[r] + v1) * DT, paths.cum[r, -1])
        nxt[r, 0], nxt[r, 1], nxt[r, 2] = paths.poses(r, s[r])
        nxt[r, 3], nxt[r, 4] = v1, (v1 - v[r]) / DT
        v[r] = v1
        done = (step + 1 > paths.last[r]) & (s[r] >= paths.cum[r, -1] - 0.3)
        nval[r] = ~done
    # reactive agents appearing at their first logged step start from the log
    born = np.flatnonzero(paths.reactive & ~cur_valid & (paths.first == step + 1))
    for i in born:
        s[i], v[i] = paths.s_log[i, step + 1], paths.v_log[i, step + 1]
        nxt[i], nval[i] = ag.states[i, step + 1], True
    return nxt, nval
