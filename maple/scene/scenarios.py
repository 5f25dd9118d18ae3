"""The scenario catalogue: Bench2Drive-named scenario types, their ability, layout and setup.

Each :class:`ScenarioSpec` has a setup function ``setup(ctx) -> None`` that picks a road layout,
places the ego (always the first agent), the scenario actors (with scripts where the scenario
needs one) and the ambient traffic around the ego (:mod:`maple.scene.ambient`: flows in every
lane, queues at junction approaches, parked cars, pedestrians on the sidewalks, at a density
level drawn per scene) into ``ctx`` (a :class:`~maple.scene.traffic.SceneBuilder`), and fills
``ctx.words`` for the description template. The generator (:mod:`maple.scene.generator`) runs
the simulation and assembles the scene.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maple.scene import roads
from maple.scene.ambient import (
    draw_density,
    junction_traffic,
    lane_flow,
    parked_cars,
    side_cyclists,
    sidewalk_walkers,
    straight_traffic,
)
from maple.scene.traffic import SceneBuilder, Script
from maple.scene.types import DT, Ability, AgentType, Behavior
from maple.scene.types import STEPS_PER_SECOND as HZ


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario type: its Bench2Drive ability group, layout family and description template
    (``str.format`` fields filled from the sampled parameters)."""

    name: str
    ability: Ability
    layout: str
    description: str
    setup: Callable[[ScenarioContext], None]


class ScenarioContext(SceneBuilder):
    """A :class:`SceneBuilder` whose layout is chosen by the setup (see :meth:`use`).

    ``level`` / ``dens``: the scene's traffic density level and its headway factor
    (:func:`~maple.scene.ambient.draw_density`)."""

    def __init__(self, rng: np.random.Generator, num_steps: int,
                 world_for: Callable) -> None:
        self.rng, self.num_steps, self._world_for = rng, num_steps, world_for
        self.agents, self.scripts, self.words = [], [], {}
        self.lights: np.ndarray | None = None
        self.truck_p = 0.1
        self.level, self.dens = draw_density(rng)

    def use(self, layout: roads.RoadLayout, cycle: roads.LightCycle | None = None,
            offset_s: float = 0.0) -> None:
        """Selects the layout (and, for signalised layouts, the light plan)."""
        self.layout = layout
        if layout.name.startswith(("junction", "t_junction")):
            self.truck_p = 0.0  # long boxes on tight turns sweep into the next lane
        base = self._world_for(layout)
        if layout.light_groups:
            cycle = cycle or roads.LightCycle()
            ph = roads.light_states(cycle, self.num_steps, offset_s)
            self.lights = np.stack([ph[g.phase] for g in layout.light_groups])
            self.world = base.with_lights(self.lights)
        else:
            self.world = base

    def h(self, name: str) -> list[int]:
        return self.layout.handles[name]

    def conflict(self, r: int, q: int) -> float:
        return float(self.world.conf_s[r, q])

    def walk_route(self, name: str) -> int:
        names = list(self.layout.walk_paths)
        return len(self.world.routes) - len(names) + names.index(name)

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def count(self, mean: float) -> int:
        """A Poisson count with ``mean`` scaled by the density factor."""
        return int(self.rng.poisson(mean * self.dens))


W = roads.LANE_WIDTH
LIM = roads.URBAN_LIMIT


def _lane_name(k: int, n: int) -> str:
    if n == 1:
        return "only"
    return "right" if k == 0 else ("left" if k == n - 1 else "middle")


OBJECT_SIZES = {  # (length, width) ranges of static objects (m)
    "cone": ((0.3, 0.4), (0.3, 0.4)),
    "barrier": ((1.4, 2.0), (0.4, 0.6)),
    "debris": ((0.4, 1.0), (0.3, 0.8)),
}


def _static_object(ctx: SceneBuilder, route: int, s: float, d: float, what: str) -> int:
    """A STATIC agent (cone, barrier or debris) of a realistic size at ``(s, d)`` on ``route``."""
    (l0, l1), (w0, w1) = OBJECT_SIZES[what]
    return ctx.add(route, s, 0.0, AgentType.STATIC, Behavior.UNKNOWN, static=True, d=d,
                   length=ctx.u(l0, l1), width=ctx.u(w0, w1))


def _n_opp(ctx: ScenarioContext) -> int:
    return len([h for h in ctx.layout.handles if h.startswith("opp")])


