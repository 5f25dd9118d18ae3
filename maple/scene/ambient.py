"""Ambient traffic around the ego: density levels, lane flows, queues, parked cars, walkers.

Every generated scene draws a traffic density level (:data:`DENSITY_LEVELS`: light, medium,
dense) in :class:`~maple.scene.scenarios.ScenarioContext`; its factor ``ctx.dens`` scales the
headways of the background flows placed here, so that some scenes are sparse and some have
30-40 agents within 50 m of the ego. The helpers place traffic *around the ego from the first
step* (not only far upstream):

- :func:`lane_flow`: moving vehicles along a route between two arc lengths;
- :func:`straight_traffic`: flows in every lane of both directions of a straight road around
  the ego, plus upstream arrivals;
- :func:`junction_traffic`: queues and approaching flows on every approach, vehicles leaving on
  the exit lanes, arrivals on every arm;
- :func:`parked_cars`: static cars along a parking shoulder;
- :func:`sidewalk_walkers`: pedestrians walking along the sidewalks;
- :func:`side_cyclists`: cyclists riding at the right of a lane.

All draws come from ``ctx.rng``, so scenes stay reproducible.
"""

from __future__ import annotations

import numpy as np

from maple.scene.traffic import SceneBuilder
from maple.scene.types import DT, AgentType, Behavior

DENSITY_LEVELS = (("light", 0.55), ("medium", 1.0), ("dense", 1.7))
DENSITY_P = (0.3, 0.4, 0.3)
SHOULDER_D = -3.0  # lateral offset of a parked car on the shoulder from lane 0's centre
APPROACH_SPAN = 60.0  # m before a junction's stop line that approach flows cover
EXIT_SPAN = 45.0  # m beyond a junction that exit flows cover
HORIZON = 140.0  # m ahead of the ego where oncoming arrivals enter the log


def draw_density(rng: np.random.Generator) -> tuple[str, float]:
    """A density level ``(name, factor)`` of :data:`DENSITY_LEVELS`."""
    i = int(rng.choice(len(DENSITY_LEVELS), p=DENSITY_P))
    return DENSITY_LEVELS[i]


def lane_flow(ctx: SceneBuilder, route: int, s0: float, s1: float, speed: float,
              base: float = 1.0, **kw) -> list[int]:
    """Vehicles along ``route`` between ``s0`` and ``s1`` at density ``base * ctx.dens``."""
    if s1 <= s0:
        return []
    return ctx.fill(route, max(s0, 0.0), s1, speed, base * getattr(ctx, "dens", 1.0), **kw)


def arrivals(ctx: SceneBuilder, lane_id: int, speed: float, base: float = 1.0,
             start_step: int = 10) -> None:
    """Upstream arrivals on source lane ``lane_id`` at a rate matching the density."""
    dens = base * getattr(ctx, "dens", 1.0)
    rate = 1.0 / (2.0 / max(dens, 1e-3) + 7.6 / max(speed, 1.0))
    ctx.spawner(lane_id, rate, speed, start_step=start_step)


def straight_traffic(ctx: SceneBuilder, n_lanes: int, n_opp: int, speed: float,
                     base: float = 1.0, skip: tuple[int, ...] = (), behind: float = 90.0,
                     ahead: float = 110.0, opp_s0: float | None = None,
                     opp_spawn: int = 10, opp_base: float | None = None,
                     spawn: bool = True) -> None:
    """Flows in every lane of a straight road around the ego (agent 0, on a forward lane).

    Forward lanes not in ``skip`` get vehicles from ``behind`` metres behind the ego to
    ``ahead`` metres ahead of its start; opposite lanes from ``opp_s0`` (their arc length,
    with arrivals from the far end from step ``opp_spawn``) or by default from ``HORIZON``
    ahead of the ego (later arrivals entering the log there), to 40 m behind the ego, so that
    oncoming traffic (at ``opp_base`` density) meets the ego all through the windows."""
    lay = ctx.layout
    length = lay.info["length"]
    x_e = float(ctx.agents[0].s)
    for k in range(n_lanes):
        h = lay.handles[f"fwd{k}"]
        if k not in skip:
            lane_flow(ctx, ctx.route(h[0]), x_e - behind, min(x_e + ahead, length - 15.0),
                      speed, base)
        if spawn:
            arrivals(ctx, h[0], speed, 0.5 * base)
    ob = base if opp_base is None else opp_base
    v_e = float(ctx.agents[0].v)
    for k in range(n_opp):
        h = lay.handles[f"opp{k}"]
        r = ctx.route(h[0])
        if opp_s0 is not None:  # a given oncoming platoon, then arrivals from the far end
            lane_flow(ctx, r, opp_s0, length - x_e + 40.0, speed, ob)
            if spawn:
                arrivals(ctx, h[0], speed, ob, start_step=opp_spawn)
            continue
        # oncoming vehicles up to the sensor horizon, then arrivals entering at the horizon
        lane_flow(ctx, r, max(5.0, length - x_e - HORIZON), length - x_e + 40.0, speed, ob)
        if spawn:
            dens = ob * getattr(ctx, "dens", 1.0)
            rate = 1.0 / (2.0 / max(dens, 1e-3) + 7.6 / max(speed, 1.0))
            ctx.horizon_arrivals(r, rate, speed,
                                 lambda t: length - (x_e + v_e * t + HORIZON), start_step=5)


