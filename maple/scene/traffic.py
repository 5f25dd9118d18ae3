"""Populating and simulating a generated scene: agents, background traffic, spawns, scripts.

A scenario's setup function (:mod:`maple.scene.scenarios`) fills a :class:`SceneBuilder`:
the ego, the scenario actors (optionally with :class:`Script` triggers), background traffic
placed along lanes without overlaps, and upstream spawners.
:func:`maple.scene.batch.simulate_batch` then runs :func:`~maple.scene.expert.expert_step` for
every step, one call for several builders' scenes, and returns the logged tracks (a builder
alone: ``simulate_batch([builder])[0]``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from maple.scene.behavior import EGO_MIX, draw_behaviors
from maple.scene.expert import (
    ExpertParams,
    ExpertState,
    init_state,
    make_params,
    route_frame,
)
from maple.scene.roads import RoadLayout
from maple.scene.types import DT, AgentType, Behavior
from maple.scene.world import ExpertWorld

SIZES = {  # (length, width) ranges per type
    AgentType.CAR: ((4.2, 5.0), (1.8, 2.0)),
    AgentType.TRUCK: ((6.5, 9.0), (2.3, 2.5)),
    AgentType.PEDESTRIAN: ((0.4, 0.6), (0.5, 0.7)),
    AgentType.CYCLIST: ((1.7, 1.9), (0.6, 0.8)),
    AgentType.STATIC: ((0.3, 0.4), (0.3, 0.4)),  # a traffic cone; scenarios size others
}
MAX_AGENTS = 72
CULL_DIST = 80.0  # m: agents farther than this from the ego and moving away leave the log
CULL_EVERY = 10  # steps between culling checks


@dataclass
class AgentSpec:
    """One agent to simulate: where it starts and how it drives."""

    route: int
    s: float
    v: float
    type: AgentType = AgentType.CAR
    behavior: Behavior = Behavior.RULE_COMPLIANT
    length: float = 4.6
    width: float = 1.9
    d: float = 0.0
    spawn_step: int = 0
    static: bool = False
    name: str = ""
    overrides: dict = field(default_factory=dict)


@dataclass
class Script:
    """A scripted action of one agent, fired once when its trigger holds.

    Triggers: ``at_step`` (step >= value), or ``ego_within`` (the ego's remaining distance along
    its route to ``ego_s`` is below ``v_ego^2 / (2 b) + v_ego * t_react + margin`` with the
    ``(b, t_react, margin)`` of ``ego_within``), or ``ego_gap`` (the agent is between
    ``ego_gap[0]`` and ``ego_gap[1]`` metres ahead of the ego along its route, see
    ``ego_gap_s``). Actions: ``release`` (no speed cap), ``v_cap``, ``lateral_to`` (offset,
    over ``lateral_T`` s), ``a_force`` (for ``force_s`` s), ``flags`` (param overrides).
    """

    agent: int
    at_step: int | None = None
    ego_s: float | None = None
    ego_within: tuple[float, float, float] = (4.0, 1.0, 5.0)
    ego_gap: tuple[float, float] | None = None
    release: bool = False
    v_cap: float | None = None
    lateral_to: float | None = None
    lateral_T: float = 2.0
    a_force: float | None = None
    force_s: float = 2.0
    force_lc: int | None = None
    fired_step: int = -1


class SceneBuilder:
    """Collects agents for a layout; ``world`` is the cached expert world (with lights)."""

    def __init__(self, layout: RoadLayout, world: ExpertWorld, rng: np.random.Generator,
                 num_steps: int) -> None:
        self.layout, self.world, self.rng, self.num_steps = layout, world, rng, num_steps
        self.agents: list[AgentSpec] = []
        self.scripts: list[Script] = []
        self.words: dict[str, object] = {}
        self.truck_p = 0.1

    # -- placing agents ---------------------------------------------------------------------
    def route(self, *lane_ids: int) -> int:
        """The first route through all ``lane_ids`` (lane ids of the layout)."""
        rs = self.world.routes_through(list(lane_ids))
        if not rs:
            raise ValueError(f"no route through lanes {lane_ids}")
        return rs[0]

    def routes_from(self, lane_id: int) -> list[int]:
        return self.world.routes_from(lane_id)

    def size(self, t: AgentType) -> tuple[float, float]:
        (l0, l1), (w0, w1) = SIZES[t]
        return float(self.rng.uniform(l0, l1)), float(self.rng.uniform(w0, w1))

    def add(self, route: int, s: float, v: float, t: AgentType = AgentType.CAR,
            behavior: Behavior | None = None, **kw) -> int:
        """Adds an agent and returns its index (behavior drawn from the background mix when
        None; the first agent added is the ego and draws from the ego mix)."""
        if behavior is None:
            mix = EGO_MIX if not self.agents else None
            behavior = Behavior(int(draw_behaviors(self.rng, 1, mix)[0]))
        length, width = kw.pop("length", None), kw.pop("width", None)
        if length is None or width is None:
            ln, wd = self.size(t)
            length = ln if length is None else length
            width = wd if width is None else width
        self.agents.append(AgentSpec(route=route, s=float(s), v=float(v), type=t,
                                     behavior=behavior, length=length, width=width, **kw))
        return len(self.agents) - 1

    def _route_s_of(self, a: AgentSpec, route: int) -> float | None:
        """Agent ``a``'s arc length on ``route`` when it is on a lane of that route."""
        w = self.world
        last = w.n_pts[a.route] - 1
        k = int(min(max(a.s / (w.length[a.route] / last), 0), last))
        li = int(w.lane_at[a.route, k])
        if li < 0 or np.isnan(w.lane_start[route, li]) or abs(a.d) > 2.0:
            return None
        return a.s - w.lane_start[a.route, li] + w.lane_start[route, li]

    def free(self, route: int, s: float, length: float, gap_ahead: float,
             gap_behind: float, step: int = 0) -> bool:
        """True when no agent (present at ``step``) on the lanes of ``route`` is within
        ``gap_ahead`` ahead of / ``gap_behind`` behind a box of ``length`` at ``s``."""
        for a in self.agents:
            if a.spawn_step > step:
                continue
            sa = self._route_s_of(a, route)
            if sa is None:
                continue
            ds = sa - s
            if -(gap_behind + (length + a.length) / 2) < ds < gap_ahead + (length + a.length) / 2:
                return False
        return True

    def fill(self, route: int, s0: float, s1: float, speed: float, density: float = 1.0,
             t: AgentType | None = None, truck_p: float = 0.1, step: int = 0,
             **kw) -> list[int]:
        """Background vehicles along ``route`` between arc lengths s0 and s1 at ``speed``,
        spaced by a headway of ~(1.2 .. 2.8) s / density plus the minimum gap."""
        out = []
        s = s0 + float(self.rng.uniform(0, 10.0))
        while s < s1:
            tt = t if t is not None else (AgentType.TRUCK if self.rng.random() < truck_p
                                          * self.truck_p / 0.1 else AgentType.CAR)
            ln, wd = self.size(tt)
            v = speed * float(self.rng.uniform(0.85, 1.0))
            ahead = self.world.stop_s[route] - s - ln / 2
            ahead = ahead[ahead > 0]
            if len(ahead):  # arrive slowly enough to stop at the next stop line
                v = min(v, float(np.sqrt(2 * 2.0 * max(ahead.min() - 4.0, 0.0))))
            head = float(self.rng.uniform(1.2, 2.8)) / density
            if self.free(route, s, ln, 6.0 + 1.0 * v, 6.0 + 1.0 * v, step):
                out.append(self.add(route, s, v, tt, Behavior(int(draw_behaviors(
                    self.rng, 1)[0])), length=ln, width=wd, spawn_step=step, **kw))
            s += ln + 3.0 + v * head
        return out

    def spawner(self, lane_id: int, rate: float, speed: float, turn_weights=None,
                start_step: int = 10) -> None:
        """Upstream arrivals on source lane ``lane_id`` at ``rate`` vehicles/s: each arrival is
        an agent activated at its step at the start of its route (delayed while the entry is
        occupied)."""
        routes = self.routes_from(lane_id)
        if not routes:
            return
        t = start_step * DT + float(self.rng.exponential(1.0 / rate))
        while t < (self.num_steps - 30) * DT and len(self.agents) < MAX_AGENTS:
            step = int(t / DT)
            p = None if turn_weights is None else np.asarray(turn_weights, float)[:len(routes)]
            r = int(routes[self.rng.choice(len(routes), p=None if p is None else p / p.sum())])
            self.add(r, 0.0, speed * float(self.rng.uniform(0.8, 1.0)),
                     AgentType.TRUCK if self.rng.random() < 0.8 * self.truck_p else AgentType.CAR,
                     Behavior(int(draw_behaviors(self.rng, 1)[0])), spawn_step=step)
            t += max(float(self.rng.exponential(1.0 / rate)), 1.5)

    # -- simulation -------------------------------------------------------------------------
    def horizon_arrivals(self, routes: int | list[int], rate: float, speed: float,
                         s_at: Callable[[float], float], start_step: int = 10) -> None:
        """Arrivals at ``rate`` vehicles/s, each on one of ``routes`` (drawn), entering the log
        where the sensor horizon is at their time: at arc length ``s_at(t)`` (t in s; below 0:
        the route's start), so that traffic need not be simulated from far away."""
        routes = [routes] if isinstance(routes, int) else list(routes)
        t = start_step * DT + float(self.rng.exponential(1.0 / rate))
        while t < (self.num_steps - 30) * DT and len(self.agents) < MAX_AGENTS:
            s0 = max(float(s_at(t)), 0.0)
            route = routes[int(self.rng.integers(len(routes)))] if len(routes) > 1 else routes[0]
            self.add(route, s0, speed * float(self.rng.uniform(0.8, 1.0)),
                     AgentType.TRUCK if self.rng.random() < 0.8 * self.truck_p else AgentType.CAR,
                     Behavior(int(draw_behaviors(self.rng, 1)[0])), spawn_step=int(t / DT))
            t += max(float(self.rng.exponential(1.0 / rate)), 1.5)

    def params(self) -> ExpertParams:
        ag = self.agents
        types = np.array([int(a.type) for a in ag])
        beh = np.array([int(a.behavior) for a in ag])
        p = make_params(self.rng, types, beh, [a.length for a in ag], [a.width for a in ag])
        for i, a in enumerate(ag):
            p.passable[i] |= a.static and i != 0
            for k, val in a.overrides.items():
                getattr(p, k)[i] = val
        return p

    def initial_state(self) -> ExpertState:
        """The expert state at step 0 (agents spawning later inactive, static ones held)."""
        ag = self.agents
        st = init_state([a.route for a in ag], [a.s for a in ag], [a.v for a in ag],
                        [a.d for a in ag], [a.spawn_step == 0 for a in ag])
        for i, a in enumerate(ag):
            if a.static:
                st.v_cap[i] = 0.0
                st.v[i] = 0.0
        return st

    def cull(self, st: ExpertState, keep: np.ndarray, last_d: np.ndarray,
             world: ExpertWorld) -> np.ndarray:
        """Ends the log of agents beyond ``CULL_DIST`` from the ego that moved away from it
        since the last check (the range of a sensor log); ``keep`` agents are never culled.
        Returns the distances ``(A,)`` for the next check (inf for inactive agents).

        ``st`` holds this scene's agents on ``world`` (this scene's world, or a stack of
        worlds, see :mod:`maple.scene.stack`, with its routes shifted); the same for
        :meth:`spawn` and :meth:`run_scripts`."""
        on = np.flatnonzero(st.active & ~st.done)
        d = np.full(len(st.s), np.inf)
        if len(on) < 2:
            return d
        c, _, _ = route_frame(world, st.route[on], st.s[on])
        d[on] = np.linalg.norm(c - c[on == 0] if (on == 0).any() else c - c[:1], axis=1)
        gone = on[(d[on] > CULL_DIST) & (d[on] > last_d[on]) & ~keep[on]]
        st.done[gone] = True
        st.active[gone] = False
        return d

    def spawn(self, st: ExpertState, pending: list[int], step: int, world: ExpertWorld,
              route_base: int = 0) -> list[int]:
        """Activates the pending agents due at ``step`` whose entry point is clear (no active
        agent within ``10 + 1.5 v`` m, agents activated just before included); returns the
        agents still pending. ``route_base``: the first route of this scene's world in
        ``world``."""
        due = [i for i in pending if self.agents[i].spawn_step <= step]
        if not due:
            return pending
        p0 = self._entry_points(world, route_base)[due]
        near = np.array([10.0 + 1.5 * self.agents[i].v for i in due])
        on = np.flatnonzero(st.active)
        if len(on):  # an active agent within reach of the entry point (due x active)
            c = route_frame(world, st.route[on], st.s[on])[0]
            dx = c[None, :, 0] - p0[:, None, 0]
            dy = c[None, :, 1] - p0[:, None, 1]
            taken = (np.sqrt(dx * dx + dy * dy) < near[:, None]).any(axis=1)
        else:
            taken = np.zeros(len(due), bool)
        left, new = [], []
        for k, i in enumerate(due):
            a = self.agents[i]
            ok = not taken[k] and not any(np.linalg.norm(q - p0[k]) < near[k] for q in new)
            if ok:
                st.active[i] = True
                st.s[i] = a.s
                new.append(p0[k])
            else:
                left.append(i)
        waiting = [i for i in pending if self.agents[i].spawn_step > step]
        return sorted(left + waiting)

    def _entry_points(self, world: ExpertWorld, route_base: int) -> np.ndarray:
        """Every agent's starting point ``(A, 2)`` on ``world`` (computed once per world)."""
        cached = getattr(self, "_entries", None)  # (world, points)
        if cached is None or cached[0] is not world:
            r = np.array([a.route for a in self.agents]) + route_base
            cached = (world, route_frame(world, r, np.array([a.s for a in self.agents]))[0])
            self._entries = cached
        return cached[1]

    def run_scripts(self, st: ExpertState, step: int, world: ExpertWorld) -> None:
        """Fires the scripts whose trigger holds at ``step`` (see :class:`Script`)."""
        if not self.scripts:
            return
        w = world
        for sc in self.scripts:
            i = sc.agent
            if sc.fired_step >= 0:
                if sc.a_force is not None and step >= sc.fired_step + int(sc.force_s / DT):
                    st.a_force[i] = np.nan
                continue
            if not st.active[i] and sc.at_step is None:
                continue
            fire = False
            if sc.at_step is not None:
                fire = step >= sc.at_step
            elif sc.ego_s is not None:
                b, tr, mg = sc.ego_within
                v = st.v[0]
                fire = sc.ego_s - st.s[0] <= v * v / (2 * b) + v * tr + mg
            elif sc.ego_gap is not None:
                c0, _, _ = route_frame(w, st.route[:1], st.s[:1])
                ci, ti, _ = route_frame(w, st.route[i:i + 1], st.s[i:i + 1])
                _, t0, _ = route_frame(w, st.route[:1], st.s[:1])
                gap = float(((ci - c0) * t0).sum())
                fire = sc.ego_gap[0] <= gap <= sc.ego_gap[1]
            if not fire:
                continue
            sc.fired_step = step
            st.active[i] = st.active[i] or not st.done[i]
            if sc.release:
                st.v_cap[i] = np.inf
            if sc.v_cap is not None:
                st.v_cap[i] = sc.v_cap
            if sc.lateral_to is not None:
                st.lat_from[i] = st.d[i]
                st.lat_to[i] = sc.lateral_to
                st.lat_t[i] = 0.0
                st.lat_T[i] = sc.lateral_T
                st.lc_side[i] = 1 if sc.lateral_to > st.d[i] else -1
            if sc.a_force is not None:
                st.a_force[i] = sc.a_force
            if sc.force_lc is not None:
                self._force_lane_change(st, i, sc.force_lc, sc.lateral_T, world)

    def _force_lane_change(self, st: ExpertState, i: int, side: int, duration: float,
                           w: ExpertWorld) -> None:
        """Switches agent ``i`` to the neighbour lane on ``side`` (0 left, 1 right) at once."""
        r = int(st.route[i])
        k = int(np.clip(st.s[i] / (w.length[r] / (w.n_pts[r] - 1)), 0, w.n_pts[r] - 1))
        lane = int(w.lane_at[r, k])
        nb = int(w.nb_lane[lane, side]) if lane >= 0 else -1
        q = int(w.lc_target(r, lane, side, -1)) if nb >= 0 else -1
        if q < 0:
            return
        off = float(w.nb_offset[lane, side])
        st.s[i] = st.s[i] - w.lane_start[r, lane] + w.lane_start[q, nb]
        st.route[i] = q
        st.lat_from[i] = st.d[i] - off
        st.d[i] = st.d[i] - off
        st.lat_to[i] = 0.0
        st.lat_t[i] = 0.0
        st.lat_T[i] = duration
        st.lc_side[i] = 1 if side == 0 else -1