def _walkers(ctx: ScenarioContext, mean: float, x_lo: float, x_hi: float,
             avoid_x: tuple[float, ...] = ()) -> None:
    """Pedestrians on the sidewalks of a straight road with x in ``[x_lo, x_hi]``, kept 30 m
    (upstream) to 5 m (downstream) away from the crossings at ``avoid_x``."""
    L = ctx.layout.info["length"]
    for name, fwd in (("side_r_fwd", True), ("side_r_back", False), ("side_l_fwd", True),
                      ("side_l_back", False)):
        m = ctx.count(mean / 4)
        if not m:
            continue
        lo, hi = (x_lo, x_hi) if fwd else (L - x_hi, L - x_lo)
        avoid = tuple((x - 30.0, x + 5.0) if fwd else (L - x - 30.0, L - x + 5.0)
                      for x in avoid_x)
        sidewalk_walkers(ctx, [name], m, (max(lo, 1.0), hi), avoid)


def _street_life(ctx: ScenarioContext, x_e: float, parked: bool, avoid_x: tuple[float, ...] = (),
                 park_avoid: tuple[tuple[float, float], ...] = (), peds: float = 2.0) -> None:
    """Parked cars along the shoulder (when the layout has one) and walkers on the sidewalks
    around the ego at ``x_e``."""
    if parked and ctx.layout.info["y_right"] < -(ctx.layout.info["lane_width"]
                                                  * _n_fwd(ctx)) - 1.0:
        parked_cars(ctx, max(x_e - 70.0, 3.0), min(x_e + 200.0, ctx.layout.info["length"] - 5),
                    avoid=park_avoid + tuple((x - 8.0, x + 8.0) for x in avoid_x))
    _walkers(ctx, peds, x_e - 50.0, x_e + 120.0, avoid_x)


def _n_fwd(ctx: ScenarioContext) -> int:
    return len([h for h in ctx.layout.handles if h.startswith("fwd")])


# -------------------------------------------------------------------------------------------
# Overtaking


def _obstacle_scenario(kind: str, two_ways: bool) -> Callable[[ScenarioContext], None]:
    def setup(ctx: ScenarioContext) -> None:
        n = 1 if two_ways else int(ctx.rng.integers(2, 4))
        n_opp = 1 if two_ways else int(ctx.rng.integers(0, 2))
        shoulder = bool(ctx.rng.random() < 0.5)
        ctx.use(roads.straight_road(n, n_opp, shoulder=shoulder))
        k = 0 if two_ways else int(ctx.rng.integers(0, n - 1))
        r = ctx.route(ctx.h(f"fwd{k}")[0])
        v = ctx.u(9.0, 12.5)
        x_e = ctx.u(70, 100)
        ctx.add(r, x_e, v)
        dist = ctx.u(70, 110) if two_ways else ctx.u(50, 85)
        s_obs = x_e + dist
        end = s_obs
        if kind == "accident":
            m = int(ctx.rng.integers(2, 4))
            for i in range(m):
                ctx.add(r, s_obs + 6.5 * i, 0.0, static=True, d=ctx.u(-0.4, 0.4),
                        behavior=Behavior.UNKNOWN)
            # debris before and after the wrecks (clear of their boxes)
            for s_d in (s_obs - ctx.u(3.8, 5.0), s_obs + 6.5 * (m - 1) + ctx.u(3.8, 5.0)):
                _static_object(ctx, r, s_d, ctx.u(-1.0, 1.0), "debris")
            end = s_obs + 6.5 * m + 5.0
            ctx.words.update(count=m)
        elif kind == "construction":
            ctx.add(r, s_obs, 0.0, AgentType.TRUCK, static=True, d=ctx.u(-0.3, 0.3),
                    behavior=Behavior.UNKNOWN)  # the work truck, then a barrier and a cone
            _static_object(ctx, r, s_obs + 11.0, ctx.u(-0.6, 0.0), "barrier")
            _static_object(ctx, r, s_obs + 13.5, ctx.u(-0.6, 0.0), "cone")
            end = s_obs + 15.0
        elif kind == "parked":
            off = ctx.u(-1.2, -0.7)
            ctx.add(r, s_obs, 0.0, static=True, d=off, behavior=Behavior.UNKNOWN)
            end = s_obs + 4.0
            ctx.words.update(offset=abs(off))
        else:  # hazard: slow cyclists at the side of the lane
            m = int(ctx.rng.integers(1, 3))
            vc = ctx.u(3.5, 5.0)
            for i in range(m):
                ctx.add(r, s_obs - 40 + 4.0 * i, vc, AgentType.CYCLIST, Behavior.RULE_COMPLIANT,
                        d=-1.0, overrides=dict(speed_factor=vc, can_overtake=False,
                                               can_change_lanes=False))
            end = s_obs - 40 + 4.0 * m + vc * ctx.num_steps * DT + 10.0
            ctx.words.update(count=m, vc=vc)
        if two_ways:  # oncoming traffic passes first, then leaves a gap to pass in
            straight_traffic(ctx, n, n_opp, LIM * 0.9, base=0.9, skip=(k,),
                             opp_s0=ctx.u(150.0, 190.0), opp_spawn=int(ctx.u(80, 110)))
        else:
            straight_traffic(ctx, n, n_opp, LIM * 0.9, base=0.7, skip=(k,))
        lane_flow(ctx, r, x_e - 90.0, x_e - 15.0, v, 0.9)
        lane_flow(ctx, r, end + 15.0, x_e + 160.0, LIM * 0.9, 0.7)
        # no parked cars beside the obstacle (a parked obstacle sits half on the shoulder)
        _street_life(ctx, x_e, shoulder and k == 0, park_avoid=((s_obs - 45.0, end + 8.0),))
        if shoulder and k != 0:
            _street_life(ctx, x_e, True, peds=0.0)
        ctx.words.update(dist=dist, v=v, lane=_lane_name(k, n))
    return setup


