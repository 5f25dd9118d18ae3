"""CommonRoad scenarios (XML, formats 2018b and 2020a) -> :class:`~maple.scene.types.Scene`,
and driven ego trajectories -> CommonRoad solution files.

Reading and writing go through the ``commonroad-io`` package (PyPI), an optional extra:
``pip install 'maple-workbench[commonroad]'``. Without it both raise one
:class:`~maple.errors.MapleInputError` naming the extra.

Map
    Every lanelet (but crosswalk and sidewalk lanelets) becomes a :class:`Lane`: centerline =
    ``center_vertices``, left / right bounds, successors / predecessors, left / right
    neighbour = the adjacent lanelet when it runs in the same direction; ``is_intersection``
    for the outgoing lanelets of the network's intersections; ``speed_limit`` from a max-speed
    sign referenced by the lanelet (CommonRoad stores it in m/s). Crosswalk lanelets become
    crosswalk polygons; lanelet stop lines become stop lines; traffic lights become one
    :class:`TrafficLight` each (lanes = the lanelets referencing it, stop point = the first such
    lanelet's stop line centre, else its centerline's end; per-step states from the light's
    cycle: green, yellow, red, red-yellow -> red, inactive -> unknown); stop signs (sign
    elements named STOP in any country's table) become :class:`StopSign` on the lanelets
    referencing them.

Agents
    Dynamic obstacles with a trajectory (initial state + predicted states) are tracks, valid
    at the steps they have; static obstacles are valid throughout at speed 0. Types: car, taxi,
    priority and parked vehicles -> car; truck, bus, train -> truck; bicycle, motorcycle ->
    cyclist; pedestrian -> pedestrian; construction zones and pillars -> static; others
    (unknown, road boundaries, buildings, median strips) are dropped, named in
    ``meta.notes``. Sizes from the shape (rectangle: length x width; circle: its diameter;
    polygon: its extent). Speed = the state's ``velocity``; acceleration the state's own where
    given, else the central difference of speed.

Ego (the planning problem)
    The planning problem's initial state is the ego, valid at its initial step only: it has no
    logged future, it is the vehicle to be planned. Its box is CommonRoad's vehicle type 2
    (BMW 320i, 4.508 x 1.610 m), the type the solution files name. The goal region
    (:class:`~maple.scene.types.GoalRegion`: the goal states' position shapes and time
    interval) is the scene's ``goal``; closed-loop evaluation completes the route when the ego
    is inside the region within the time interval. The route is the shortest lanelet path from
    the ego's lanelet to a goal lanelet (following successors, a lane change costing
    :data:`LANE_CHANGE_COST` metres), as a polyline over their centerlines
    (:func:`maple.data.route.lane_route`). A scene with several planning problems uses the one
    with the lowest id (a note says so).

Solutions
    :func:`write_solution`: a driven ego trajectory (positions, headings, speeds, steering
    angles at 10 Hz) as a CommonRoad solution file (kinematic single-track model KS, vehicle
    type BMW 320i, cost function JB1) with commonroad-io's ``CommonRoadSolutionWriter``.
"""

from __future__ import annotations

import contextlib
import heapq
import io
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from maple.data import route as rt
from maple.errors import MapleInputError, SceneFormatError
from maple.geometry.planar import project_many
from maple.scene.types import (
    DT,
    Ability,
    AgentTracks,
    AgentType,
    GoalRegion,
    Lane,
    LaneType,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopLine,
    StopSign,
    TrafficLight,
)

EXTRA = "pip install 'maple-workbench[commonroad]' (the commonroad-io package)"
EGO_LENGTH, EGO_WIDTH = 4.508, 1.610  # CommonRoad vehicle type 2 (BMW 320i)
LANE_CHANGE_COST = 20.0  # m added per lane change in the route search
OBSTACLE_TYPES = {
    "car": AgentType.CAR, "taxi": AgentType.CAR, "priorityVehicle": AgentType.CAR,
    "parkedVehicle": AgentType.CAR, "truck": AgentType.TRUCK, "bus": AgentType.TRUCK,
    "train": AgentType.TRUCK, "bicycle": AgentType.CYCLIST, "motorcycle": AgentType.CYCLIST,
    "pedestrian": AgentType.PEDESTRIAN, "constructionZone": AgentType.STATIC,
    "pillar": AgentType.STATIC,
}
LIGHT_STATES = {"green": LightState.GREEN, "yellow": LightState.YELLOW,
                "red": LightState.RED, "redYellow": LightState.RED,
                "inactive": LightState.UNKNOWN}


