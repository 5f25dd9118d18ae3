"""Waymo Open Motion scenes in GPUDrive / Nocturne JSON -> :class:`~maple.scene.types.Scene`.

Input: one JSON file with ``scenario_id``, ``objects``, ``roads``, ``tl_states`` and
``metadata.sdc_track_index`` (91 steps at 10 Hz in WOMD).

Agents
    Every object gives per-step ``position`` ({x, y, z}), ``heading`` (radians), ``velocity``
    ({x, y}) and ``valid``, plus ``length``, ``width``, ``type`` and ``id``. Invalid steps hold
    the placeholder -10000: they are never read; the stored values there are copies of the
    nearest valid step (speed and acceleration 0). A valid step holding the placeholder in any
    field (position x or y, heading, velocity x or y; or a box size) is an error. Types:
    vehicle -> car (truck when longer than 7 m), pedestrian, cyclist; other types ("other",
    "unset", and unknown names, each counted in the scene's ``meta.notes``) and objects with no
    valid step are dropped (the ego is always kept, as a car if its type is not one of these).
    Glitches in valid data (a velocity spike, a jump) are kept and flagged by
    :mod:`maple.scene.plausibility` (``maple scenes info`` counts them). A non-positive length
    or width (a few WOMD boxes) is replaced by the type's default (car 4.5 x 2.0, pedestrian
    0.8 x 0.8, cyclist 2.0 x 0.8).
    Speed is ``|velocity|`` signed by its alignment with the heading; acceleration the central
    difference of speed across valid consecutive steps (0 at the edges). The ego is
    ``objects[metadata.sdc_track_index]``.

Map
    - ``lane`` -> :class:`Lane` (id = the road's ``id``) with its centerline; no boundaries (the
      format has none). ``map_element_id`` 1 (freeway) and 2 (surface street) give VEHICLE, 3
      BIKE, anything else (0: undefined) UNKNOWN. The format drops WOMD's lane connectivity, so
      successors / predecessors are *inferred*: lane B follows lane A when B's first point lies
      within :data:`CONNECT_DISTANCE` (0.5 m) of A's last point and their directions there
      differ by less than 60 degrees. No neighbours are inferred; no lane is flagged as in an
      intersection (commands use the turn-lane fallback of :mod:`maple.data.route`).
    - ``road_edge`` -> road edges; ``crosswalk`` -> crosswalk polygons.
    - ``stop_sign`` -> :class:`StopSign` at its point, attached to the nearest lane *end* within
      :data:`STOP_SIGN_RADIUS` (8 m: signs stand on the kerb, 2-6 m from the lane ends in the
      sample), and to the lanes ending at that same point (the format drops WOMD's controlled
      lanes); no lane when none is that close.
    - ``tl_states`` (``{lane_id: {"state": [...], "x": [...], "y": [...], "time_index": [...]}}``,
      empty in many files) -> one :class:`TrafficLight` per controlled lane: position and stop
      point = the logged stop point, lane_ids = [lane] (if the lane is in the map), per-step
      states by name or WOMD integer code (stop -> red, caution -> yellow, go -> green, arrow
      and flashing variants alike, unknown / missing steps -> unknown).
    - ``road_line``, ``driveway``, ``speed_bump``: dropped (no field for them).
    - Drivable area: WOMD has none, and none is made up: ``drivable_areas`` stays empty.

Route
    :func:`maple.data.route.ego_route` on the ego's logged path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from maple.data import route as rt
from maple.errors import SceneFormatError
from maple.scene.bounds import check_count, check_steps
from maple.scene.fields import FieldReader, read_json
from maple.scene.types import (
    DT,
    Ability,
    AgentTracks,
    AgentType,
    Lane,
    LaneType,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopSign,
    TrafficLight,
)

INVALID_VALUE = -10000.0  # the format's placeholder at invalid steps
TRUCK_LENGTH = 7.0  # m: vehicles longer than this are trucks
CONNECT_DISTANCE = 0.5  # m between a lane's end and its successor's start
CONNECT_ANGLE = np.deg2rad(60.0)
STOP_SIGN_RADIUS = 8.0  # m from a stop sign (on the kerb) to the lane end it controls

KNOWN_OTHER_TYPES = ("other", "unset")  # WOMD's own types without an agent class
AGENT_TYPES = {"vehicle": AgentType.CAR, "pedestrian": AgentType.PEDESTRIAN,
               "cyclist": AgentType.CYCLIST}
DEFAULT_SIZE = {AgentType.CAR: (4.5, 2.0), AgentType.TRUCK: (10.0, 2.6),
                AgentType.PEDESTRIAN: (0.8, 0.8), AgentType.CYCLIST: (2.0, 0.8)}
LANE_TYPES = {1: LaneType.VEHICLE, 2: LaneType.VEHICLE, 3: LaneType.BIKE}
LIGHT_STATES = {
    "unknown": LightState.UNKNOWN,
    "stop": LightState.RED, "arrow_stop": LightState.RED, "flashing_stop": LightState.RED,
    "caution": LightState.YELLOW, "arrow_caution": LightState.YELLOW,
    "flashing_caution": LightState.YELLOW,
    "go": LightState.GREEN, "arrow_go": LightState.GREEN,
}
# WOMD's TrafficSignalLaneState integers, for files that store them instead of names
STEPS = "entries (one per step)"  # how per-step lists are named in length errors
LIGHT_STATE_CODES = ("unknown", "arrow_stop", "arrow_caution", "arrow_go", "stop", "caution",
                     "go", "flashing_stop", "flashing_caution")


def load_womd(path: str | Path) -> Scene:
    """Loads one GPUDrive-format WOMD scene as a validated :class:`Scene`.

    Raises :class:`SceneFormatError` naming the file and the field on bad input.
    """
    path = Path(path)
    r = FieldReader(path)
    d = r.obj(read_json(path, allow_gzip=False), "<root>")
    objects = r.list(r.key(d, "objects", ""), "objects")
    if not objects:
        raise r.fail("objects", "no objects (the ego is missing)")
    md = r.obj(r.key(d, "metadata", ""), "metadata")
    sdc = r.int(r.key(md, "sdc_track_index", "metadata"), "metadata.sdc_track_index")
    if not 0 <= sdc < len(objects):
        raise r.fail("metadata.sdc_track_index",
                     f"ego index {sdc} out of range for {len(objects)} objects")
    first = r.obj(objects[0], "objects[0]")
    S = len(r.list(r.key(first, "position", "objects[0]"), "objects[0].position"))
    if S < 1:
        raise r.fail("objects[0].position", "no time steps")
    try:  # counts first (maple.limits): nothing of size objects x steps is built beyond them
        check_steps(S)
        check_count("objects", len(objects), "max_agents")
        check_count("objects x steps", len(objects) * S, "max_agent_steps")
    except SceneFormatError as err:
        raise err.with_source(path) from None
    notes: list[str] = []
    agents, ego_index = _agents(objects, sdc, S, r, notes)
    scene_map = _map(d, r, S)
    sid = d.get("scenario_id")
    if not isinstance(sid, str) or not sid:
        sid = path.stem
    meta = SceneMeta(scene_id=sid, source="womd", scenario_type="Unlabeled",
                     ability=Ability.NONE, description=f"Waymo Open Motion scene {sid}", dt=DT,
                     notes=notes)
    return rt.logged_scene(meta, scene_map, agents, ego_index, path)


# --------------------------------------------------------------------------------------------
# Agents


def _agents(objects: list, sdc: int, S: int, r: FieldReader, notes: list[str]
            ) -> tuple[AgentTracks, int]:
    """The kept objects as tracks and the ego's index; a note per dropped object type."""
    ids, types, length, width, rows, valids = [], [], [], [], [], []
    dropped: dict[str, list[str]] = {}
    ego_index = -1
    seen: set[str] = set()
    for i, od in enumerate(objects):
        f = f"objects[{i}]"
        od = r.obj(od, f)
        otype = r.str(r.key(od, "type", f), f + ".type")
        atype = AGENT_TYPES.get(otype.lower())
        if atype is None and i != sdc:
            dropped.setdefault(otype, []).append(str(od.get("id", f"#{i}")))
            continue
        atype = AgentType.CAR if atype is None else atype
        valid_l = r.list(r.key(od, "valid", f), f + ".valid", S, STEPS)
        for k, v in enumerate(valid_l):
            if not isinstance(v, bool) and v not in (0, 1):
                raise r.fail(f"{f}.valid[{k}]", f"expected true/false, got {v!r}")
        valid = np.array([bool(v) for v in valid_l])
        if not valid.any():
            if i == sdc:
                raise r.fail(f + ".valid", "the ego has no valid step")
            continue
        pos = r.list(r.key(od, "position", f), f + ".position", S, STEPS)
        head = r.list(r.key(od, "heading", f), f + ".heading", S, STEPS)
        vel = r.list(r.key(od, "velocity", f), f + ".velocity", S, STEPS)
        st = np.zeros((S, 5))
        vxy = np.zeros((S, 2))
        for k in np.flatnonzero(valid):
            st[k, 0:2] = r.xy(pos[k], f"{f}.position[{k}]")
            st[k, 2] = r.num(head[k], f"{f}.heading[{k}]")
            vxy[k] = r.xy(vel[k], f"{f}.velocity[{k}]")
            for field, vals in (("position", st[k, 0:2]), ("heading", st[k, 2:3]),
                                ("velocity", vxy[k])):
                if (vals == INVALID_VALUE).any():
                    raise r.fail(f"{f}.{field}[{k}]",
                                 "a valid step holds the invalid placeholder -10000")
        ln = r.num(r.key(od, "length", f), f + ".length")
        wd = r.num(r.key(od, "width", f), f + ".width")
        if INVALID_VALUE in (ln, wd):
            raise r.fail(f + (".length" if ln == INVALID_VALUE else ".width"),
                         "holds the invalid placeholder -10000")
        if atype == AgentType.CAR and ln > TRUCK_LENGTH:
            atype = AgentType.TRUCK
        if ln <= 0 or wd <= 0:
            ln, wd = DEFAULT_SIZE[atype]
        oid = r.ident(r.key(od, "id", f), f + ".id")
        if oid in seen:
            raise r.fail(f + ".id", f"duplicate object id {oid}")
        seen.add(oid)
        yaw = rt.wrap_angle(st[:, 2])
        speed = np.where(valid, rt.signed_speed(vxy[:, 0], vxy[:, 1], yaw), 0.0)
        st[:, 0] = rt.fill_invalid(st[:, 0], valid)
        st[:, 1] = rt.fill_invalid(st[:, 1], valid)
        st[:, 2] = rt.fill_invalid(yaw, valid)
        st[:, 3] = speed
        st[:, 4] = rt.accel_from_speed(speed, valid, DT)
        if i == sdc:
            ego_index = len(ids)
        ids.append(oid)
        types.append(int(atype))
        length.append(ln)
        width.append(wd)
        rows.append(st)
        valids.append(valid)
    notes += rt.dropped_notes(dropped, KNOWN_OTHER_TYPES)
    agents = AgentTracks.build(ids, types, length, width, np.stack(rows), np.stack(valids))
    return agents, ego_index