# -------------------------------------------------------------------------------------------
# Emergency brake


def _dynamic_object_crossing(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(1, 3))
    ctx.use(roads.straight_road(n, 1, shoulder=True, walk_x=200.0))
    r = ctx.route(ctx.h("fwd0")[0])
    wr = ctx.walk_route("jaywalk_up")
    c = ctx.conflict(r, wr)
    v = ctx.u(8.0, 12.0)
    x_e = c - ctx.u(110, 140)
    ctx.add(r, x_e, v)
    ctx.add(r, c - 6.0, 0.0, static=True, d=-3.0, behavior=Behavior.UNKNOWN)  # occluding car
    ped = ctx.add(wr, 2.5, 0.0, AgentType.PEDESTRIAN, Behavior.AGGRESSIVE,
                  overrides=dict(speed_factor=ctx.u(1.8, 2.6), ignore_yield=True))
    ctx.agents[ped].static = True
    ctx.scripts.append(Script(agent=ped, ego_s=c, ego_within=(4.0, 1.0, 10.0), release=True))
    straight_traffic(ctx, n, 1, LIM * 0.9, base=1.0, skip=(0,))
    lane_flow(ctx, r, x_e - 90.0, x_e - 15.0, v, 0.9)
    _street_life(ctx, x_e, True, avoid_x=(200.0,), park_avoid=((c - 12.0, c + 5.0),))
    ctx.words.update(v=v)


def _pedestrian_crossing(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(1, 3))
    shoulder = bool(ctx.rng.random() < 0.5)
    ctx.use(roads.straight_road(n, int(ctx.rng.integers(1, 3)), crosswalk_x=180.0,
                                shoulder=shoulder))
    r = ctx.route(ctx.h("fwd0")[0])
    up, down = ctx.walk_route("cross_up"), ctx.walk_route("cross_down")
    v = ctx.u(8.0, 12.0)
    s_e = ctx.conflict(r, up) - ctx.u(80, 110)
    ctx.add(r, s_e, v)
    t_arr = (ctx.conflict(r, up) - s_e) / v
    m = int(ctx.rng.integers(2, 5))
    for i in range(m):
        wr = up if i % 2 == 0 else down
        p = ctx.add(wr, 0.5 + 0.8 * i, 0.0, AgentType.PEDESTRIAN)
        ctx.agents[p].static = True
        ctx.scripts.append(Script(agent=p, at_step=max(int((t_arr - ctx.u(3.0, 6.0)) * HZ), 1),
                                  release=True))
    straight_traffic(ctx, n, _n_opp(ctx), LIM * 0.9, base=1.0, skip=(0,))
    lane_flow(ctx, r, s_e - 90.0, s_e - 15.0, v, 0.9)
    _street_life(ctx, s_e, shoulder, avoid_x=(180.0,))
    ctx.words.update(count=m, v=v)


def _hard_break_route(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(1, 3))
    shoulder = bool(ctx.rng.random() < 0.5)
    ctx.use(roads.straight_road(n, int(ctx.rng.integers(0, 2)), speed_limit=16.7,
                                shoulder=shoulder))
    r = ctx.route(ctx.h("fwd0")[0])
    v = ctx.u(11.0, 15.0)
    x_e = ctx.u(80.0, 100.0)
    ctx.add(r, x_e, v)
    gap = 3.0 + 1.6 * v
    lead = ctx.add(r, x_e + 4.7 + gap, v, behavior=Behavior.RULE_COMPLIANT,
                   overrides=dict(can_change_lanes=False, can_overtake=False))
    b = ctx.u(5.5, 7.5)
    ctx.scripts.append(Script(agent=lead, at_step=int(ctx.u(4.0, 7.0) * HZ), a_force=-b,
                              force_s=v / b + 1.0))
    lane_flow(ctx, r, x_e - 90.0, x_e - 20.0, v, 0.9)
    lane_flow(ctx, r, x_e + 4.7 + gap + 30.0, 330.0, v, 0.7)
    straight_traffic(ctx, n, _n_opp(ctx), 14.0, base=1.0, skip=(0,))
    _street_life(ctx, x_e, shoulder)
    ctx.words.update(v=v, b=b, gap=gap)