def _require() -> None:
    try:
        import commonroad  # noqa: F401
    except ImportError:
        raise MapleInputError(f"reading and writing CommonRoad files needs the optional extra: "
                              f"{EXTRA}", field="--format") from None


@contextlib.contextmanager
def _quiet():
    """commonroad-io prints deprecation notes on stdout and warns on old formats."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()), \
            warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def read_commonroad(path: str | Path) -> tuple[Any, Any]:
    """``(scenario, planning_problem_set)`` of a CommonRoad XML file, as commonroad-io reads
    them; :class:`SceneFormatError` naming the file when it cannot."""
    _require()
    from commonroad.common.file_reader import CommonRoadFileReader

    path = Path(path)
    if not path.is_file():
        raise SceneFormatError("file not found", source=path)
    try:
        with _quiet():
            return CommonRoadFileReader(str(path)).open()
    except Exception as err:  # the reader raises many types (lxml, ValueError, KeyError...)
        msg = str(err).splitlines()[0][:200] if str(err) else ""
        raise SceneFormatError(f"not a readable CommonRoad file ({type(err).__name__}: {msg})",
                               source=path) from None


def load_commonroad(path: str | Path) -> Scene:
    """Loads one CommonRoad scenario and its planning problem as a validated :class:`Scene`."""
    path = Path(path)
    scenario, problems = read_commonroad(path)
    if abs(float(scenario.dt) - DT) > 1e-9:
        raise SceneFormatError(f"time step {scenario.dt} s: only 0.1 s (10 Hz) scenarios are "
                               "supported", source=path, field="dt")
    notes: list[str] = []
    pp_dict = problems.planning_problem_dict if problems is not None else {}
    if not pp_dict:
        raise SceneFormatError("no planning problem (the ego is the vehicle to be planned)",
                               source=path, field="planningProblem")
    pid = min(pp_dict)
    if len(pp_dict) > 1:
        notes.append(f"{len(pp_dict)} planning problems: the ego is problem {pid}")
    pp = pp_dict[pid]
    goal_polys, g0, g1 = _goal_shapes(pp.goal, path)
    tracks, dropped = _obstacles(scenario, path)
    notes += rt.dropped_notes(dropped)
    t_init = int(getattr(pp.initial_state.time_step, "start", pp.initial_state.time_step))
    if t_init != 0:
        raise SceneFormatError(f"the planning problem starts at time step {t_init}; only "
                               "problems starting at step 0 are supported", source=path,
                               field="planningProblem.initialState")
    last = max([t_init + 1, g1, *(int(max(t)) for t, *_ in tracks)])
    S = last + 1
    ids, types, length, width, rows, valids = [], [], [], [], [], []
    ego_state = np.zeros((S, 5))
    ist = pp.initial_state
    ego_state[:, 0:2] = np.asarray(ist.position, float)[:2]
    ego_state[:, 2] = float(getattr(ist, "orientation", 0.0))
    ego_state[t_init, 3] = float(getattr(ist, "velocity", 0.0))
    ego_valid = np.zeros(S, bool)
    ego_valid[t_init] = True
    ids.append(f"ego-{pid}")
    types.append(int(AgentType.CAR))
    length.append(EGO_LENGTH)
    width.append(EGO_WIDTH)
    rows.append(ego_state)
    valids.append(ego_valid)
    for steps, xy, yaw, speed, acc, atype, ln, wd, oid in tracks:
        st = np.zeros((S, 5))
        v = np.zeros(S, bool)
        v[steps] = True
        for k, vals in enumerate((xy[:, 0], xy[:, 1], yaw)):
            col = np.zeros(S)
            col[steps] = vals
            st[:, k] = rt.fill_invalid(col, v)
        st[steps, 3] = speed
        st[:, 4] = rt.accel_from_speed(st[:, 3], v, DT)
        if acc is not None:
            st[steps, 4] = acc
        ids.append(oid)
        types.append(int(atype))
        length.append(ln)
        width.append(wd)
        rows.append(st)
        valids.append(v)
    agents = AgentTracks.build(ids, types, length, width, np.stack(rows), np.stack(valids))
    scene_map = _map(scenario.lanelet_network, S)  # lights need S
    goal_lanes = sorted({int(j) for js in (getattr(pp.goal, "lanelets_of_goal_position", None)
                                           or {}).values() for j in js}
                        & {ln.id for ln in scene_map.lanes})
    if not goal_lanes:
        goal_lanes = _lanes_at(scene_map, [p.mean(0) for p in goal_polys])
    start = _lanes_at(scene_map, [ego_state[t_init, :2]], heading=ego_state[t_init, 2])
    route_lanes = _route(scene_map, start, goal_lanes)
    if not route_lanes:
        raise SceneFormatError(f"no lanelet path from the ego's lanelet(s) {start} to the goal "
                               f"lanelet(s) {goal_lanes}", source=path, field="planningProblem")
    route = rt.lane_route(scene_map, route_lanes)
    if route is None or len(route) < 2:
        raise SceneFormatError("the route lanelets give no route polyline", source=path,
                               field="planningProblem")
    route = _from_start(route, ego_state[t_init, :2])
    cmds = _route_commands(scene_map, route, route_lanes, S)
    sid = str(scenario.scenario_id)
    meta = SceneMeta(scene_id=sid, source="commonroad", scenario_type="Unlabeled",
                     ability=Ability.NONE, description=f"CommonRoad scenario {sid}, planning "
                     f"problem {pid}", dt=DT, town=str(sid).split("_")[0], notes=notes)
    scene = Scene(meta=meta, map=scene_map, agents=agents, ego_index=0, route_lanes=route_lanes,
                  route=route, commands=cmds,
                  goal=GoalRegion(polygons=goal_polys, step_start=g0, step_end=g1,
                                  lane_ids=goal_lanes, problem_id=int(pid)))
    try:
        scene.validate()
    except SceneFormatError as err:
        raise err.with_source(path) from None
    return scene


# --------------------------------------------------------------------------------------------
# Map


def _points(a: Any) -> np.ndarray:
    return rt.dedupe_points(np.asarray(a, float).reshape(-1, 2)[:, :2])


def _value(enum_or_str: Any) -> str:
    return str(getattr(enum_or_str, "value", enum_or_str))


def _map(net: Any, S: int) -> SceneMap:
    lanelets = list(net.lanelets)
    skip_types = {"crosswalk", "sidewalk"}
    intersection_lanes: set[int] = set()
    for it in getattr(net, "intersections", []) or []:
        for inc in it.incomings:
            for name in ("outgoing_right", "outgoing_straight", "outgoing_left",
                         "successors_right", "successors_straight", "successors_left"):
                intersection_lanes |= set(getattr(inc, name, None) or ())
    signs = {s.traffic_sign_id: s for s in net.traffic_signs}
    lanes: list[Lane] = []
    crosswalks, stop_lines = [], []
    kept: set[int] = set()
    for ll in lanelets:
        ltypes = {_value(t) for t in (ll.lanelet_type or ())}
        if ltypes & skip_types:
            if "crosswalk" in ltypes:
                crosswalks.append(np.concatenate([_points(ll.left_vertices),
                                                  _points(ll.right_vertices)[::-1]]))
            continue
        kept.add(int(ll.lanelet_id))
    for ll in lanelets:
        lid = int(ll.lanelet_id)
        if lid not in kept:
            continue
        ltypes = {_value(t) for t in (ll.lanelet_type or ())}
        lane_type = LaneType.BIKE if "bicycleLane" in ltypes else LaneType.BUS if (
            "busLane" in ltypes) else LaneType.VEHICLE
        limit = None
        for sid in ll.traffic_signs or ():
            for el in signs[sid].traffic_sign_elements if sid in signs else ():
                if el.traffic_sign_element_id.name == "MAX_SPEED" and el.additional_values:
                    try:
                        limit = float(el.additional_values[0])
                    except ValueError:
                        pass
        left = ll.adj_left if ll.adj_left_same_direction and ll.adj_left in kept else None
        right = ll.adj_right if ll.adj_right_same_direction and ll.adj_right in kept else None
        lane = Lane(id=lid, centerline=_points(ll.center_vertices),
                    left_boundary=_points(ll.left_vertices),
                    right_boundary=_points(ll.right_vertices), lane_type=lane_type,
                    successors=sorted(int(j) for j in ll.successor if j in kept),
                    predecessors=sorted(int(j) for j in ll.predecessor if j in kept),
                    left_neighbor=None if left is None else int(left),
                    right_neighbor=None if right is None else int(right),
                    is_intersection=lid in intersection_lanes)
        if limit is not None and np.isfinite(limit) and limit > 0:
            lane.speed_limit = limit
        lanes.append(lane)
        if ll.stop_line is not None and ll.stop_line.start is not None:
            stop_lines.append(StopLine(id=lid, points=np.array([ll.stop_line.start[:2],
                                                                 ll.stop_line.end[:2]], float),
                                       lane_ids=[lid]))
    by_light: dict[int, list[int]] = {}
    by_stop: dict[int, list[int]] = {}
    for ll in lanelets:
        if int(ll.lanelet_id) not in kept:
            continue
        for t in ll.traffic_lights or ():
            by_light.setdefault(int(t), []).append(int(ll.lanelet_id))
        for sid in ll.traffic_signs or ():
            if sid in signs and any(el.traffic_sign_element_id.name == "STOP"
                                    for el in signs[sid].traffic_sign_elements):
                by_stop.setdefault(int(sid), []).append(int(ll.lanelet_id))
    lane_by_id = {ln.id: ln for ln in lanes}
    stop_by_lane = {sl.lane_ids[0]: sl for sl in stop_lines}
    lights = []
    for tl in net.traffic_lights:
        lids = sorted(by_light.get(int(tl.traffic_light_id), []))
        states = np.full(S, int(LightState.UNKNOWN), np.int8)
        cycle = tl.traffic_light_cycle
        if cycle is not None and cycle.cycle_elements:
            for t in range(S):
                states[t] = int(LIGHT_STATES.get(_value(cycle.get_state_at_time_step(t)),
                                                 LightState.UNKNOWN))
        if lids and lids[0] in stop_by_lane:
            stop = stop_by_lane[lids[0]].points.mean(0)
        elif lids:
            stop = lane_by_id[lids[0]].centerline[-1].copy()
        else:
            stop = np.asarray(tl.position, float)[:2].copy()
        lights.append(TrafficLight(id=int(tl.traffic_light_id),
                                   position=np.asarray(tl.position, float)[:2].copy(),
                                   stop_point=np.asarray(stop, float), lane_ids=lids,
                                   states=states))
    stop_signs = [StopSign(id=sid, position=np.asarray(signs[sid].position, float)[:2].copy(),
                           lane_ids=sorted(lids)) for sid, lids in sorted(by_stop.items())]
    return SceneMap(lanes=lanes, crosswalks=crosswalks, stop_lines=stop_lines,
                    traffic_lights=lights, stop_signs=stop_signs)


def _lanes_at(m: SceneMap, points: list[np.ndarray], heading: float | None = None) -> list[int]:
    """The lanes nearest to each point (within 3 m; aligned with ``heading`` when given)."""
    out: list[int] = []
    for p in points:
        best = []
        for ln in m.lanes:
            c = ln.centerline
            _, d, k = project_many(np.asarray(p, float)[None], c)
            if heading is not None:
                h = np.arctan2(*(c[k[0] + 1] - c[k[0]])[::-1])
                if np.cos(h - heading) < 0.5:
                    continue
            best.append((float(d[0]), ln.id))
        best.sort()
        if best and best[0][0] < 3.0:
            out += [j for d, j in best if d <= best[0][0] + 0.5]
    return sorted(set(out))


def _route(m: SceneMap, start: list[int], goal: list[int]) -> list[int]:
    """Shortest lane sequence from any ``start`` lane to any ``goal`` lane (Dijkstra over
    successors, lane length as cost, neighbours at :data:`LANE_CHANGE_COST`)."""
    by_id = {ln.id: ln for ln in m.lanes}
    length = {j: rt.polyline_length(ln.centerline) for j, ln in by_id.items()}
    goal_set = set(goal)
    heap = [(0.0, j, (j,)) for j in start if j in by_id]
    heapq.heapify(heap)
    seen: set[int] = set()
    while heap:
        cost, j, path = heapq.heappop(heap)
        if j in goal_set:  # then on through the goal region's lanes
            path = list(path)
            while True:
                nxt = [k for k in by_id[path[-1]].successors if k in goal_set and k not in path]
                if not nxt:
                    return path
                path.append(nxt[0])
        if j in seen:
            continue
        seen.add(j)
        ln = by_id[j]
        for k in ln.successors:
            heapq.heappush(heap, (cost + length[j], k, (*path, k)))
        for k in (ln.left_neighbor, ln.right_neighbor):
            if k is not None:
                heapq.heappush(heap, (cost + LANE_CHANGE_COST, k, (*path, k)))
    return []


def _from_start(route: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The route from the point nearest to the ego's start onwards (the first lanelet starts
    behind the ego)."""
    k = int(np.argmin(np.hypot(*(route - start).T)))
    out = route[k:]
    return out if len(out) >= 2 else route[-2:]