def parked_cars(ctx: SceneBuilder, s0: float, s1: float, occupancy: float | None = None,
                avoid: tuple[tuple[float, float], ...] = ()) -> list[int]:
    """Static cars on the parking shoulder (right of forward lane 0) between x = s0 and s1,
    every few metres with probability ``occupancy`` (default: from the density), never in the
    ``avoid`` intervals."""
    if "fwd0" not in ctx.layout.handles:
        return []
    occ = min(0.25 + 0.3 * getattr(ctx, "dens", 1.0), 0.85) if occupancy is None else occupancy
    r = ctx.route(ctx.layout.handles["fwd0"][0])
    out = []
    s = s0 + float(ctx.rng.uniform(0.0, 6.0))
    while s < s1:
        ln, wd = ctx.size(AgentType.CAR)
        if ctx.rng.random() < occ and not any(a - ln / 2 < s < b + ln / 2 for a, b in avoid):
            out.append(ctx.add(r, s, 0.0, AgentType.CAR, Behavior.UNKNOWN, static=True,
                               d=SHOULDER_D + float(ctx.rng.uniform(-0.15, 0.15)),
                               length=ln, width=wd))
        s += ln + float(ctx.rng.uniform(1.2, 3.5))
    return out


def _walker(ctx: SceneBuilder, route: int, s: float) -> int:
    v = float(ctx.rng.uniform(1.0, 1.5))
    return ctx.add(route, s, v, AgentType.PEDESTRIAN)


def sidewalk_walkers(ctx: SceneBuilder, names: list[str], count: int, s_range: tuple[float, float],
                     avoid: tuple[tuple[float, float], ...] = ()) -> list[int]:
    """``count`` pedestrians walking along the walk paths ``names`` (sidewalks), at arc
    lengths in ``s_range`` (clipped so that they do not reach the path's end within the
    scene), at least 3 m apart on one path; ``avoid`` holds arc-length intervals to keep out
    of, per path (as ``(lo, hi)`` along each path)."""
    names = [nm for nm in names if nm in ctx.layout.walk_paths]
    if not names or count <= 0:
        return []
    taken: dict[str, list[float]] = {}
    out = []
    for _ in range(count * 3):
        if len(out) >= count:
            break
        nm = names[int(ctx.rng.integers(len(names)))]
        r = ctx.walk_route(nm)  # type: ignore[attr-defined]
        top = min(s_range[1], float(ctx.world.length[r]) - 1.8 * ctx.num_steps * DT - 2.0)
        if top <= s_range[0]:
            continue
        s = float(ctx.rng.uniform(s_range[0], top))
        if any(a - 1.0 < s < b + 1.0 for a, b in avoid):
            continue
        if any(abs(s - q) < 3.0 for q in taken.get(nm, [])):
            continue
        taken.setdefault(nm, []).append(s)
        out.append(_walker(ctx, r, s))
    return out


def side_cyclists(ctx: SceneBuilder, route: int, s_positions: list[float]) -> list[int]:
    """Cyclists riding at the right of the lane of ``route`` at the given arc lengths (where
    the lane is free 15 m ahead and 25 m behind)."""
    out = []
    for s in s_positions:
        vc = float(ctx.rng.uniform(4.0, 6.0))
        if not ctx.free(route, s, 1.8, 15.0, 25.0):
            continue
        out.append(ctx.add(route, s, vc, AgentType.CYCLIST, Behavior.RULE_COMPLIANT, d=-1.0,
                           overrides=dict(speed_factor=vc, can_overtake=False,
                                          can_change_lanes=False)))
    return out


