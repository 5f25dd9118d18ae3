"""Several expert worlds as one, so that several scenes step through the expert together.

:func:`stack_worlds` concatenates the routes, lanes, sinks and traffic lights of worlds
``w_0 .. w_{K-1}`` into one :class:`StackedWorld`: world k's route ``r`` is route
``route_base[k] + r`` of the stack, its lane ``i`` lane ``lane_base[k] + i``, its sink ``g``
sink ``goal_base[k] + g``, its light ``l`` light ``light_base[k] + l``; every index stored in a
table is shifted the same way. Per-route tables ``(R, L)`` are padded along ``L`` with their last
column (the expert never reads past a route's last point); tables between two routes, two
lanes or a sink and a lane (``conf_*``, ``lane_start``, ``lc_cost``) are block diagonal, the
blocks between different worlds holding "no conflict" / "absent" values. Light states
``(NT, S)`` are padded along ``S`` with their last column, which keeps the expert's clipping of
the step to each world's own table. Every value the expert gathers is the one it gathers from
the world alone, so a scene stepped in a stack follows exactly the same trajectory.

The lane-change route table (``lc_route`` ``(R, NL, 2, G + 1)``) would be large as one block
diagonal array; it is kept flat per world and read through :meth:`StackedWorld.lc_target`.
"""

from __future__ import annotations

import numpy as np

from maple.scene.world import ExpertWorld

LC_NONE = -1


class StackedWorld(ExpertWorld):
    """An :class:`ExpertWorld` made of several (see the module docstring); ``map`` is None
    and ``lc_route`` empty (use :meth:`lc_target`). ``route_base`` / ``lane_base`` /
    ``goal_base`` / ``light_base`` ``(K,)`` are the first route / lane / sink / light of each
    part."""

    route_base: np.ndarray
    lane_base: np.ndarray
    goal_base: np.ndarray
    light_base: np.ndarray

    def lc_target(self, r, lane, side, goal):
        r = np.asarray(r)
        lane_l = np.asarray(lane) - self._lc_lane0[r]
        goal = np.asarray(goal)
        col = np.where(goal >= 0, goal - self._lc_goal0[r] + 1, 0)
        q = self._lc_flat[self._lc_off[r] + (lane_l * 2 + side) * self._lc_g1[r] + col]
        return np.where(q >= 0, q + self._lc_route0[r], LC_NONE)

    def with_lights(self, states: np.ndarray) -> ExpertWorld:
        raise NotImplementedError("set the parts' lights before stacking them")


def _pad_cols(a: np.ndarray, width: int) -> np.ndarray:
    """``a`` ``(R, L, ...)`` padded to ``(R, width, ...)`` with its last column."""
    if a.shape[1] == width:
        return a
    pad = [(0, 0), (0, width - a.shape[1])] + [(0, 0)] * (a.ndim - 2)
    return np.pad(a, pad, mode="edge")


def _shift(a: np.ndarray, base: int) -> np.ndarray:
    """Indices ``a`` shifted by ``base`` where they are >= 0 (negative: none)."""
    return np.where(a >= 0, a + base, a)


def _block(tables: list[np.ndarray], fill, dtype) -> np.ndarray:
    """The block diagonal ``(sum rows, sum cols)`` of 2-D ``tables``, ``fill`` elsewhere."""
    rows = sum(t.shape[0] for t in tables)
    cols = sum(t.shape[1] for t in tables)
    out = np.full((rows, cols), fill, dtype)
    r0 = c0 = 0
    for t in tables:
        out[r0:r0 + t.shape[0], c0:c0 + t.shape[1]] = t
        r0 += t.shape[0]
        c0 += t.shape[1]
    return out


def _bases(sizes: list[int]) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)