def _route_commands(m: SceneMap, route: np.ndarray, route_lanes: list[int], S: int
                    ) -> np.ndarray:
    """(S,) commands: the command at the route's start (the simulator looks commands up along
    the route for a scene with a goal, :func:`maple.data.route.route_point_commands`)."""
    return np.full(S, int(rt.route_point_commands(m, route, route_lanes)[0]), np.int8)


# --------------------------------------------------------------------------------------------
# Obstacles and the goal


def _shape_polygons(shape: Any) -> list[np.ndarray]:
    """Polygons (K, 2) of a CommonRoad shape, shape group or occupancy (recursively)."""
    if shape is None:
        return []
    for name in ("shapes", "occupancies"):
        if hasattr(shape, name):
            return [p for s in getattr(shape, name) for p in _shape_polygons(s)]
    if hasattr(shape, "polygon") and not hasattr(shape, "vertices"):
        return _shape_polygons(shape.polygon)
    if hasattr(shape, "shape") and not hasattr(shape, "vertices"):
        return _shape_polygons(shape.shape)
    if hasattr(shape, "radius") and hasattr(shape, "center"):
        a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        return [np.asarray(shape.center, float)[:2] + shape.radius * np.stack([np.cos(a),
                                                                                np.sin(a)], 1)]
    if hasattr(shape, "vertices"):
        pts = np.asarray(shape.vertices, float)[:, :2]
    elif hasattr(shape, "exterior"):  # a shapely polygon
        pts = np.asarray(shape.exterior.coords, float)[:, :2]
    else:
        return []
    if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    return [pts] if len(pts) >= 3 else []