# --------------------------------------------------------------------------------------------
# Map


def _map(d: dict, r: FieldReader, S: int) -> SceneMap:
    roads = r.list(r.key(d, "roads", ""), "roads")
    lanes: list[Lane] = []
    edges, crosswalks, signs = [], [], []
    for i, rd in enumerate(roads):
        f = f"roads[{i}]"
        rd = r.obj(rd, f)
        rtype = r.str(r.key(rd, "type", f), f + ".type")
        if rtype not in ("lane", "road_edge", "crosswalk", "stop_sign"):
            continue
        pts = rt.dedupe_points(r.xy_points(r.key(rd, "geometry", f), f + ".geometry"))
        if rtype == "lane":
            if len(pts) < 2:
                continue  # a single point is no lane
            lane_id = r.int(r.key(rd, "id", f), f + ".id")
            met = rd.get("map_element_id", 0)
            ltype = LANE_TYPES.get(met, LaneType.UNKNOWN) if isinstance(met, int) \
                else LaneType.UNKNOWN
            lanes.append(Lane(id=lane_id, centerline=pts, lane_type=ltype))
        elif rtype == "road_edge":
            if len(pts) >= 2:
                edges.append(pts)
        elif rtype == "crosswalk":
            if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
                pts = pts[:-1]
            if len(pts) >= 3:
                crosswalks.append(pts)
        elif len(pts) >= 1:
            signs.append((r.int(r.key(rd, "id", f), f + ".id"), pts[0]))
    ids = [ln.id for ln in lanes]
    if len(set(ids)) != len(ids):
        raise r.fail("roads", "duplicate lane ids")
    connect_lanes(lanes)
    stop_signs = [StopSign(id=sid, position=p, lane_ids=_nearest_lane_end(p, lanes))
                  for sid, p in signs]
    lights = _traffic_lights(d.get("tl_states"), r, S, set(ids))
    return SceneMap(lanes=lanes, road_edges=edges, crosswalks=crosswalks,
                    traffic_lights=lights, stop_signs=stop_signs)


