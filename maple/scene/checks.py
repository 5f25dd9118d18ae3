"""Sanity counts over a scene's logs: collisions, red-light runs, stop-sign violations.

Works on any :class:`~maple.scene.types.Scene` (numpy only):

- ``collisions``: agent pairs whose oriented boxes (real sizes) overlap at some step where both
  are valid (separating axis theorem, a 1 cm tolerance), counted once per pair;
- ``red_light_runs``: a vehicle's front crossing the stop line of a lane it drives on while that
  lane's light is red (agents whose id starts with ``actor_`` are scripted and skipped);
- ``stop_sign_violations``: a vehicle crossing a stop-sign line without having slowed below
  0.5 m/s within the 8 m before it.
"""

from __future__ import annotations

import numpy as np

from maple.geometry.planar import box_corners, lane_controls
from maple.scene.types import AgentType, LightState, Scene

SCRIPTED_PREFIX = "actor_"


def boxes_overlap(a: np.ndarray, b: np.ndarray, tol: float = 0.01) -> np.ndarray:
    """Whether corner sets ``a`` and ``b`` ``(..., 4, 2)`` overlap by more than ``tol`` m."""
    out = np.ones(a.shape[:-2], bool)
    for poly in (a, b):
        for e in range(2):
            edge = poly[..., e + 1, :] - poly[..., e, :]
            n = np.stack([-edge[..., 1], edge[..., 0]], -1)
            n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
            pa = (a * n[..., None, :]).sum(-1)
            pb = (b * n[..., None, :]).sum(-1)
            sep = np.minimum(pa.max(-1) - pb.min(-1), pb.max(-1) - pa.min(-1))
            out &= sep > tol
    return out


def collision_pairs(scene: Scene, agents=None) -> list[tuple[int, int, int]]:
    """``(i, j, first_step)`` for every pair of agents whose boxes overlap (``agents``: only
    the pairs with one of these agent indices, ``i`` being it)."""
    ag = scene.agents
    st, val = ag.states, ag.valid
    A = ag.num_agents
    diag = np.hypot(ag.length, ag.width)
    out = []
    rows = range(A - 1) if agents is None else [int(a) for a in agents]
    for i in rows:
        j = np.arange(i + 1, A) if agents is None else np.delete(np.arange(A), i)
        if len(j) == 0:
            continue
        both = val[i][None, :] & val[j]  # (J, S)
        d = np.hypot(st[j, :, 0] - st[i, None, :, 0], st[j, :, 1] - st[i, None, :, 1])
        close = both & (d < (diag[i] + diag[j])[:, None] / 2)
        if not close.any():
            continue
        jj, tt = np.nonzero(close)
        ca = box_corners(st[i, tt, 0], st[i, tt, 1], st[i, tt, 2], ag.length[i], ag.width[i])
        jb = j[jj]
        cb = box_corners(st[jb, tt, 0], st[jb, tt, 1], st[jb, tt, 2], ag.length[jb],
                         ag.width[jb])
        hit = boxes_overlap(ca, cb)
        seen = set()
        for k in np.flatnonzero(hit):
            if jb[k] not in seen:
                seen.add(int(jb[k]))
                out.append((i, int(jb[k]), int(tt[k])))
    return out


def _line_crossings(scene: Scene, lane_row: int) -> tuple[np.ndarray, np.ndarray]:
    """Agents x steps where a vehicle's front crosses the end of lane ``map.lanes[lane_row]``
    (its stop line) moving along the lane: a bool ``(A, S)`` and the front's signed distance
    ``(A, S)``."""
    ln = scene.map.lanes[lane_row]
    p_end = ln.centerline[-1]
    t = ln.centerline[-1] - ln.centerline[-2]
    t = t / max(np.linalg.norm(t), 1e-9)
    ag = scene.agents
    st = ag.states
    h = np.stack([np.cos(st[..., 2]), np.sin(st[..., 2])], -1)
    front = st[..., :2] + h * (ag.length[:, None, None] / 2)
    rel = front - p_end
    lon = rel @ t
    lat = rel[..., 0] * t[1] * -1 + rel[..., 1] * t[0]
    aligned = (h @ t) > 0.5
    inside = (np.abs(lat) < 2.0) & aligned & ag.valid
    veh = np.isin(ag.types, [int(AgentType.CAR), int(AgentType.TRUCK)])[:, None]
    cross = np.zeros_like(inside)
    cross[:, 1:] = (lon[:, :-1] < 0) & (lon[:, 1:] >= 0) & inside[:, 1:] & inside[:, :-1]
    return cross & veh, np.where(inside, lon, np.nan)


def red_light_runs(scene: Scene, include_scripted: bool = False) -> list[tuple[int, int]]:
    """``(agent, step)`` of every stop-line crossing on red."""
    out = []
    skip = np.array([i.startswith(SCRIPTED_PREFIX) for i in scene.agents.ids])
    for c in lane_controls(scene.map):
        if c.kind != "light":
            continue
        red = scene.map.traffic_lights[c.index].states == int(LightState.RED)
        cross, _ = _line_crossings(scene, c.lane)
        hit = cross & red[None, :]
        if not include_scripted:
            hit &= ~skip[:, None]
        out += [(int(a), int(s)) for a, s in zip(*np.nonzero(hit), strict=True)]
    return out


STOPPED = 0.1
"""m/s: standing still at a stop sign (the simulator's and CARLA's threshold; the expert's
``SIGN_STOPPED``)."""


def stop_sign_violations(scene: Scene) -> list[tuple[int, int]]:
    """``(agent, step)`` of every stop-sign line crossed without having stood still (below
    :data:`STOPPED`) within 8 m before it."""
    out = []
    skip = np.array([i.startswith(SCRIPTED_PREFIX) for i in scene.agents.ids])
    v = scene.agents.states[..., 3]
    for c in lane_controls(scene.map):
        if c.kind != "sign":
            continue
        cross, lon = _line_crossings(scene, c.lane)
        for a, s in zip(*np.nonzero(cross & ~skip[:, None]), strict=True):
            near = (lon[a, :s] > -8.0) & (lon[a, :s] <= 0.5)
            if not near.any() or v[a, :s][near].min() >= STOPPED:
                out.append((int(a), int(s)))
    return out


def count_violations(scene: Scene) -> dict[str, int]:
    """``{"collisions", "red_light_runs", "stop_sign_violations"}`` counts for ``scene``."""
    return {"collisions": len(collision_pairs(scene)),
            "red_light_runs": len(red_light_runs(scene)),
            "stop_sign_violations": len(stop_sign_violations(scene))}