def _goal_shapes(goal: Any, path: Path) -> tuple[list[np.ndarray], int, int]:
    polys: list[np.ndarray] = []
    starts, ends = [], []
    for st in goal.state_list:
        polys += _shape_polygons(getattr(st, "position", None))
        ts = getattr(st, "time_step", None)
        if ts is not None:
            starts.append(int(getattr(ts, "start", ts)))
            ends.append(int(getattr(ts, "end", ts)))
    if not polys:
        raise SceneFormatError("the goal region has no position (a goal by time or speed only "
                               "is not supported)", source=path, field="planningProblem.goal")
    if not starts:
        raise SceneFormatError("the goal has no time interval", source=path,
                               field="planningProblem.goal")
    return polys, min(starts), max(ends)


def _size(shape: Any, atype: AgentType) -> tuple[float, float]:
    if hasattr(shape, "length") and hasattr(shape, "width"):
        return float(shape.length), float(shape.width)
    if hasattr(shape, "radius"):
        return 2.0 * float(shape.radius), 2.0 * float(shape.radius)
    polys = _shape_polygons(shape)
    if polys:
        pts = np.concatenate(polys)
        ext = pts.max(0) - pts.min(0)
        return float(max(ext.max(), 0.1)), float(max(ext.min(), 0.1))
    return (4.5, 2.0) if atype in (AgentType.CAR, AgentType.TRUCK) else (1.0, 1.0)