def _cut_in(parking: bool) -> Callable[[ScenarioContext], None]:
    def setup(ctx: ScenarioContext) -> None:
        n = 1 if parking else 2
        n_opp = int(ctx.rng.random() < 0.75)
        ctx.use(roads.straight_road(n, n_opp, shoulder=parking))
        k = 0 if parking else 1
        r = ctx.route(ctx.h(f"fwd{k}")[0])
        v = ctx.u(8.0, 12.0)
        x_e = ctx.u(60.0, 80.0)
        ctx.add(r, x_e, v)
        s_c = x_e + ctx.u(100, 140)
        off = -3.0 if parking else -W
        queue = [s_c - 9.0, s_c + 9.0, s_c + 18.0]
        side_r = r if parking else ctx.route(ctx.h("fwd0")[0])
        for sq in queue:
            ctx.add(side_r, sq, 0.0, static=True, d=off if parking else 0.0,
                    behavior=Behavior.UNKNOWN)
        cut = ctx.add(r, s_c, 0.0, behavior=Behavior.AGGRESSIVE, d=off,
                      overrides=dict(can_change_lanes=False, can_overtake=False,
                                     ignore_yield=True, passable=False))
        ctx.agents[cut].static = True  # parked until released (but not an obstacle to pass)
        dist = ctx.u(18.0, 28.0)
        ctx.scripts.append(Script(agent=cut, ego_s=s_c, ego_within=(1e9, 0.0, dist),
                                  release=True, lateral_to=0.0, lateral_T=ctx.u(2.5, 3.5)))
        if not parking:
            lane_flow(ctx, side_r, x_e - 70.0, s_c - 25.0, v * 0.8, 0.7)
        lane_flow(ctx, r, x_e - 80.0, x_e - 15.0, v, 0.9)
        straight_traffic(ctx, n, n_opp, LIM * 0.9, base=1.0, skip=tuple(range(n)))
        _street_life(ctx, x_e, parking, park_avoid=((s_c - 16.0, s_c + 26.0),))
        ctx.words.update(v=v, dist=dist)
    return setup


def _highway_speed(ctx: ScenarioContext) -> float:
    """Free-flow highway speed, lower in dense traffic."""
    return 24.0 if ctx.level != "dense" else ctx.u(18.0, 21.0)


def _highway_cut_in(ctx: ScenarioContext) -> None:
    ctx.use(roads.highway(int(ctx.rng.integers(3, 5))))
    r = ctx.route(ctx.h("main0")[0], ctx.h("main0")[-1])
    ramp = ctx.route(ctx.h("onramp")[0])
    ve = ctx.u(20.0, 24.0)
    vc = ve - ctx.u(2.0, 4.0)
    ramp_len = float(ctx.world.lane_start[ramp, ctx.world.map.lane_index()[ctx.h("onramp")[1]]])
    ctx.add(r, 110.0 - ve * 4.0, ve, overrides=dict(can_change_lanes=False))
    cut = ctx.add(ramp, ramp_len + 30.0 - vc * 4.0, vc, behavior=Behavior.AGGRESSIVE,
                  overrides=dict(can_change_lanes=False, speed_factor=vc / 27.8))
    gap = ctx.u(10.0, 16.0)
    ctx.scripts.append(Script(agent=cut, ego_gap=(gap - 1.0, gap + 1.0), force_lc=0,
                              lateral_T=ctx.u(1.8, 2.6)))
    n = len([h for h in ctx.layout.handles if h.startswith("main")])
    vh = _highway_speed(ctx)
    x_e = ctx.agents[0].s
    for k in range(1, n):
        lane_flow(ctx, ctx.route(ctx.h(f"main{k}")[0]), 0.0, x_e + 180.0, vh, 1.8)
        ctx.spawner(ctx.h(f"main{k}")[0], 0.2 * ctx.dens, vh)
    lane_flow(ctx, r, 0.0, x_e - 20.0, ve, 1.2)
    lane_flow(ctx, r, 230.0, 330.0, vh, 1.0)
    ctx.words.update(v=ve, gap=gap, beh="an aggressive")


