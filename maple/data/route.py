"""Shared helpers of the real-data loaders: kinematics of logged tracks and the ego's route.

Every loader (Argoverse 2, WOMD, Bench2Drive) turns logged positions into the same per-step
``[x, y, yaw, speed, accel]`` states and derives the ego's route the same way:

- :func:`signed_speed`: ``|v|`` signed by the alignment of the velocity with the heading
  (negative when reversing).
- :func:`velocity_from_positions`: finite differences of positions, only across valid
  consecutive steps (for sources without a usable velocity, e.g. CARLA walkers).
- :func:`accel_from_speed`: central differences of speed where both neighbours are valid, 0
  elsewhere (edges of the log and of every valid run, isolated steps).
- :func:`fill_invalid`: gives invalid steps the value of the nearest valid step, so that every
  stored number is finite and plausible (read them through ``valid`` anyway).
- :func:`ego_route`: the route polyline (the ego's valid positions, thinned), the lanes it drives
  through in order (nearest lane per step, with hysteresis) and a navigation command per step.

Navigation commands (CARLA ``RoadOption`` values, :class:`~maple.scene.types.Command`) are derived
from the lanes the ego drives through. The command at step ``s`` looks ``lookahead`` metres ahead
along the ego's own path, so that a turn is announced before the junction, as CARLA's
``command_near`` is:

- the first *turn lane* ahead gives LEFT / RIGHT (heading change of its centerline beyond
  +-30 degrees) or STRAIGHT. Turn lanes are the intersection lanes; where a map flags no lane as
  in an intersection (WOMD) a lane turning by more than 45 degrees over less than 50 m counts.
- a move to a neighbour lane ahead gives CHANGELANELEFT / CHANGELANERIGHT: to the lane's
  ``left_neighbor`` / ``right_neighbor``, or, where the map has no neighbours, to a parallel lane
  that is neither a successor nor a predecessor (the side from the cross product).
- otherwise LANEFOLLOW.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maple.data.config import SampleConfig
from maple.errors import SceneFormatError
from maple.geometry.planar import Segments, dedupe_points, polyline_length, wrap_angle
from maple.scene.types import (
    AgentTracks,
    Command,
    Lane,
    LaneType,
    Scene,
    SceneMap,
    SceneMeta,
    validate_scene,
)

MAX_LANE_DISTANCE = 3.0  # m: farther than this from every lane, a step has no lane
SWITCH_MARGIN = 0.5  # m: another lane must be this much closer before the ego "switches"
HEADING_WEIGHT = 3.0  # m of cost per unit of (1 - cos(heading difference))
TURN_ANGLE = np.deg2rad(30.0)  # heading change of a turn lane beyond which it is LEFT / RIGHT
INFERRED_TURN_ANGLE = np.deg2rad(45.0)  # for maps without intersection flags
INFERRED_TURN_MAX_LENGTH = 50.0  # m
LOOKAHEAD = 15.0  # m along the ego's path for commands
ROUTE_SPACING = 1.0  # m between consecutive route polyline points


def signed_speed(vx: np.ndarray, vy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``|v|`` with the sign of ``cos(angle(v) - yaw)``: negative when moving backwards."""
    vx, vy, yaw = (np.asarray(v, dtype=np.float64) for v in (vx, vy, yaw))
    along = vx * np.cos(yaw) + vy * np.sin(yaw)
    return np.where(along < 0.0, -1.0, 1.0) * np.hypot(vx, vy)