def stack_worlds(worlds: list[ExpertWorld]) -> StackedWorld:
    """One :class:`StackedWorld` of ``worlds`` (all with the same ``ds``)."""
    if len({w.ds for w in worlds}) != 1:
        raise ValueError("stacked worlds must share their resampling step")
    R = [w.num_routes for w in worlds]
    NL = [len(w.nb_lane) for w in worlds]
    G = [len(w.sinks) for w in worlds]
    NT = [w.light_states.shape[0] for w in worlds]
    rb, lb, gb, tb = _bases(R), _bases(NL), _bases(G), _bases(NT)
    width = max(w.pts.shape[1] for w in worlds)
    steps = max(w.light_states.shape[1] for w in worlds)
    M = max(w.stop_s.shape[1] for w in worlds)
    ks = range(len(worlds))

    def cat(name: str, pad: bool = False, shift: np.ndarray | None = None) -> np.ndarray:
        parts = [getattr(w, name) for w in worlds]
        if pad:
            parts = [_pad_cols(p, width) for p in parts]
        if shift is not None:
            parts = [_shift(p, int(shift[k])) for k, p in zip(ks, parts, strict=True)]
        return np.concatenate(parts)

    def stops(name: str, fill) -> np.ndarray:
        parts = [getattr(w, name) for w in worlds]
        parts = [np.concatenate([p, np.full((len(p), M - p.shape[1]), fill, p.dtype)], axis=1)
                 for p in parts]
        return np.concatenate(parts)

    lights = np.concatenate([_pad_cols(w.light_states, steps) if len(w.light_states)
                             else np.zeros((0, steps), np.int8) for w in worlds])
    stop_light = np.concatenate([_shift(p, int(tb[k])) for k, p in
                                 zip(ks, np.split(stops("stop_light", -1), np.cumsum(R)[:-1]),
                                     strict=True)])
    sw = StackedWorld(
        map=None, routes=[r for w in worlds for r in w.routes], is_walk=cat("is_walk"),
        pts=cat("pts", True), tan=cat("tan", True), length=cat("length"), n_pts=cat("n_pts"),
        vlim=cat("vlim", True), vcurve=cat("vcurve", True), lane_at=cat("lane_at", True, lb),
        lane_start=_block([w.lane_start for w in worlds], np.nan, float),
        stop_s=stops("stop_s", np.inf), stop_light=stop_light, stop_sign=stops("stop_sign", False),
        conf_s=_block([w.conf_s for w in worlds], np.nan, float),
        conf_sin=_block([w.conf_sin for w in worlds], 1.0, float),
        conf_yield=_block([w.conf_yield for w in worlds], False, bool),
        conf_tie=_block([w.conf_tie for w in worlds], False, bool),
        nb_offset=cat("nb_offset"), nb_lane=cat("nb_lane", shift=lb),
        lc_route=np.full((0, 0, 2, 1), LC_NONE, np.int64),
        lc_cost=_block([w.lc_cost for w in worlds], 99, np.int64),
        sinks=cat("sinks", shift=lb), route_sink=cat("route_sink", shift=lb),
        route_goal=cat("route_goal", shift=gb), opp_offset=cat("opp_offset"),
        lane_turn=cat("lane_turn"), lane_is_junction=cat("lane_is_junction"),
        junction_ahead=cat("junction_ahead", True), dead_end=cat("dead_end"),
        lane_dead_end=cat("lane_dead_end"), light_states=lights.astype(np.int8),
        ds=worlds[0].ds)
    sw.route_base, sw.lane_base, sw.goal_base, sw.light_base = rb, lb, gb, tb
    # the lane-change table, flat per world: entry (r, lane, side, col) of world k is at
    # off_k + ((r * NL_k + lane) * 2 + side) * (G_k + 1) + col
    flat = [w.lc_route.ravel() for w in worlds]
    off = _bases([len(f) for f in flat])
    per_route = np.repeat(np.arange(len(worlds)), R)
    local_r = np.arange(sum(R)) - rb[per_route]
    g1 = np.array([g + 1 for g in G], np.int64)[per_route]
    sw._lc_flat = np.concatenate(flat)
    sw._lc_off = off[per_route] + local_r * np.array(NL, np.int64)[per_route] * 2 * g1
    sw._lc_g1 = g1
    sw._lc_lane0 = lb[per_route]
    sw._lc_goal0 = gb[per_route]
    sw._lc_route0 = rb[per_route]
    return sw