def _red_light_runner(ctx: ScenarioContext) -> None:
    n_in = int(ctx.rng.integers(1, 3))
    lay = roads.junction("ENWS", n_in, n_in, "lights")
    ctx.use(lay, roads.LightCycle(green=(ctx.u(14, 18), 10.0)), 0.0)
    r = ctx.route(ctx.h("in_W0")[0], ctx.h("turn_WE")[0])
    from_s = "S" if ctx.rng.random() < 0.5 else "N"
    to_s = "N" if from_s == "S" else "S"
    rr = ctx.route(ctx.h(f"in_{from_s}0")[0], ctx.h(f"turn_{from_s}{to_s}")[0])
    ve = ctx.u(9.0, 12.0)
    c_e = ctx.conflict(r, rr)
    s_e = max(c_e - ve * ctx.u(5.5, 7.0), 5.0)
    ctx.add(r, s_e, ve)
    t_e = (c_e - s_e) / ve
    vr = ctx.u(10.0, 13.0)
    s_r = max(ctx.conflict(rr, r) - vr * (t_e + ctx.u(-0.5, 1.0)), 0.0)
    ctx.add(rr, s_r, vr, behavior=Behavior.AGGRESSIVE,
            overrides=dict(ignore_lights=True, ignore_yield=True, speed_factor=vr / LIM,
                           can_change_lanes=False))
    junction_traffic(ctx, "W", n_in, LIM * 0.85, base=0.9, skip_lanes=(f"in_{from_s}0",),
                     spawn_step=20)
    lane_flow(ctx, r, 0.0, s_e - 15.0, ve, 0.8)
    _junction_walkers(ctx, 2.0)
    ctx.words.update(v=ve, side="left" if from_s == "S" else "right")


def _junction_walkers(ctx: ScenarioContext, mean: float) -> None:
    """Pedestrians on the junction's sidewalks, walking away from or towards it."""
    outs = [nm for nm in ctx.layout.walk_paths if nm.startswith("side_") and nm.endswith("_out")]
    ins = [nm for nm in ctx.layout.walk_paths if nm.startswith("side_") and nm.endswith("_in")]
    sidewalk_walkers(ctx, outs, ctx.count(mean / 2), (0.0, 35.0))
    sidewalk_walkers(ctx, ins, ctx.count(mean / 2), (45.0, 90.0))


# -------------------------------------------------------------------------------------------
# Give way


def _emergency_vehicle(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(2, 4))
    ctx.use(roads.straight_road(n, int(ctx.rng.integers(0, 2))))
    k = int(ctx.rng.integers(0, n))
    r = ctx.route(ctx.h(f"fwd{k}")[0])
    v = ctx.u(8.0, 11.0)
    x_e = ctx.u(90.0, 110.0)
    ctx.add(r, x_e, v)
    dist = ctx.u(35, 55)
    ctx.add(r, x_e - dist, v + 4.0, behavior=Behavior.AGGRESSIVE,
            overrides=dict(is_emergency=True, ignore_yield=True, ignore_lights=True,
                           speed_factor=ctx.u(1.35, 1.55), can_change_lanes=False,
                           can_overtake=False))
    straight_traffic(ctx, n, _n_opp(ctx), LIM * 0.9, base=0.7, skip=(k,))
    lane_flow(ctx, r, x_e + 25.0, 330.0, LIM * 0.8, 0.6)
    _street_life(ctx, x_e, False)
    ctx.words.update(v=v, dist=dist, lane=_lane_name(k, n))


def _invading_turn(ctx: ScenarioContext) -> None:
    ctx.use(roads.straight_road(1, 1))
    r = ctx.route(ctx.h("fwd0")[0])
    ro = ctx.route(ctx.h("opp0")[0])
    v = ctx.u(8.0, 11.0)
    x_e = ctx.u(80.0, 100.0)
    ctx.add(r, x_e, v)
    m = int(ctx.rng.integers(1, 4))
    inv = ctx.u(0.8, 1.2)
    s = 360.0 - x_e - ctx.u(120, 170)
    for _ in range(m):
        ctx.add(ro, s, v, d=inv, overrides=dict(can_change_lanes=False, can_overtake=False))
        s -= ctx.u(18, 30)
    lane_flow(ctx, ro, 0.0, s - 10.0, LIM * 0.8, 0.8)
    lane_flow(ctx, ro, 360.0 - x_e - 50.0, 360.0 - x_e + 40.0, LIM * 0.8, 1.0)
    lane_flow(ctx, r, x_e - 90.0, x_e - 15.0, v, 1.0)
    lane_flow(ctx, r, x_e + 30.0, 330.0, LIM * 0.9, 0.6)
    _street_life(ctx, x_e, False, peds=3.0)  # no parked cars: the ego moves over
    ctx.words.update(count=m, inv=inv, v=v)


# -------------------------------------------------------------------------------------------
# Junctions


