"""The expert's explicit state: constant per-agent :class:`ExpertParams` and the dynamic
:class:`ExpertState` (every field ``(A,)`` over agents), with their constructors.

Agents of several independent scenes can be stepped together (:mod:`maple.scene.batch`):
``ExpertParams.group`` then holds each agent's scene index (non-decreasing over agents), and
agents only perceive and give way to agents of their own group. :func:`groups_of` gives the
block layout the vectorized step uses for its pairwise tables.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from maple.scene.behavior import PARAM_NAMES, draw_params
from maple.scene.types import AgentType


@dataclass
class ExpertParams:
    """Constant per-agent parameters, every field ``(A,)`` (see :mod:`maple.scene.behavior`).

    ``speed_factor`` multiplies the speed limit for vehicles and is the desired speed (m/s)
    itself for pedestrians (``is_walker``); ``passable`` marks obstacles others may pass with an
    offset (parked or crashed vehicles, cyclists); ``goal`` is a sink index of the world (-1:
    keep the route's own sink); ``wobble_phase`` (rad) de-synchronises the distracted speed sway.
    ``group`` (int64, non-decreasing; default all 0) is the agent's scene when several scenes
    are stepped at once: agents never perceive or give way to agents of another group.
    """

    length: np.ndarray
    width: np.ndarray
    is_walker: np.ndarray
    speed_factor: np.ndarray
    time_headway: np.ndarray
    min_gap: np.ndarray
    max_accel: np.ndarray
    comfort_decel: np.ndarray
    max_decel: np.ndarray
    politeness: np.ndarray
    lc_threshold: np.ndarray
    reaction_time: np.ndarray
    max_jerk: np.ndarray
    lc_duration: np.ndarray
    critical_gap: np.ndarray
    lateral_accel: np.ndarray
    weave: np.ndarray
    speed_wobble: np.ndarray
    wobble_phase: np.ndarray
    goal: np.ndarray
    can_change_lanes: np.ndarray
    can_overtake: np.ndarray
    is_emergency: np.ndarray
    passable: np.ndarray
    ignore_lights: np.ndarray
    ignore_signs: np.ndarray
    ignore_yield: np.ndarray
    group: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.group is None:
            self.group = np.zeros(len(self.length), np.int64)


@dataclass
class ExpertState:
    """Per-agent dynamic state, every field ``(A,)``; ``t`` the time in seconds.

    ``route`` / ``s`` / ``d``: route index, arc length of the box centre, lateral offset;
    ``lat_from`` / ``lat_to`` / ``lat_t`` / ``lat_T``: the current lateral manoeuvre
    (``d`` goes from ``lat_from`` to ``lat_to`` over ``lat_T`` s); ``lc_side`` +1 / -1 during
    a lane change left / right; ``overtake``: passing an obstacle with an offset; ``active``:
    on the map now; ``done``: left the map. ``sign_cleared`` is the arc length of the last
    stop sign served; ``yield_front`` the front position the agent plans to stop at (inf: none);
    ``v_cap`` (inf: none) and ``a_force`` (NaN: none) are script controls; ``d_rate`` is the
    lateral speed (m/s) of the last step, which sets the heading relative to the route;
    ``odo`` the distance driven (m), the phase of the distracted weave.
    """

    route: np.ndarray
    s: np.ndarray
    d: np.ndarray
    v: np.ndarray
    a: np.ndarray
    lat_from: np.ndarray
    lat_to: np.ndarray
    lat_t: np.ndarray
    lat_T: np.ndarray
    lc_side: np.ndarray
    overtake: np.ndarray
    active: np.ndarray
    done: np.ndarray
    sign_cleared: np.ndarray
    stop_timer: np.ndarray
    light_stop: np.ndarray
    cooldown: np.ndarray
    yield_front: np.ndarray
    v_cap: np.ndarray
    a_force: np.ndarray
    d_rate: np.ndarray
    odo: np.ndarray
    t: float = 0.0

    def __post_init__(self) -> None:
        # the float fields are rows of one (F, A) buffer, so that copying or selecting agents
        # is one array operation
        buf = np.stack([np.asarray(getattr(self, k), float) for k in FLOAT_FIELDS])
        self._set_buf(buf)

    def _set_buf(self, buf: np.ndarray) -> None:
        self._buf = buf
        for i, k in enumerate(FLOAT_FIELDS):
            setattr(self, k, buf[i])

    def _packed(self) -> np.ndarray:
        """The float buffer, re-packed if a float field was rebound to another array (the
        buffer may itself be a view of a larger state's, see :func:`state_view`)."""
        buf = self._buf
        owner = buf if buf.base is None else buf.base
        if not all(getattr(self, k).base is owner for k in FLOAT_FIELDS):
            buf = np.stack([np.asarray(getattr(self, k), float) for k in FLOAT_FIELDS])
            self._set_buf(buf)
        return buf

    @classmethod
    def _from(cls, buf: np.ndarray, others: dict, t: float) -> ExpertState:
        st = cls.__new__(cls)
        st._set_buf(buf)
        for k, val in others.items():
            setattr(st, k, val)
        st.t = t
        return st

    def copy(self) -> ExpertState:
        return ExpertState._from(self._packed().copy(),
                                 {k: getattr(self, k).copy() for k in OTHER_FIELDS}, self.t)


PARAM_FIELDS = tuple(f.name for f in dataclasses.fields(ExpertParams))
STATE_FIELDS = tuple(f.name for f in dataclasses.fields(ExpertState) if f.name != "t")
FLOAT_FIELDS = ("s", "d", "v", "a", "lat_from", "lat_to", "lat_t", "lat_T", "sign_cleared",
                 "stop_timer", "cooldown", "yield_front", "v_cap", "a_force", "d_rate", "odo")
OTHER_FIELDS = tuple(k for k in STATE_FIELDS if k not in FLOAT_FIELDS)


def make_params(rng: np.random.Generator, types, behavior, length, width, **overrides
                ) -> ExpertParams:
    """Parameters for agents of ``types`` / ``behavior`` / sizes (all ``(A,)``), drawn from
    :data:`~maple.scene.behavior.BEHAVIOR_TABLE`; ``overrides`` set whole fields (arrays or
    scalars), e.g. ``ignore_lights=mask``."""
    types = np.asarray(types, np.int64)
    A = len(types)
    drawn = draw_params(rng, np.asarray(behavior), types)
    walker = types == int(AgentType.PEDESTRIAN)
    vehicle = (types == int(AgentType.CAR)) | (types == int(AgentType.TRUCK))
    f = dict(
        length=np.asarray(length, float), width=np.asarray(width, float), is_walker=walker,
        wobble_phase=rng.uniform(0, 2 * np.pi, A), goal=np.full(A, -1, np.int64),
        can_change_lanes=vehicle.copy(), can_overtake=vehicle.copy(),
        is_emergency=np.zeros(A, bool), passable=types == int(AgentType.CYCLIST),
        ignore_lights=np.zeros(A, bool),
        ignore_signs=np.zeros(A, bool), ignore_yield=np.zeros(A, bool),
        **{k: drawn[k] for k in PARAM_NAMES}, max_decel=drawn["max_decel"])
    for k, val in overrides.items():
        f[k] = np.broadcast_to(np.asarray(val, dtype=np.asarray(f[k]).dtype), (A,)).copy()
    return ExpertParams(**f)


def init_state(routes, s, v, d=None, active=None) -> ExpertState:
    """A state for agents on ``routes`` at arc lengths ``s`` with speeds ``v`` (all ``(A,)``)."""
    routes = np.asarray(routes, np.int64)
    A = len(routes)
    z = np.zeros(A)
    d = z.copy() if d is None else np.asarray(d, float).copy()
    return ExpertState(
        route=routes.copy(), s=np.asarray(s, float).copy(), d=d, v=np.asarray(v, float).copy(),
        a=z.copy(), lat_from=d.copy(), lat_to=d.copy(), lat_t=np.ones(A), lat_T=np.ones(A),
        lc_side=np.zeros(A, np.int8), overtake=np.zeros(A, bool),
        active=np.ones(A, bool) if active is None else np.asarray(active, bool).copy(),
        done=np.zeros(A, bool), sign_cleared=np.full(A, -np.inf), stop_timer=z.copy(),
        light_stop=np.zeros(A, bool), cooldown=z.copy(), yield_front=np.full(A, np.inf),
        v_cap=np.full(A, np.inf), a_force=np.full(A, np.nan), d_rate=z.copy(),
        odo=z.copy())


# ------------------------------------------------------------------------------------------
# Groups: several scenes in one step


@dataclass
class Groups:
    """The block layout of ``n`` agents in contiguous groups, for pairwise tables.

    Pairwise tables are ``(n, width)``: row ``i``, column ``c`` is agent ``start[i] + c`` of
    ``i``'s own group (``width`` the largest group; ``colvalid`` False past the end of
    ``i``'s group, those columns holding other agents). With one group (``cols`` None)
    column ``c`` is agent ``c``, as in a plain ``(n, n)`` table. ``diag`` ``(n,)`` is the
    column of each agent itself.
    """

    start: np.ndarray
    width: int
    diag: np.ndarray
    cols: np.ndarray | None = None
    colvalid: np.ndarray | None = None

    def take(self, x: np.ndarray) -> np.ndarray:
        """``x`` ``(n, ...)`` per agent laid out as the columns ``(n, width, ...)`` (one
        group: a broadcastable ``(1, n, ...)`` view)."""
        return x[None] if self.cols is None else x[self.cols]

    def mask(self, table: np.ndarray) -> np.ndarray:
        """A boolean ``(n, width)`` table with the columns past each group's end cleared."""
        return table if self.colvalid is None else table & self.colvalid


def groups_of(group: np.ndarray) -> Groups:
    """The :class:`Groups` of agents with non-decreasing group ids ``group`` ``(n,)``."""
    n = len(group)
    ar = np.arange(n)
    if n == 0 or group[0] == group[-1]:
        return Groups(start=np.zeros(n, np.int64), width=n, diag=ar)
    first = np.flatnonzero(np.concatenate([[True], group[1:] != group[:-1]]))
    size = np.diff(np.concatenate([first, [n]]))
    start = np.repeat(first, size)
    width = int(size.max())
    c = np.arange(width)
    colvalid = c[None, :] < np.repeat(size, size)[:, None]
    cols = np.minimum(start[:, None] + c[None, :], n - 1)
    return Groups(start=start, width=width, diag=ar - start, cols=cols, colvalid=colvalid)


_SELECTED: list = [None, b"", None, None]  # (params, active set, selection, groups): the last


def select_params(p: ExpertParams, idx: np.ndarray) -> tuple[ExpertParams, Groups]:
    """``p`` restricted to agents ``idx`` and their :class:`Groups`; the last result is reused
    while the params object and the active set stay the same (params are constant: never
    modified in place)."""
    key = idx.tobytes()
    if _SELECTED[0] is p and _SELECTED[1] == key:
        return _SELECTED[2], _SELECTED[3]
    out = ExpertParams(**{k: getattr(p, k)[idx] for k in PARAM_FIELDS})
    grp = groups_of(out.group)
    _SELECTED[:] = [p, key, out, grp]
    return out, grp


def select_state(s: ExpertState, idx: np.ndarray) -> ExpertState:
    """``s`` restricted to agents ``idx`` (a copy)."""
    return ExpertState._from(s._packed()[:, idx], {k: getattr(s, k)[idx] for k in OTHER_FIELDS},
                             s.t)


def state_view(s: ExpertState, lo: int, hi: int) -> ExpertState:
    """Agents ``lo:hi`` of ``s`` as views: writing an element of a field of the result writes
    ``s`` (rebinding a field detaches it)."""
    return ExpertState._from(s._packed()[:, lo:hi], {k: getattr(s, k)[lo:hi] for k in OTHER_FIELDS},
                             s.t)


def concat_params(parts: list[ExpertParams], goal_base: list[int]) -> ExpertParams:
    """The params of several scenes' agents, one after the other; scene ``k``'s agents get
    ``group`` k and their goals (>= 0) shifted by ``goal_base[k]`` (its first sink in a stacked
    world)."""
    f = {k: np.concatenate([getattr(p, k) for p in parts]) for k in PARAM_FIELDS
         if k not in ("goal", "group")}
    f["goal"] = np.concatenate([np.where(p.goal >= 0, p.goal + b, p.goal)
                                for p, b in zip(parts, goal_base, strict=True)])
    f["group"] = np.concatenate([np.full(len(p.length), k, np.int64)
                                 for k, p in enumerate(parts)])
    return ExpertParams(**f)


def concat_states(parts: list[ExpertState], route_base: list[int]) -> ExpertState:
    """The states of several scenes' agents, one after the other (scene ``k``'s routes shifted
    by ``route_base[k]``); all at the time of the first."""
    buf = np.concatenate([s._packed() for s in parts], axis=1)
    others = {k: np.concatenate([getattr(s, k) for s in parts]) for k in OTHER_FIELDS
              if k != "route"}
    others["route"] = np.concatenate([s.route + b for s, b in zip(parts, route_base,
                                                                  strict=True)])
    return ExpertState._from(buf, others, parts[0].t)