def connect_lanes(lanes: list[Lane], max_distance: float = CONNECT_DISTANCE,
                  max_angle: float = CONNECT_ANGLE) -> None:
    """Sets successors / predecessors from endpoint proximity (in place, sorted by id)."""
    if not lanes:
        return
    ends = np.array([ln.centerline[-1] for ln in lanes])
    starts = np.array([ln.centerline[0] for ln in lanes])
    end_dir = np.array([rt.polyline_heading(ln.centerline)[1] for ln in lanes])
    start_dir = np.array([rt.polyline_heading(ln.centerline)[0] for ln in lanes])
    dist = np.hypot(ends[:, None, 0] - starts[None, :, 0], ends[:, None, 1] - starts[None, :, 1])
    turn = np.abs(rt.wrap_angle(start_dir[None, :] - end_dir[:, None]))
    link = (dist <= max_distance) & (turn < max_angle)
    np.fill_diagonal(link, False)
    for a, b in zip(*np.nonzero(link), strict=True):
        lanes[a].successors.append(lanes[b].id)
        lanes[b].predecessors.append(lanes[a].id)
    for ln in lanes:
        ln.successors.sort()
        ln.predecessors.sort()


def _nearest_lane_end(p: np.ndarray, lanes: list[Lane]) -> list[int]:
    if not lanes:
        return []
    ends = np.array([ln.centerline[-1] for ln in lanes])
    dist = np.hypot(*(ends - p).T)
    k = int(np.argmin(dist))
    if dist[k] > STOP_SIGN_RADIUS:
        return []
    same_end = np.hypot(*(ends - ends[k]).T) <= CONNECT_DISTANCE
    return sorted(lanes[j].id for j in np.flatnonzero(same_end))