def _junction_turn(turn: str, control: str, arms: str = "ENWS", flow: float = 1.0,
                   ego_arm: str = "W", peds: bool = False
                   ) -> Callable[[ScenarioContext], None]:
    """The ego approaches from ``ego_arm`` and turns (``left`` / ``right`` / ``straight``),
    starting 2.5-4.5 s (at its speed) before the stop line, so that it meets the junction early
    in the scene; ``flow`` scales the other arms' traffic (doubled on the major road of a
    two-way stop)."""
    left_of = {"W": "N", "E": "S", "N": "E", "S": "W"}
    right_of = {v: k for k, v in left_of.items()}
    opposite = {"W": "E", "E": "W", "N": "S", "S": "N"}

    def setup(ctx: ScenarioContext) -> None:
        n_in = int(ctx.rng.integers(1, 3))
        lay = roads.junction(arms, n_in, n_in, control, major="EW")
        offset = ctx.u(0.0, 30.0)
        ctx.use(lay, roads.LightCycle(green=(ctx.u(10, 16), ctx.u(8, 12))), offset)
        dest = {"left": left_of[ego_arm], "right": right_of[ego_arm],
                "straight": opposite[ego_arm]}[turn]
        k = (n_in - 1) if turn == "left" else 0
        r = ctx.route(ctx.h(f"in_{ego_arm}{k}")[0], ctx.h(f"turn_{ego_arm}{dest}")[0])
        v = ctx.u(7.0, 11.0)
        arm_len = float(lay.info["arm_length"])
        s_e = arm_len - 2.4 - v * ctx.u(2.5, 4.5) - 4.0
        ctx.add(r, s_e, v, overrides=dict(can_change_lanes=False))
        boost = {a: flow * (2.0 if (a in "EW") and control == "minor_stop" else 1.0)
                 for a in arms}
        junction_traffic(ctx, ego_arm, n_in, LIM * 0.85, base=1.0, flow_boost=boost)
        lane_flow(ctx, r, 0.0, s_e - 14.0, v, 0.9)
        if peds:
            for name in (f"cw_{dest}", f"cw_{dest}_rev"):
                if name in ctx.layout.walk_paths and ctx.rng.random() < 0.8:
                    p = ctx.add(ctx.walk_route(name), 0.5, 0.0, AgentType.PEDESTRIAN)
                    ctx.agents[p].static = True
                    ctx.scripts.append(Script(agent=p, at_step=int(ctx.u(1.5, 4.0) * HZ),
                                              release=True))
        _junction_walkers(ctx, 2.5)
        if ctx.lights is not None:
            gi = [g for g, lg in enumerate(ctx.layout.light_groups)
                  if ctx.h(f"in_{ego_arm}0")[0] in lg.lane_ids][0]
            t_arr = min(int((arm_len - s_e) / v * HZ), ctx.num_steps - 1)
            state = {1: "red", 2: "yellow", 3: "green"}.get(int(ctx.lights[gi, t_arr]), "green")
            ctx.words.update(light=state)
        ctx.words.update(v=v, dest=dest, arm=ego_arm)
    return setup


# -------------------------------------------------------------------------------------------
# Highway merging


def _highway_exit(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(2, 5))
    ctx.use(roads.highway(n))
    k = int(ctx.rng.integers(1, n))
    r = ctx.route(ctx.h(f"main{k}")[0])
    goal = int(ctx.world.route_goal[ctx.route(ctx.h("offramp")[-1])])
    v = ctx.u(20.0, 25.0)
    x_e = ctx.u(20, 60)
    ctx.add(r, x_e, v, overrides=dict(goal=goal))
    vh = _highway_speed(ctx)
    for kk in range(n):
        rk = ctx.route(ctx.h(f"main{kk}")[0], ctx.h(f"main{kk}")[-1])
        lane_flow(ctx, rk, 0.0, x_e + 200.0, vh, ctx.u(1.6, 2.2) * (0.7 if kk == 0 else 1.0))
        ctx.spawner(ctx.h(f"main{kk}")[0], 0.2 * ctx.dens, vh)
    ctx.words.update(v=v, lanes=k)


def _merger_slow(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(2, 4))
    ctx.use(roads.highway(n))
    ramp = ctx.route(ctx.h("onramp")[0])
    v = ctx.u(12.0, 15.0)
    ctx.add(ramp, ctx.u(5.0, 25.0), v, overrides=dict(goal=-1))
    vs = ctx.u(7.0, 11.0)
    r0 = ctx.route(ctx.h("main0")[0], ctx.h("main0")[-1])
    ctx.fill(r0, 20.0, 320.0, vs, 1.2)
    for kk in range(n):
        ctx.spawner(ctx.h(f"main{kk}")[0], 0.2 * ctx.dens if kk else 0.15,
                    vs if kk == 0 else 18.0)
    for kk in range(1, n):
        lane_flow(ctx, ctx.route(ctx.h(f"main{kk}")[0]), 0.0, 330.0, 18.0, 1.4)
    ctx.words.update(v=v, vs=vs)