def _routes_through(ctx: SceneBuilder, lane_id: int) -> list[int]:
    return [r for r in ctx.world.routes_through([lane_id])]


def junction_traffic(ctx: SceneBuilder, ego_arm: str, n_in: int, speed: float,
                     base: float = 1.0, skip_lanes: tuple[str, ...] = (),
                     queue: bool = True, exits: bool = True, spawn_step: int = 5,
                     flow_boost: dict[str, float] | None = None) -> None:
    """Traffic on every arm of a junction but the ego's approach: on each approach lane (not in
    ``skip_lanes``, e.g. ``"in_S0"``) a short queue at the stop line (``queue``) and a flow
    behind it, each vehicle on a random route from that lane; vehicles leaving on every exit
    lane (``exits``, the ego's arm included); arrivals from ``spawn_step``. ``flow_boost``
    scales the density per arm letter."""
    lay = ctx.layout
    arm_len = float(lay.info["arm_length"])
    dens = base * getattr(ctx, "dens", 1.0)
    arms = sorted({h[3] for h in lay.handles if h.startswith("in_")})
    for a in arms:
        boost = (flow_boost or {}).get(a, 1.0)
        for k in range(n_in):
            name = f"in_{a}{k}"
            if name not in lay.handles:
                continue
            src = lay.handles[name][0]
            routes = ctx.routes_from(src)
            if a != ego_arm and name not in skip_lanes:
                _approach(ctx, routes, arm_len, speed, dens * boost, queue)
            if name not in skip_lanes:  # arrivals entering the log 30 m before the flow's end
                dens_a = base * boost * 0.4 * getattr(ctx, "dens", 1.0)
                rate = 1.0 / (2.0 / max(dens_a, 1e-3) + 7.6 / max(speed, 1.0))
                s_in = max(arm_len - APPROACH_SPAN - 30.0, 0.0)
                ctx.horizon_arrivals(routes, rate, speed, lambda t, s_in=s_in: s_in,
                                     start_step=spawn_step)
        if exits:
            for k in range(n_in + 2):
                name = f"out_{a}{k}"
                if name not in lay.handles:
                    continue
                lid = lay.handles[name][0]
                rs = _routes_through(ctx, lid)
                rs = [r for r in rs if lay.handles.get(f"in_{a}0", [-1])[0] not in
                      ctx.world.routes[r]]
                if not rs:
                    continue
                r = rs[int(ctx.rng.integers(len(rs)))]
                li = ctx.world.map.lane_index()[lid]
                s_out = float(ctx.world.lane_start[r, li])
                lane_flow(ctx, r, s_out + 6.0, s_out + EXIT_SPAN, speed * 0.85,
                          base * boost * 0.8)


def _approach(ctx: SceneBuilder, routes: list[int], arm_len: float, speed: float,
              dens: float, queue: bool) -> None:
    """A queue at the stop line (length by density) and a flow upstream on one approach."""
    rng = ctx.rng
    s = arm_len - 1.0  # front of the first car at 1 m before the stop line
    if queue:
        n_q = int(rng.poisson(1.2 * dens))
        for _ in range(min(n_q, 5)):
            r = routes[int(rng.integers(len(routes)))]
            ln, wd = ctx.size(AgentType.CAR)
            c = s - ln / 2
            if ctx.free(r, c, ln, 1.5, 1.5):
                ctx.add(r, c, 0.0, AgentType.CAR, length=ln, width=wd)
            s = c - ln / 2 - float(rng.uniform(2.5, 4.0))
    s -= float(rng.uniform(8.0, 20.0)) / max(dens, 0.3)
    while s > max(arm_len - APPROACH_SPAN, 5.0):
        r = routes[int(rng.integers(len(routes)))]
        ln, wd = ctx.size(AgentType.CAR)
        # slow enough to stop at the stop line at 2 m/s^2
        v = min(speed * float(rng.uniform(0.85, 1.0)),
                float(np.sqrt(2 * 2.0 * max(arm_len - s - ln / 2 - 4.0, 0.0))))
        if ctx.free(r, s, ln, 6.0 + v, 6.0 + v):
            ctx.add(r, s, v, AgentType.CAR, length=ln, width=wd)
        s -= ln + 3.0 + v * float(rng.uniform(1.2, 2.8)) / max(dens, 0.3) + 2.0
