"""The `Scene`: one driving scenario, from any source, in one world frame.

Conventions (everywhere in the project):
- World frame: right-handed, metres, x east / forward, y north / left, z up (2D only here).
- Yaw: radians, counter-clockwise from +x, wrapped to (-pi, pi].
- Time: ``dt = 0.1`` s per step (10 Hz, as Bench2Drive, Argoverse 2 and WOMD); step ``s`` is at
  time ``s * dt``. ``num_steps`` is the length of every per-step array.
- Agents are stored as struct-of-arrays in :class:`AgentTracks`, agent axis first:
  ``states`` is ``(A, S, 5)`` with features ``[x, y, yaw, speed, accel]`` (speed in m/s along the
  heading, signed; accel in m/s^2), ``valid`` is ``(A, S)``. Values at invalid steps are finite
  but meaningless: always read them through ``valid``.
- Polylines are ``(P, 2)`` float64 arrays of ``[x, y]``; polygons are ``(P, 2)`` without the
  closing point repeated.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import numpy as np

from maple.errors import SceneFormatError
from maple.scene.bounds import check_scene_bounds

DT = 0.1  # seconds per step (10 Hz)
STEPS_PER_SECOND = 10
"""``1 / DT`` as the exact integer (``int(t * STEPS_PER_SECOND)`` and ``int(t / DT)`` differ for
some ``t``, e.g. 0.3: converting seconds to steps multiplies by this)."""

# Column indices of AgentTracks.states.
X, Y, YAW, SPEED, ACCEL = range(5)
STATE_FEATURES = ("x", "y", "yaw", "speed", "accel")


class AgentType(enum.IntEnum):
    """Agent class (the paper's <TYPE> token: car, truck, pedestrian, cyclist).

    STATIC extends the paper's four classes for obstacles that are not road users (cones,
    barriers, debris, AV2 ``static`` / ``construction`` objects): Bench2Drive scores a collision
    with them as a static collision (0.65), not a vehicle one.
    """

    CAR = 0
    TRUCK = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    STATIC = 4


class Behavior(enum.IntEnum):
    """Behavior category of an agent (selects its planner, paper appendix Diversity Reward).

    UNKNOWN is used for real data, where no label exists.
    """

    UNKNOWN = 0
    AGGRESSIVE = 1
    CAUTIOUS = 2
    RULE_COMPLIANT = 3
    HIGH_COMFORT = 4
    DISTRACTED = 5


class Role(enum.IntEnum):
    """Role override for windowing: AUTO lets KNN decide (reactive vs background)."""

    AUTO = 0
    REACTIVE = 1
    BACKGROUND = 2


class LaneType(enum.IntEnum):
    VEHICLE = 0
    BIKE = 1
    BUS = 2
    UNKNOWN = 3


class LightState(enum.IntEnum):
    """State of one traffic light at one step (Bench2Drive encodes 0 red, 1 yellow, 2 green)."""

    UNKNOWN = 0
    RED = 1
    YELLOW = 2
    GREEN = 3


class TrafficStatus(enum.IntEnum):
    """The traffic status that applies to an agent (the paper's <TS> token)."""

    NONE = 0
    GREEN = 1
    YELLOW = 2
    RED = 3
    STOP_SIGN = 4


class Command(enum.IntEnum):
    """Navigation command: CARLA / Bench2Drive ``RoadOption`` values."""

    LEFT = 1
    RIGHT = 2
    STRAIGHT = 3
    LANEFOLLOW = 4
    CHANGELANELEFT = 5
    CHANGELANERIGHT = 6


class Ability(enum.Enum):
    """Bench2Drive ability group of a scenario (``tools/ability_benchmark.py``)."""

    MERGING = "merging"
    OVERTAKING = "overtaking"
    EMERGENCY_BRAKE = "emergency_brake"
    GIVE_WAY = "give_way"
    TRAFFIC_SIGNS = "traffic_signs"
    NONE = "none"  # real logs without a scenario label


LIGHT_TO_STATUS = {
    LightState.UNKNOWN: TrafficStatus.NONE,
    LightState.RED: TrafficStatus.RED,
    LightState.YELLOW: TrafficStatus.YELLOW,
    LightState.GREEN: TrafficStatus.GREEN,
}

EMPTY_POLYLINE = np.zeros((0, 2), dtype=np.float64)


def _empty_polyline() -> np.ndarray:
    return EMPTY_POLYLINE.copy()


@dataclass
class Lane:
    """One lane segment. ``centerline`` runs in the driving direction, ``(P, 2)`` with P >= 2.

    Boundaries may be empty ``(0, 2)`` where the source has none (WOMD). Connectivity refers to
    other lanes' ``id``; a neighbour is a lane beside this one in the same direction.
    """

    id: int
    centerline: np.ndarray
    left_boundary: np.ndarray = field(default_factory=_empty_polyline)
    right_boundary: np.ndarray = field(default_factory=_empty_polyline)
    lane_type: LaneType = LaneType.VEHICLE
    successors: list[int] = field(default_factory=list)
    predecessors: list[int] = field(default_factory=list)
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    is_intersection: bool = False
    speed_limit: float = 13.9  # m/s (50 km/h)


@dataclass
class StopLine:
    """A stop line: segment ``points`` (2, 2) across the lanes in ``lane_ids``."""

    id: int
    points: np.ndarray
    lane_ids: list[int] = field(default_factory=list)


@dataclass
class TrafficLight:
    """A traffic light controlling ``lane_ids``; ``stop_point`` (2,) is where traffic waits.

    ``states`` is ``(S,)`` int8 of :class:`LightState`, one per scene step.
    """

    id: int
    position: np.ndarray
    stop_point: np.ndarray
    lane_ids: list[int]
    states: np.ndarray


@dataclass
class StopSign:
    """A stop sign at ``position`` (2,) applying to the lanes in ``lane_ids``."""

    id: int
    position: np.ndarray
    lane_ids: list[int] = field(default_factory=list)


@dataclass
class SceneMap:
    """The static map. Lanes are addressed by ``Lane.id``; ``lane_index`` maps id -> position."""

    lanes: list[Lane] = field(default_factory=list)
    road_edges: list[np.ndarray] = field(default_factory=list)
    drivable_areas: list[np.ndarray] = field(default_factory=list)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    stop_lines: list[StopLine] = field(default_factory=list)
    traffic_lights: list[TrafficLight] = field(default_factory=list)
    stop_signs: list[StopSign] = field(default_factory=list)

    def lane_index(self) -> dict[int, int]:
        return {lane.id: i for i, lane in enumerate(self.lanes)}

    def lane(self, lane_id: int) -> Lane:
        for lane in self.lanes:
            if lane.id == lane_id:
                return lane
        raise KeyError(lane_id)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over every map point; zeros for an empty map."""
        pts = [lane.centerline for lane in self.lanes]
        pts += [p for p in self.road_edges + self.drivable_areas + self.crosswalks if len(p)]
        pts = [p for p in pts if len(p)]
        if not pts:
            return (0.0, 0.0, 0.0, 0.0)
        allp = np.concatenate(pts, axis=0)
        return (*allp.min(axis=0).tolist(), *allp.max(axis=0).tolist())


@dataclass
class AgentTracks:
    """All agents of a scene, struct-of-arrays, agent axis first.

    Shapes: ``ids`` (A,) list of str; ``types`` (A,) int8 :class:`AgentType`; ``length``,
    ``width`` (A,) metres; ``states`` (A, S, 5) ``[x, y, yaw, speed, accel]``; ``valid`` (A, S)
    bool; ``behavior`` (A,) int8 :class:`Behavior`; ``role`` (A,) int8 :class:`Role` override;
    ``planner`` (A,) int16 planner override (-1: chosen from the behavior category).
    """

    ids: list[str]
    types: np.ndarray
    length: np.ndarray
    width: np.ndarray
    states: np.ndarray
    valid: np.ndarray
    behavior: np.ndarray
    role: np.ndarray
    planner: np.ndarray

    @property
    def num_agents(self) -> int:
        return len(self.ids)

    @property
    def num_steps(self) -> int:
        return int(self.states.shape[1])

    @staticmethod
    def empty(num_steps: int) -> AgentTracks:
        return AgentTracks(
            ids=[],
            types=np.zeros(0, np.int8),
            length=np.zeros(0),
            width=np.zeros(0),
            states=np.zeros((0, num_steps, 5)),
            valid=np.zeros((0, num_steps), bool),
            behavior=np.zeros(0, np.int8),
            role=np.zeros(0, np.int8),
            planner=np.full(0, -1, np.int16),
        )

    @staticmethod
    def build(
        ids: list[str],
        types,
        length,
        width,
        states,
        valid,
        behavior=None,
        role=None,
        planner=None,
    ) -> AgentTracks:
        """Construct with dtype coercion and defaults (behavior UNKNOWN, role AUTO, planner -1)."""
        n = len(ids)
        return AgentTracks(
            ids=[str(i) for i in ids],
            types=np.asarray(types, dtype=np.int8).reshape(n),
            length=np.asarray(length, dtype=np.float64).reshape(n),
            width=np.asarray(width, dtype=np.float64).reshape(n),
            states=np.asarray(states, dtype=np.float64),
            valid=np.asarray(valid, dtype=bool),
            behavior=(np.zeros(n, np.int8) if behavior is None
                      else np.asarray(behavior, np.int8).reshape(n)),
            role=np.zeros(n, np.int8) if role is None else np.asarray(role, np.int8).reshape(n),
            planner=(np.full(n, -1, np.int16) if planner is None
                     else np.asarray(planner, np.int16).reshape(n)),
        )

    def select(self, index) -> AgentTracks:
        """A new AgentTracks with the agents at ``index`` (int array, slice or bool mask)."""
        idx = np.arange(self.num_agents)[index]
        return AgentTracks(
            ids=[self.ids[i] for i in idx],
            types=self.types[idx].copy(),
            length=self.length[idx].copy(),
            width=self.width[idx].copy(),
            states=self.states[idx].copy(),
            valid=self.valid[idx].copy(),
            behavior=self.behavior[idx].copy(),
            role=self.role[idx].copy(),
            planner=self.planner[idx].copy(),
        )


@dataclass
class SceneMeta:
    """Where a scene comes from and what it tests."""

    scene_id: str
    source: str  # "generator" | "av2" | "womd" | "bench2drive" | "edited"
    scenario_type: str = "Unlabeled"
    ability: Ability = Ability.NONE
    description: str = ""
    seed: int | None = None
    dt: float = DT
    town: str = ""  # road layout name (generator) or city / map name (real data)
    notes: list[str] = field(default_factory=list)
    """What an importer dropped or changed (e.g. objects of unknown type), one line each."""


@dataclass
class GoalRegion:
    """Where the ego must get to when the scene is a planning problem (CommonRoad) rather than
    a log: inside one of ``polygons`` ((K, 2) each) at a step in ``[step_start, step_end]``.
    ``problem_id``: the planning problem's id in its source file (for solution files)."""

    polygons: list[np.ndarray]
    step_start: int = 0
    step_end: int = 0
    lane_ids: list[int] = field(default_factory=list)
    problem_id: int | None = None

    def contains(self, xy: np.ndarray) -> bool:
        """Whether point ``xy`` (2,) lies inside (or on) one of the polygons."""
        return any(_in_polygon(np.asarray(xy, float), p) for p in self.polygons)


def _in_polygon(pt: np.ndarray, poly: np.ndarray) -> bool:
    x, y = pt
    xs, ys = poly[:, 0], poly[:, 1]
    xj, yj = np.roll(xs, 1), np.roll(ys, 1)
    crosses = ((ys > y) != (yj > y)) & (x < (xj - xs) * (y - ys) / np.where(yj == ys, 1e-300,
                                                                             yj - ys) + xs)
    return bool(np.count_nonzero(crosses) % 2)


@dataclass
class Scene:
    """One scenario: map, agents, the ego's route and its navigation commands.

    ``ego_index`` indexes ``agents``. ``route_lanes`` is the ego's lane sequence (lane ids);
    ``route`` (P, 2) its reference polyline. ``commands`` (S,) int8 :class:`Command`, per step.
    ``goal``: set when the ego has no logged future but a goal to reach (a planning problem).
    """

    meta: SceneMeta
    map: SceneMap
    agents: AgentTracks
    ego_index: int
    route_lanes: list[int]
    route: np.ndarray
    commands: np.ndarray
    goal: GoalRegion | None = None

    @property
    def num_steps(self) -> int:
        return self.agents.num_steps

    @property
    def duration(self) -> float:
        return (self.num_steps - 1) * self.meta.dt

    @property
    def ego_states(self) -> np.ndarray:
        return self.agents.states[self.ego_index]

    def replace(self, **changes) -> Scene:
        return dataclasses.replace(self, **changes)

    def validate(self) -> Scene:
        """Checks every invariant; raises :class:`SceneFormatError` naming the field."""
        validate_scene(self)
        return self


# --------------------------------------------------------------------------------------------
# Validation (shared by the JSON loader, the real-data loaders and the generator's tests).


def _fail(fieldname: str, reason: str):
    raise SceneFormatError(reason, field=fieldname)


def _check_finite(arr: np.ndarray, fieldname: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        _fail(fieldname, f"non-finite value at index {bad}")


def _check_polyline(arr, fieldname: str, min_points: int = 0) -> None:
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.shape[1] != 2:
        got = getattr(arr, "shape", type(arr).__name__)
        _fail(fieldname, f"expected an array of shape (P, 2), got {got}")
    if arr.shape[0] < min_points:
        _fail(fieldname, f"needs at least {min_points} points, got {arr.shape[0]}")
    _check_finite(arr, fieldname)


def _check_enum(values: np.ndarray, enum_cls, fieldname: str) -> None:
    allowed = np.array([int(e) for e in enum_cls])
    bad = ~np.isin(values, allowed)
    if np.any(bad):
        i = int(np.argwhere(bad)[0][0])
        _fail(f"{fieldname}[{i}]", f"unknown {enum_cls.__name__} value {int(values.flat[i])}")


def validate_scene(scene: Scene) -> None:
    m, ag = scene.map, scene.agents
    if not (scene.meta.dt > 0 and np.isfinite(scene.meta.dt)):
        _fail("meta.dt", f"must be a positive finite number, got {scene.meta.dt}")
    if not isinstance(scene.meta.ability, Ability):
        _fail("meta.ability", f"unknown ability {scene.meta.ability!r}")
    lane_ids = [lane.id for lane in m.lanes]
    if len(set(lane_ids)) != len(lane_ids):
        _fail("map.lanes", "duplicate lane ids")
    known = set(lane_ids)
    for i, lane in enumerate(m.lanes):
        f = f"map.lanes[{i}]"
        _check_polyline(lane.centerline, f + ".centerline", 2)
        _check_polyline(lane.left_boundary, f + ".left_boundary")
        _check_polyline(lane.right_boundary, f + ".right_boundary")
        if not isinstance(lane.lane_type, LaneType):
            _fail(f + ".lane_type", f"unknown lane type {lane.lane_type!r}")
        for name in ("successors", "predecessors"):
            for j in getattr(lane, name):
                if j not in known:
                    _fail(f"{f}.{name}", f"refers to unknown lane id {j}")
        for name in ("left_neighbor", "right_neighbor"):
            j = getattr(lane, name)
            if j is not None and j not in known:
                _fail(f"{f}.{name}", f"refers to unknown lane id {j}")
        if not (np.isfinite(lane.speed_limit) and lane.speed_limit > 0):
            _fail(f + ".speed_limit", f"must be positive and finite, got {lane.speed_limit}")
    for name in ("road_edges", "drivable_areas", "crosswalks"):
        for i, p in enumerate(getattr(m, name)):
            _check_polyline(p, f"map.{name}[{i}]", 3 if name != "road_edges" else 2)
    for i, sl in enumerate(m.stop_lines):
        if sl.points.shape != (2, 2):
            _fail(f"map.stop_lines[{i}].points", f"expected shape (2, 2), got {sl.points.shape}")
        _check_finite(sl.points, f"map.stop_lines[{i}].points")
        for j in sl.lane_ids:
            if j not in known:
                _fail(f"map.stop_lines[{i}].lane_ids", f"refers to unknown lane id {j}")
    S = ag.num_steps
    for i, tl in enumerate(m.traffic_lights):
        f = f"map.traffic_lights[{i}]"
        for name in ("position", "stop_point"):
            v = getattr(tl, name)
            if v.shape != (2,):
                _fail(f"{f}.{name}", f"expected shape (2,), got {v.shape}")
            _check_finite(v, f"{f}.{name}")
        if tl.states.shape != (S,):
            _fail(f + ".states", f"expected {S} per-step states, got {tl.states.shape[0]}")
        _check_enum(tl.states, LightState, f + ".states")
        for j in tl.lane_ids:
            if j not in known:
                _fail(f + ".lane_ids", f"refers to unknown lane id {j}")
    for i, ss in enumerate(m.stop_signs):
        if ss.position.shape != (2,):
            _fail(f"map.stop_signs[{i}].position", f"expected shape (2,), got {ss.position.shape}")
        _check_finite(ss.position, f"map.stop_signs[{i}].position")
        for j in ss.lane_ids:
            if j not in known:
                _fail(f"map.stop_signs[{i}].lane_ids", f"refers to unknown lane id {j}")

    A = ag.num_agents
    if A == 0:
        _fail("agents", "a scene needs at least the ego agent")
    if S < 1:
        _fail("agents.states", "a scene needs at least one step")
    if len(set(ag.ids)) != A:
        _fail("agents.ids", "duplicate agent ids")
    for name, shape in (("types", (A,)), ("length", (A,)), ("width", (A,)), ("behavior", (A,)),
                        ("role", (A,)), ("planner", (A,)), ("states", (A, S, 5)),
                        ("valid", (A, S))):
        arr = getattr(ag, name)
        if arr.shape != shape:
            _fail(f"agents.{name}", f"expected shape {shape}, got {arr.shape}")
    _check_finite(ag.states, "agents.states")
    _check_finite(ag.length, "agents.length")
    _check_finite(ag.width, "agents.width")
    if np.any(ag.length <= 0) or np.any(ag.width <= 0):
        i = int(np.argwhere((ag.length <= 0) | (ag.width <= 0))[0][0])
        _fail(f"agents[{i}].size", "length and width must be positive")
    _check_enum(ag.types, AgentType, "agents.types")
    _check_enum(ag.behavior, Behavior, "agents.behavior")
    _check_enum(ag.role, Role, "agents.role")
    if np.any(ag.planner < -1):
        _fail("agents.planner", "planner override must be -1 (by behavior) or an index >= 0")
    if not (0 <= scene.ego_index < A):
        _fail("ego.index", f"ego index {scene.ego_index} out of range for {A} agents")
    for j in scene.route_lanes:
        if j not in known:
            _fail("ego.route_lanes", f"refers to unknown lane id {j}")
    _check_polyline(scene.route, "ego.route")
    if scene.commands.shape != (S,):
        _fail("commands", f"expected {S} per-step commands, got {scene.commands.shape}")
    _check_enum(scene.commands, Command, "commands")
    if scene.goal is not None:
        g = scene.goal
        if not g.polygons:
            _fail("goal.polygons", "a goal region needs at least one polygon")
        for i, p in enumerate(g.polygons):
            _check_polyline(p, f"goal.polygons[{i}]", 3)
        if not 0 <= g.step_start <= g.step_end:
            _fail("goal.steps", f"expected 0 <= step_start <= step_end, got {g.step_start}, "
                                f"{g.step_end}")
        for j in g.lane_ids:
            if j not in known:
                _fail("goal.lane_ids", f"refers to unknown lane id {j}")
    check_scene_bounds(scene)  # finite but absurd values (maple.limits)