def _obstacles(scenario: Any, path: Path) -> tuple[list[tuple], dict[str, list[str]]]:
    tracks: list[tuple] = []
    dropped: dict[str, list[str]] = {}
    horizon = max([int(o.prediction.final_time_step) for o in scenario.dynamic_obstacles
                   if o.prediction is not None] + [1])
    for o in [*scenario.dynamic_obstacles, *scenario.static_obstacles]:
        name = _value(o.obstacle_type)
        atype = OBSTACLE_TYPES.get(name)
        oid = str(o.obstacle_id)
        if atype is None:
            dropped.setdefault(name, []).append(oid)
            continue
        states = [o.initial_state]
        traj = getattr(o.prediction, "trajectory", None) if o.prediction is not None else None
        if traj is not None:
            states += list(traj.state_list)
        static = o in scenario.static_obstacles or (traj is None and o.prediction is None)
        if static:
            atype = AgentType.STATIC if atype not in (AgentType.CAR, AgentType.TRUCK) else atype
        steps = np.array([int(s.time_step) for s in states])
        if len(np.unique(steps)) != len(steps) or (steps < 0).any():
            raise SceneFormatError(f"obstacle {oid}: repeated or negative time steps",
                                   source=path, field="dynamicObstacle")
        xy = np.array([np.asarray(s.position, float)[:2] for s in states])
        yaw = rt.wrap_angle(np.array([float(getattr(s, "orientation", 0.0) or 0.0)
                                      for s in states]))
        speed = np.array([float(getattr(s, "velocity", 0.0) or 0.0) for s in states])
        acc_v = [getattr(s, "acceleration", None) for s in states]
        acc = np.array([float(a) for a in acc_v]) if all(a is not None for a in acc_v) \
            and traj is not None else None
        if static:  # valid throughout at rest
            steps = np.arange(horizon + 1)
            xy = np.repeat(xy[:1], len(steps), 0)
            yaw = np.repeat(yaw[:1], len(steps))
            speed = np.zeros(len(steps))
            acc = np.zeros(len(steps))
        if not (np.isfinite(xy).all() and np.isfinite(speed).all()):
            raise SceneFormatError(f"obstacle {oid}: non-finite state", source=path,
                                   field="dynamicObstacle")
        ln, wd = _size(o.obstacle_shape, atype)
        tracks.append((steps, xy, yaw, speed, acc, atype, ln, wd, oid))
    return tracks, dropped