def _traffic_lights(tl: Any, r: FieldReader, S: int, lane_ids: set[int]) -> list[TrafficLight]:
    if tl is None or tl == {} or tl == []:
        return []
    tl = r.obj(tl, "tl_states")
    lights = []
    for key, td in tl.items():
        f = f"tl_states[{key}]"
        try:
            lane = int(key)
        except ValueError:
            raise r.fail(f, f"expected an integer lane id as key, got {key!r}") from None
        td = r.obj(td, f)
        st = r.list(r.key(td, "state", f), f + ".state")
        n = len(st)
        xs = r.list(r.key(td, "x", f), f + ".x", n)
        ys = r.list(r.key(td, "y", f), f + ".y", n)
        if "time_index" in td:
            ti = [r.int(v, f"{f}.time_index[{k}]")
                  for k, v in enumerate(r.list(td["time_index"], f + ".time_index", n))]
        else:
            ti = list(range(n))
        if n == 0:
            continue
        states = np.full(S, int(LightState.UNKNOWN), np.int8)
        for k, (s, t) in enumerate(zip(st, ti, strict=True)):
            if isinstance(s, int) and not isinstance(s, bool) and 0 <= s < len(LIGHT_STATE_CODES):
                s = LIGHT_STATE_CODES[s]
            if not isinstance(s, str):
                raise r.fail(f"{f}.state[{k}]", f"expected a state name, got {s!r}")
            name = s.lower().removeprefix("lane_state_")
            if name not in LIGHT_STATES:
                raise r.fail(f"{f}.state[{k}]", f"unknown traffic light state {s!r}")
            if not 0 <= t < S:
                raise r.fail(f"{f}.time_index[{k}]", f"step {t} outside 0..{S - 1}")
            states[t] = int(LIGHT_STATES[name])
        stop = np.array([r.num(xs[0], f + ".x[0]"), r.num(ys[0], f + ".y[0]")])
        lights.append(TrafficLight(id=lane, position=stop, stop_point=stop.copy(),
                                   lane_ids=[lane] if lane in lane_ids else [],
                                   states=states))
    return lights