def _sequential_lane_change(ctx: ScenarioContext) -> None:
    n = int(ctx.rng.integers(3, 5))
    ctx.use(roads.straight_road(n, int(ctx.rng.integers(0, 2)), length=420.0))
    r = ctx.route(ctx.h("fwd0")[0])
    target = n - 1 if ctx.rng.random() < 0.6 else n - 2
    goal = int(ctx.world.route_goal[ctx.route(ctx.h(f"fwd{target}")[0])])
    v = ctx.u(9.0, 12.0)
    x_e = ctx.u(70.0, 90.0)
    ctx.add(r, x_e, v, overrides=dict(goal=goal))
    straight_traffic(ctx, n, _n_opp(ctx), LIM * 0.9, base=0.7, ahead=150.0)
    if ctx.rng.random() < 0.3:  # a cyclist at the right of the outer lane
        side_cyclists(ctx, r, [x_e + ctx.u(40.0, 80.0)])
    _street_life(ctx, x_e, False)
    ctx.words.update(v=v, k=target)


SCENARIOS: list[ScenarioSpec] = [
    # Merging
    ScenarioSpec("EnterActorFlow", Ability.MERGING, "junction4_minor_stop",
                 "Enter actor flow: from a stop sign the ego turns right into dense traffic "
                 "heading {dest}, approaching at {v:.0f} m/s.",
                 _junction_turn("right", "minor_stop", flow=0.3, ego_arm="S")),
    ScenarioSpec("HighwayExit", Ability.MERGING, "highway",
                 "Highway exit: the ego crosses {lanes} lane(s) to the right to take the "
                 "off-ramp at {v:.0f} m/s.", _highway_exit),
    ScenarioSpec("MergerIntoSlowTraffic", Ability.MERGING, "highway",
                 "Merger into slow traffic: the ego joins from the on-ramp at {v:.0f} m/s into "
                 "a dense right lane moving at {vs:.0f} m/s.", _merger_slow),
    ScenarioSpec("NonSignalizedJunctionLeftTurn", Ability.MERGING, "junction4_none",
                 "Unsignalized junction left turn: the ego turns left towards {dest} and gives "
                 "way to oncoming traffic, approaching at {v:.0f} m/s.",
                 _junction_turn("left", "none")),
    ScenarioSpec("SignalizedJunctionRightTurn", Ability.MERGING, "junction4_lights",
                 "Signalized junction right turn: the ego turns right towards {dest}, meeting a "
                 "{light} light and crossing pedestrians, at {v:.0f} m/s.",
                 _junction_turn("right", "lights", peds=True)),
    ScenarioSpec("SequentialLaneChange", Ability.MERGING, "straight",
                 "Sequential lane change: the ego moves from the right lane to lane {k} "
                 "through traffic at {v:.0f} m/s.", _sequential_lane_change),
    ScenarioSpec("HighwayCutIn", Ability.MERGING, "highway",
                 "Highway cut-in: {beh} car from the on-ramp cuts in {gap:.0f} m ahead of the "
                 "ego at {v:.0f} m/s.", _highway_cut_in),
    # Overtaking
    ScenarioSpec("Accident", Ability.OVERTAKING, "straight",
                 "Accident: {count} crashed vehicles block the {lane} lane {dist:.0f} m ahead; "
                 "the ego changes lanes to pass at {v:.0f} m/s.",
                 _obstacle_scenario("accident", False)),
    ScenarioSpec("AccidentTwoWays", Ability.OVERTAKING, "straight_two_way",
                 "Accident on a two-way road: {count} crashed vehicles block the lane "
                 "{dist:.0f} m ahead; the ego passes through the opposite lane when it is "
                 "free, at {v:.0f} m/s.", _obstacle_scenario("accident", True)),
    ScenarioSpec("ConstructionObstacle", Ability.OVERTAKING, "straight",
                 "Construction zone {dist:.0f} m ahead in the {lane} lane; the ego changes "
                 "lanes to pass at {v:.0f} m/s.", _obstacle_scenario("construction", False)),
    ScenarioSpec("ConstructionObstacleTwoWays", Ability.OVERTAKING, "straight_two_way",
                 "Construction zone {dist:.0f} m ahead on a two-way road; the ego passes "
                 "through the opposite lane when it is free, at {v:.0f} m/s.",
                 _obstacle_scenario("construction", True)),
    ScenarioSpec("ParkedObstacle", Ability.OVERTAKING, "straight",
                 "Parked obstacle: a car parked {offset:.1f} m into the {lane} lane "
                 "{dist:.0f} m ahead; the ego passes at {v:.0f} m/s.",
                 _obstacle_scenario("parked", False)),
    ScenarioSpec("ParkedObstacleTwoWays", Ability.OVERTAKING, "straight_two_way",
                 "Parked obstacle on a two-way road: a car parked {offset:.1f} m into the lane "
                 "{dist:.0f} m ahead; the ego swerves around it at {v:.0f} m/s.",
                 _obstacle_scenario("parked", True)),
    ScenarioSpec("HazardAtSideLane", Ability.OVERTAKING, "straight",
                 "Hazard at the side of the lane: {count} slow cyclist(s) at {vc:.0f} m/s "
                 "ahead in the {lane} lane; the ego passes at {v:.0f} m/s.",
                 _obstacle_scenario("hazard", False)),
    ScenarioSpec("HazardAtSideLaneTwoWays", Ability.OVERTAKING, "straight_two_way",
                 "Hazard on a two-way road: {count} slow cyclist(s) at {vc:.0f} m/s ahead; the "
                 "ego passes using the opposite lane when it is free, at {v:.0f} m/s.",
                 _obstacle_scenario("hazard", True)),
    # Emergency brake
    ScenarioSpec("DynamicObjectCrossing", Ability.EMERGENCY_BRAKE, "straight_shoulder",
                 "Dynamic object crossing: a pedestrian runs out from behind a parked car in "
                 "front of the ego driving at {v:.0f} m/s.", _dynamic_object_crossing),
    ScenarioSpec("PedestrianCrossing", Ability.EMERGENCY_BRAKE, "straight_crosswalk",
                 "Pedestrian crossing: {count} pedestrians cross at a crosswalk ahead of the "
                 "ego driving at {v:.0f} m/s.", _pedestrian_crossing),
    ScenarioSpec("HardBreakRoute", Ability.EMERGENCY_BRAKE, "straight",
                 "Hard brake: the car {gap:.0f} m ahead brakes at {b:.1f} m/s^2 while the ego "
                 "follows at {v:.0f} m/s.", _hard_break_route),
    ScenarioSpec("StaticCutIn", Ability.EMERGENCY_BRAKE, "straight",
                 "Static cut-in: a car waiting in the right lane cuts in {dist:.0f} m ahead of "
                 "the ego driving at {v:.0f} m/s.", _cut_in(False)),
    ScenarioSpec("ParkingCutIn", Ability.EMERGENCY_BRAKE, "straight_shoulder",
                 "Parking cut-in: a parked car pulls out {dist:.0f} m ahead of the ego driving "
                 "at {v:.0f} m/s.", _cut_in(True)),
    ScenarioSpec("OppositeVehicleRunningRedLight", Ability.EMERGENCY_BRAKE, "junction4_lights",
                 "Opposite vehicle running a red light: a car from the {side} runs its red "
                 "light while the ego crosses on green at {v:.0f} m/s.", _red_light_runner),
    ScenarioSpec("VehicleTurningRoutePedestrian", Ability.EMERGENCY_BRAKE, "junction4_none",
                 "Turning with pedestrians: the ego turns right towards {dest} at {v:.0f} m/s "
                 "and stops for pedestrians crossing its exit.",
                 _junction_turn("right", "none", peds=True)),
    # Give way
    ScenarioSpec("YieldToEmergencyVehicle", Ability.GIVE_WAY, "straight",
                 "Yield to an emergency vehicle approaching {dist:.0f} m behind in the {lane} "
                 "lane; the ego drives at {v:.0f} m/s and moves aside.", _emergency_vehicle),
    ScenarioSpec("InvadingTurn", Ability.GIVE_WAY, "straight_two_way",
                 "Invading turn: {count} oncoming car(s) cut {inv:.1f} m into the ego's lane; "
                 "the ego at {v:.0f} m/s moves over and slows.", _invading_turn),
    # Traffic signs
    ScenarioSpec("SignalizedJunctionLeftTurn", Ability.TRAFFIC_SIGNS, "junction4_lights",
                 "Signalized junction left turn: the ego turns left towards {dest}, meeting a "
                 "{light} light and oncoming traffic, at {v:.0f} m/s.",
                 _junction_turn("left", "lights")),
    ScenarioSpec("PriorityAtJunction", Ability.TRAFFIC_SIGNS, "junction4_lights",
                 "Signalized junction: the ego goes straight towards {dest}, meeting a {light} "
                 "light, at {v:.0f} m/s.", _junction_turn("straight", "lights")),
    ScenarioSpec("NonSignalizedJunctionRightTurn", Ability.TRAFFIC_SIGNS, "junction4_all_stop",
                 "All-way stop: the ego stops at the stop sign, then turns right towards {dest} "
                 "when clear; it approaches at {v:.0f} m/s.",
                 _junction_turn("right", "all_stop")),
    ScenarioSpec("T_Junction", Ability.TRAFFIC_SIGNS, "t_junction_minor_stop",
                 "T junction: the ego stops at the stop sign of the side road and turns left "
                 "towards {dest} through cross traffic; it approaches at {v:.0f} m/s.",
                 _junction_turn("left", "minor_stop", arms="EWS", ego_arm="S")),
]