# --------------------------------------------------------------------------------------------
# Solutions


def write_solution(scene: Scene, states: np.ndarray, steer: np.ndarray, out_dir: str | Path,
                   ) -> Path:
    """Writes the ego's driven trajectory as the CommonRoad solution of ``scene``'s planning
    problem: ``states`` (T, 5) ``[x, y, yaw, speed, accel]`` at 10 Hz from the problem's
    initial step, ``steer`` (T,) front wheel angles (rad). Returns the file written
    (``solution_KS2:JB1:<scenario id>:2020a.xml``, commonroad-io's naming)."""
    _require()
    from commonroad.common.common_scenario import ScenarioID
    from commonroad.common.solution import (
        CommonRoadSolutionWriter,
        CostFunction,
        PlanningProblemSolution,
        Solution,
        VehicleModel,
        VehicleType,
    )
    from commonroad.scenario.state import KSState
    from commonroad.scenario.trajectory import Trajectory

    if scene.goal is None or scene.goal.problem_id is None:
        raise MapleInputError("the scene is not a CommonRoad planning problem",
                              source=scene.meta.scene_id)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = int(np.argmax(scene.agents.valid[scene.ego_index]))
    ks = [KSState(time_step=t0 + k, position=np.array(states[k, :2], float),
                  steering_angle=float(steer[k]), velocity=float(states[k, 3]),
                  orientation=float(states[k, 2])) for k in range(len(states))]
    sol = Solution(scenario_id=ScenarioID.from_benchmark_id(scene.meta.scene_id, "2020a"),
                   planning_problem_solutions=[PlanningProblemSolution(
                       planning_problem_id=int(scene.goal.problem_id),
                       vehicle_model=VehicleModel.KS, vehicle_type=VehicleType.BMW_320i,
                       cost_function=CostFunction.JB1,
                       trajectory=Trajectory(initial_time_step=t0, state_list=ks))])
    writer = CommonRoadSolutionWriter(sol)
    name = f"solution_KS2:JB1:{scene.meta.scene_id}:2020a.xml"
    with _quiet():
        text = writer.dump(True)  # what write_to_file(pretty=True) writes
    from maple.fileio import atomic_write_text

    return atomic_write_text(out_dir / name, text)