def velocity_from_positions(xy: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """(S, 2) velocity from (S, 2) positions: central differences where both neighbours are
    valid, one-sided where one is, zero for isolated valid steps and at invalid steps."""
    xy = np.asarray(xy, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    S = len(valid)
    vel = np.zeros((S, 2))
    if S < 2:
        return vel
    prev_ok = np.zeros(S, bool)
    next_ok = np.zeros(S, bool)
    prev_ok[1:] = valid[1:] & valid[:-1]
    next_ok[:-1] = valid[:-1] & valid[1:]
    fwd = np.zeros((S, 2))
    fwd[:-1] = (xy[1:] - xy[:-1]) / dt
    bwd = np.zeros((S, 2))
    bwd[1:] = (xy[1:] - xy[:-1]) / dt
    both = prev_ok & next_ok
    vel[both] = 0.5 * (fwd[both] + bwd[both])
    only_next = next_ok & ~prev_ok
    vel[only_next] = fwd[only_next]
    only_prev = prev_ok & ~next_ok
    vel[only_prev] = bwd[only_prev]
    return vel


def accel_from_speed(speed: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """(S,) acceleration: ``(v[s+1] - v[s-1]) / (2 dt)`` where steps s-1, s, s+1 are all valid,
    0 elsewhere (log edges, the first and last step of every valid run, invalid steps)."""
    speed = np.asarray(speed, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    acc = np.zeros(len(speed))
    if len(speed) < 3:
        return acc
    ok = valid[1:-1] & valid[:-2] & valid[2:]
    acc[1:-1] = np.where(ok, (speed[2:] - speed[:-2]) / (2.0 * dt), 0.0)
    return acc


def fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Copy of ``values`` (S, ...) where each invalid step holds its nearest valid step's value
    (the earlier one on a tie); unchanged when no step is valid."""
    values = np.array(values, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    idx = np.flatnonzero(valid)
    if len(idx) == 0 or len(idx) == len(valid):
        return values
    steps = np.arange(len(valid))
    pos = np.searchsorted(idx, steps).clip(1, len(idx) - 1)
    left, right = idx[pos - 1], idx[pos]
    nearest = np.where(np.abs(steps - left) <= np.abs(right - steps), left, right)
    nearest = np.where(steps < idx[0], idx[0], np.where(steps > idx[-1], idx[-1], nearest))
    return values[nearest]


def thin_polyline(points: np.ndarray, spacing: float = ROUTE_SPACING) -> np.ndarray:
    """Keeps the first point, every point at least ``spacing`` from the last kept one, and the
    last point (if it differs from the last kept one)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) <= 1:
        return pts.copy()
    kept = [pts[0]]
    for p in pts[1:]:
        if np.hypot(*(p - kept[-1])) >= spacing:
            kept.append(p)
    if np.hypot(*(pts[-1] - kept[-1])) > 1e-6:
        kept.append(pts[-1])
    return np.array(kept)


def polyline_heading(points: np.ndarray) -> tuple[float, float]:
    """Heading (rad) of the first and of the last segment of a polyline with >= 2 points."""
    d0 = points[1] - points[0]
    d1 = points[-1] - points[-2]
    return float(np.arctan2(d0[1], d0[0])), float(np.arctan2(d1[1], d1[0]))


# --------------------------------------------------------------------------------------------
# Lane matching


def _lane_costs(segs: Segments, heading: np.ndarray, num_lanes: int, p: np.ndarray, yaw: float
                ) -> np.ndarray:
    """(L,) cost of each lane (the owners of ``segs``, with segment ``heading``) for a vehicle at
    ``p`` heading ``yaw``: distance to the centerline plus a heading penalty; inf for lanes
    running against ``yaw``."""
    costs = np.full(num_lanes, np.inf)
    if len(segs.a) == 0:
        return costs
    dist = segs.dist_to_each(p)
    cosd = np.cos(heading - yaw)
    seg_cost = np.where(cosd > 0.0, dist + HEADING_WEIGHT * (1.0 - cosd), np.inf)
    np.minimum.at(costs, segs.owner, seg_cost)
    return costs


def lane_per_step(xy: np.ndarray, yaw: np.ndarray, valid: np.ndarray,
                  lanes: list[Lane]) -> list[int | None]:
    """The lane id the ego is on at each step (None where invalid or off every lane).

    Bike lanes are ignored when the map has other lanes. The ego keeps its lane until another
    lane is :data:`SWITCH_MARGIN` closer (or the current one is farther than
    :data:`MAX_LANE_DISTANCE`); a lane held only until a sibling (a lane with the same
    predecessor) proves the right branch is relabelled as that sibling.
    """
    usable = [ln for ln in lanes if ln.lane_type != LaneType.BIKE] or list(lanes)
    S = len(valid)
    out: list[int | None] = [None] * S
    if not usable:
        return out
    segs = Segments.of([np.asarray(ln.centerline, dtype=np.float64) for ln in usable])
    heading = segs.heading
    ids = [ln.id for ln in usable]
    current: int | None = None
    for s in range(S):
        if not valid[s]:
            continue
        costs = _lane_costs(segs, heading, len(usable), np.asarray(xy[s], dtype=np.float64),
                            float(yaw[s]))
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]) or costs[best] > MAX_LANE_DISTANCE:
            current = None
            continue
        if current is None or costs[current] > MAX_LANE_DISTANCE or \
                costs[best] < costs[current] - SWITCH_MARGIN:
            current = best
        out[s] = ids[current]
    return _relabel_false_branches(out, {ln.id: ln for ln in usable})


def _runs(seq: list[int | None]) -> list[tuple[int | None, int, int]]:
    """(value, start, stop) of consecutive equal values."""
    runs: list[tuple[int | None, int, int]] = []
    for s, v in enumerate(seq):
        if runs and runs[-1][0] == v:
            runs[-1] = (v, runs[-1][1], s + 1)
        else:
            runs.append((v, s, s + 1))
    return runs


def _relabel_false_branches(seq: list[int | None], by_id: dict[int, Lane]) -> list[int | None]:
    out = list(seq)
    runs = [r for r in _runs(seq) if r[0] is not None]
    for k in range(len(runs) - 1):
        x, y = runs[k][0], runs[k + 1][0]
        lx, ly = by_id[x], by_id[y]
        if y in lx.successors or x in ly.predecessors:
            continue
        siblings = bool(set(lx.predecessors) & set(ly.predecessors))
        if siblings and runs[k][2] == runs[k + 1][1]:
            for s in range(runs[k][1], runs[k][2]):
                out[s] = y
    return out


def dedupe(seq: list[int | None]) -> list[int]:
    """Lane ids in order of driving, consecutive repeats and gaps removed."""
    out: list[int] = []
    for v in seq:
        if v is not None and (not out or out[-1] != v):
            out.append(v)
    return out


# --------------------------------------------------------------------------------------------
# Commands


def turn_command(lane: Lane) -> Command:
    """LEFT / RIGHT / STRAIGHT from the heading change along a lane's centerline."""
    h0, h1 = polyline_heading(np.asarray(lane.centerline, dtype=np.float64))
    turn = float(wrap_angle(h1 - h0))
    if turn > TURN_ANGLE:
        return Command.LEFT
    if turn < -TURN_ANGLE:
        return Command.RIGHT
    return Command.STRAIGHT


def _is_turn_lane(lane: Lane, flags_known: bool) -> bool:
    if flags_known:
        return bool(lane.is_intersection)
    c = np.asarray(lane.centerline, dtype=np.float64)
    h0, h1 = polyline_heading(c)
    return abs(float(wrap_angle(h1 - h0))) > INFERRED_TURN_ANGLE and \
        polyline_length(c) < INFERRED_TURN_MAX_LENGTH


def _lane_change(a: Lane, b: Lane) -> Command | None:
    """CHANGELANELEFT / RIGHT when moving from lane ``a`` to lane ``b`` is a lane change."""
    if a.left_neighbor == b.id or b.right_neighbor == a.id:
        return Command.CHANGELANELEFT
    if a.right_neighbor == b.id or b.left_neighbor == a.id:
        return Command.CHANGELANERIGHT
    if b.id in a.successors or a.id in b.successors or b.id in a.predecessors:
        return None
    if a.left_neighbor is not None or a.right_neighbor is not None:
        return None  # the map knows a's neighbours and b is not one of them
    ca, cb = (np.asarray(x.centerline, dtype=np.float64) for x in (a, b))
    ha, _ = polyline_heading(ca)
    hb, _ = polyline_heading(cb)
    if np.cos(ha - hb) < np.cos(np.deg2rad(30.0)):
        return None
    # side of b's nearest point relative to a's direction there
    d2 = ((ca[:, None, :] - cb[None, :, :]) ** 2).sum(-1)
    i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
    i = min(i, len(ca) - 2)
    da = ca[i + 1] - ca[i]
    off = cb[j] - ca[i]
    gap = float(np.sqrt(d2.min()))
    if gap < 1.0 or gap > 6.0:
        return None
    cross = da[0] * off[1] - da[1] * off[0]
    return Command.CHANGELANELEFT if cross > 0 else Command.CHANGELANERIGHT


def commands_from_lanes(xy: np.ndarray, valid: np.ndarray, lane_steps: list[int | None],
                        lanes: list[Lane], lookahead: float = LOOKAHEAD) -> np.ndarray:
    """(S,) int8 commands from the per-step lanes of the ego (see the module docstring)."""
    S = len(valid)
    by_id = {ln.id: ln for ln in lanes}
    flags_known = any(ln.is_intersection for ln in lanes)
    event: list[Command | None] = [None] * S
    prev: int | None = None
    for s in range(S):
        cur = lane_steps[s]
        if cur is None:
            continue
        lane = by_id[cur]
        if _is_turn_lane(lane, flags_known):
            event[s] = turn_command(lane)
        elif prev is not None and prev != cur:
            event[s] = _lane_change(by_id[prev], lane)
        prev = cur
    xy = np.asarray(xy, dtype=np.float64)
    step_len = np.zeros(S)
    ok = np.asarray(valid[1:], bool) & np.asarray(valid[:-1], bool)
    step_len[1:] = np.where(ok, np.hypot(*(xy[1:] - xy[:-1]).T), 0.0)
    along = np.cumsum(step_len)
    cmds = np.full(S, int(Command.LANEFOLLOW), np.int8)
    for s in range(S):
        for k in range(s, S):
            if along[k] - along[s] > lookahead:
                break
            if event[k] is not None:
                cmds[s] = int(event[k])
                break
    return cmds


def route_point_commands(m: SceneMap, route: np.ndarray, route_lanes: list[int]) -> np.ndarray:
    """(P,) commands at the points of ``route`` (driven along it, as a logged ego's commands
    come from its path): the lane of each point among ``route_lanes``, then
    :func:`maple.data.route.commands_from_lanes`."""
    lanes = [m.lane(j) for j in route_lanes]
    d = np.diff(route, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate([yaw, yaw[-1:]])
    valid = np.ones(len(route), bool)
    steps = lane_per_step(route, yaw, valid, lanes)
    return commands_from_lanes(route, valid, steps, lanes)


@dataclass
class EgoRoute:
    """The ego's route: ``route`` (P, 2) polyline, ``route_lanes`` lane ids in driving order,
    ``commands`` (S,) int8 :class:`~maple.scene.types.Command`, ``lane_steps`` lane per step."""

    route: np.ndarray
    route_lanes: list[int]
    commands: np.ndarray
    lane_steps: list[int | None]


def ego_route(xy: np.ndarray, yaw: np.ndarray, valid: np.ndarray, lanes: list[Lane],
              spacing: float = ROUTE_SPACING, lookahead: float = LOOKAHEAD) -> EgoRoute:
    """Route polyline, lane sequence and commands from the ego's logged path on a lane map."""
    valid = np.asarray(valid, dtype=bool)
    xy = np.asarray(xy, dtype=np.float64)
    route = thin_polyline(xy[valid], spacing)
    steps = lane_per_step(xy, np.asarray(yaw, dtype=np.float64), valid, lanes)
    cmds = commands_from_lanes(xy, valid, steps, lanes, lookahead)
    return EgoRoute(route=route, route_lanes=dedupe(steps), commands=cmds, lane_steps=steps)


def dropped_notes(dropped: dict[str, list[str]], known: tuple[str, ...] = ()) -> list[str]:
    """One note per object type an importer dropped: how many and which ids (``known``: the
    format's own types without an agent class; others are called unknown)."""
    notes = []
    for otype, oids in sorted(dropped.items()):
        kind = "type" if otype.lower() in known else "unknown type"
        more = ", ..." if len(oids) > 8 else ""
        notes.append(f"dropped {len(oids)} object{'s' * (len(oids) != 1)} of {kind} {otype!r} "
                     f"(ids {', '.join(oids[:8])}{more})")
    return notes


def logged_scene(meta: SceneMeta, scene_map: SceneMap, agents: AgentTracks, ego_index: int,
                 source: Path) -> Scene:
    """A validated Scene from a real log: the ego's route and commands from its logged path on
    ``scene_map``; a failed check is reported against ``source``."""
    ego = agents.states[ego_index]
    er = ego_route(ego[:, 0:2], ego[:, 2], agents.valid[ego_index], scene_map.lanes)
    scene = Scene(meta=meta, map=scene_map, agents=agents, ego_index=ego_index,
                  route_lanes=er.route_lanes, route=er.route, commands=er.commands)
    try:
        validate_scene(scene)
    except SceneFormatError as err:
        raise err.with_source(source) from None
    return scene


# --------------------------------------------------------------------------------------------
# The lane-level route the model is given (SampleConfig.route_source = "lanes")

LATERAL_JOIN = 1.0  # m: a lane starting farther than this from the route's end is a lane change


def lane_route(scene_map: SceneMap, route_lanes: list[int]) -> np.ndarray | None:
    """The ego's route as a route planner gives it: the centrelines of ``route_lanes`` in
    order, as one polyline (K, 2) thinned to :data:`ROUTE_SPACING`; None when fewer than one
    known lane remains.

    A lane that continues the previous one (its start within :data:`LATERAL_JOIN` of the
    route's end) is appended. A lane beside the previous one (a lane change) takes over at
    the middle of the stretch the two lanes run side by side: the route leaves the previous
    centreline there and joins the new one at its nearest point. Where the ego changed lanes
    is not used (that would tell the model where the logged expert swerved), only the lanes.
    """
    by_id = {ln.id: ln for ln in scene_map.lanes}
    lanes = [by_id[i] for i in route_lanes if i in by_id]
    if not lanes:
        return None
    from maple.geometry.planar import arc_length, interp_polyline, project

    pieces: list[np.ndarray] = [np.asarray(lanes[0].centerline, float)]
    for ln in lanes[1:]:
        cl = np.asarray(ln.centerline, float)
        if len(cl) < 2:
            continue
        prev = pieces[-1]
        if np.hypot(*(cl[0] - prev[-1])) <= LATERAL_JOIN or len(prev) < 2:
            pieces.append(cl)
            continue
        # side by side: the stretch of prev that cl covers, switched at its middle
        cum = arc_length(prev)
        s0 = project(cl[0], prev, cum)[0]
        s1 = project(cl[-1], prev, cum)[0]
        s_mid = 0.5 * (s0 + s1)
        if s1 - s0 < 1e-3:  # no overlap: join the new lane at its start
            pieces.append(cl)
            continue
        cut = interp_polyline(prev, np.array([s_mid]), cum)[0]
        keep = prev[cum < s_mid]
        pieces[-1] = np.concatenate([keep, cut[None]], 0) if len(keep) else cut[None]
        ccum = arc_length(cl)
        sj = project(cut, cl, ccum)[0]
        pieces.append(np.concatenate([interp_polyline(cl, np.array([sj]), ccum),
                                      cl[ccum > sj]], 0))
    pts = dedupe_points(np.concatenate(pieces, 0))
    if len(pts) < 2:
        return None
    return thin_polyline(pts)


def input_route(scene: Scene, config: SampleConfig) -> np.ndarray:
    """The ego route polyline (K, 2), world frame, that the model is given (the route tokens,
    the raster's route channel, the ego's reference route of the rewards):
    ``config.route_source == "lanes"`` (default) the centrelines of the scene's route lanes
    (:func:`maple.data.route.lane_route`), as a route planner gives it, falling back to
    ``scene.route`` where the route lanes are missing; ``"driven"`` (privileged) the scene's
    route polyline itself, which in generated and logged scenes is the path the ego drove."""
    if config.route_source == "lanes":
        pts = lane_route(scene.map, list(scene.route_lanes))
        if pts is not None:
            return pts
    return np.asarray(scene.route, np.float64)
