"""Edits of a scene's agents for the workbench: pure functions, no browser.

An :data:`Edit` is one small frozen dataclass (move, set speed, type, size, role, behavior,
planner, add, delete). :func:`apply_edit` returns a **new** :class:`~maple.scene.types.Scene`
(the input is never mutated; the map is shared, it is not edited) or raises
:class:`~maple.errors.MapleInputError` whose ``field`` reads ``agents[<agent id>].<attribute>``.
:class:`EditHistory` keeps the original scene and a stack for undo / reset;
:func:`save_scene_json` writes an edited scene inside a configured directory only.

Track conventions (``AgentTracks.states`` (A, S, 5) ``[x, y, yaw, speed, accel]``, world frame):

- The *reference step* of an agent is its first valid step (step 0 for every agent the
  generator writes); "step-0 pose" below means the pose there.
- :class:`MoveAgent`: the whole track is moved rigidly, rotated about the reference pose by the
  yaw change and translated so that the reference pose becomes ``(x, y, yaw)``.
- :class:`SetSpeed`: the agent keeps its logged *path* and only changes how fast it travels
  along it. ``scale``: the logged arc length at every step is multiplied by ``scale`` (so 1.0
  is the identity, 0.0 stops the agent at its reference pose) and speed / accel are scaled;
  ``speed``: a constant speed from the reference step (accel 0). Beyond the logged path's end
  the agent goes straight on along its last heading.
- :class:`AddAgent`: a new agent on a lane centerline at an arc length, driving at constant
  speed along the lane (and its first successors, then straight on).

Validation after an edit that changes an agent's step-0 footprint (move, size, add): the box
must be *on the map* (its centre within :data:`MAX_LANE_DISTANCE` of a lane centerline, or
inside a drivable area or a crosswalk) and must not overlap another agent valid at step 0
(:func:`maple.geometry.pairwise_overlap`). Agents that already overlap in the original scene
are left alone.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from maple.errors import MapleInputError
from maple.geometry import pairwise_overlap, points_in_any_polygon, project_to_polyline
from maple.geometry.planar import arc_length, polyline_length, wrap_angle
from maple.scene.io import save_scene
from maple.scene.types import (
    ACCEL,
    SPEED,
    YAW,
    AgentTracks,
    AgentType,
    Behavior,
    Role,
    Scene,
    validate_scene,
)

MAX_LANE_DISTANCE = 5.0
"""An agent whose step-0 centre is farther than this (m) from every lane centerline, and
outside every drivable area and crosswalk, is off the map."""


# ------------------------------------------------------------------------------------------
# the edits


@dataclass(frozen=True)
class MoveAgent:
    """Put agent ``agent_id``'s reference (step-0) pose at ``x``, ``y`` (m), ``yaw`` (rad); the
    rest of its track follows rigidly."""

    agent_id: str
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class SetSpeed:
    """Change how fast agent ``agent_id`` travels its logged path: exactly one of ``speed``
    (constant, m/s, >= 0) or ``scale`` (factor >= 0 on the logged profile)."""

    agent_id: str
    speed: float | None = None
    scale: float | None = None


@dataclass(frozen=True)
class SetType:
    """Set agent ``agent_id``'s :class:`AgentType`."""

    agent_id: str
    agent_type: AgentType


@dataclass(frozen=True)
class SetSize:
    """Set agent ``agent_id``'s box ``length`` and ``width`` (m, > 0)."""

    agent_id: str
    length: float
    width: float


@dataclass(frozen=True)
class SetRole:
    """Set agent ``agent_id``'s :class:`Role` override (REACTIVE, BACKGROUND or AUTO)."""

    agent_id: str
    role: Role


@dataclass(frozen=True)
class SetBehavior:
    """Set agent ``agent_id``'s :class:`Behavior` category."""

    agent_id: str
    behavior: Behavior


@dataclass(frozen=True)
class SetPlanner:
    """Set agent ``agent_id``'s planner override: a pool id >= 1 (behaviour planner K, stored
    in the scene as index K - 1), or -1 (from its behavior)."""

    agent_id: str
    planner: int


@dataclass(frozen=True)
class AddAgent:
    """A new agent on lane ``lane_id`` at ``arc_length`` (m from the centerline's start), heading
    along the lane, at constant ``speed`` (m/s). ``agent_id`` None: the first free ``new_<k>``."""

    lane_id: int
    arc_length: float
    speed: float = 0.0
    agent_id: str | None = None
    agent_type: AgentType = AgentType.CAR
    length: float = 4.5
    width: float = 2.0
    behavior: Behavior = Behavior.UNKNOWN
    role: Role = Role.REACTIVE


@dataclass(frozen=True)
class DeleteAgent:
    """Remove agent ``agent_id`` (not the ego)."""

    agent_id: str


Edit = (MoveAgent | SetSpeed | SetType | SetSize | SetRole | SetBehavior | SetPlanner | AddAgent
        | DeleteAgent)


# ------------------------------------------------------------------------------------------
# helpers


def _fail(agent_id: object, attribute: str, reason: str) -> MapleInputError:
    return MapleInputError(reason, field=f"agents[{agent_id}].{attribute}")


def _finite(agent_id: object, attribute: str, value: object, *, minimum: float | None = None,
            positive: bool = False) -> float:
    """``value`` as a float, checked finite (and >= ``minimum`` / > 0)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise _fail(agent_id, attribute, f"must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise _fail(agent_id, attribute, f"must be finite, got {v}")
    if positive and v <= 0:
        raise _fail(agent_id, attribute, f"must be positive, got {v}")
    if minimum is not None and v < minimum:
        raise _fail(agent_id, attribute, f"must be >= {minimum}, got {v}")
    return v


def _enum(agent_id: str, attribute: str, cls: type, value: object):
    try:
        return cls(int(value))  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise _fail(agent_id, attribute, f"unknown {cls.__name__} {value!r}") from None


def _index(scene: Scene, agent_id: str, attribute: str = "id") -> int:
    try:
        return scene.agents.ids.index(str(agent_id))
    except ValueError:
        raise _fail(agent_id, attribute, "unknown agent id") from None


def _ref_step(agents: AgentTracks, i: int) -> int:
    steps = np.flatnonzero(agents.valid[i])
    if len(steps) == 0:
        raise _fail(agents.ids[i], "valid", "the agent is never valid")
    return int(steps[0])


def _copy_agents(agents: AgentTracks) -> AgentTracks:
    return agents.select(slice(None))


def _along(points: np.ndarray, yaws: np.ndarray, s: np.ndarray, start_yaw: float
           ) -> tuple[np.ndarray, np.ndarray]:
    """Poses at arc lengths ``s`` (K,) along the path ``points`` (P, 2) whose headings are
    ``yaws`` (P,); straight on past either end. Returns xy (K, 2) and yaw (K,)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points, yaws = points[keep], np.unwrap(yaws[keep])
    s = np.asarray(s, np.float64)
    if len(points) < 2:  # a stationary path: straight on along the start heading
        d = np.array([math.cos(start_yaw), math.sin(start_yaw)])
        return points[0] + s[:, None] * d, np.full(len(s), wrap_angle(start_yaw))
    cum = arc_length(points)
    xy = np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], -1)
    yaw = np.interp(s, cum, yaws)
    for end, sel, base, ref in ((0, s < 0, points[0], 0.0), (-1, s > cum[-1], points[-1], cum[-1])):
        if np.any(sel):
            a = points[1] - points[0] if end == 0 else points[-1] - points[-2]
            h = math.atan2(a[1], a[0])
            xy[sel] = base + (s[sel] - ref)[:, None] * np.array([math.cos(h), math.sin(h)])
            yaw[sel] = h
    return xy, wrap_angle(yaw)


def _lane_path(scene: Scene, lane_id: int, length: float) -> np.ndarray:
    """The centerline of ``lane_id`` followed by its first successors until ``length`` (m)."""
    lane = scene.map.lane(lane_id)
    parts, seen = [lane.centerline], {lane_id}
    total = polyline_length(lane.centerline)
    while total < length and lane.successors and lane.successors[0] not in seen:
        lane = scene.map.lane(lane.successors[0])
        seen.add(lane.id)
        parts.append(lane.centerline[1:])
        total += polyline_length(lane.centerline)
    return np.concatenate(parts, axis=0)


def _path_yaws(points: np.ndarray) -> np.ndarray:
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


# ------------------------------------------------------------------------------------------
# validation of a step-0 footprint


def check_placement(scene: Scene, agent_id: str) -> None:
    """Raises :class:`MapleInputError` when agent ``agent_id`` is off the map or overlaps
    another agent valid at its reference step (both judged at that step)."""
    ag = scene.agents
    i = _index(scene, agent_id)
    k = _ref_step(ag, i)
    xy = ag.states[i, k, :2]
    p = torch.as_tensor(xy, dtype=torch.float64)
    near = any(float(project_to_polyline(p, torch.as_tensor(lane.centerline)).distance)
               <= MAX_LANE_DISTANCE for lane in scene.map.lanes)
    areas = list(scene.map.drivable_areas) + list(scene.map.crosswalks)
    inside = bool(areas) and bool(points_in_any_polygon(p, areas))
    if not (near or inside):
        raise _fail(agent_id, "position",
                    f"off the map: ({xy[0]:.2f}, {xy[1]:.2f}) is more than {MAX_LANE_DISTANCE} m "
                    "from every lane and outside every drivable area")
    overlap = pairwise_overlap(torch.as_tensor(ag.states[:, k, :2]),
                               torch.as_tensor(ag.states[:, k, YAW]),
                               torch.as_tensor(ag.length), torch.as_tensor(ag.width),
                               torch.as_tensor(ag.valid[:, k]))[i].numpy()
    if overlap.any():
        other = ag.ids[int(np.flatnonzero(overlap)[0])]
        raise _fail(agent_id, "position", f"overlaps agent {other!r} at step {k}")


# ------------------------------------------------------------------------------------------
# applying an edit


def _move(scene: Scene, e: MoveAgent) -> tuple[AgentTracks, str | None]:
    x = _finite(e.agent_id, "x", e.x)
    y = _finite(e.agent_id, "y", e.y)
    yaw = _finite(e.agent_id, "yaw", e.yaw)
    i = _index(scene, e.agent_id)
    ag = _copy_agents(scene.agents)
    k = _ref_step(ag, i)
    st = ag.states[i]
    x0, y0, yaw0 = st[k, 0], st[k, 1], st[k, YAW]
    dyaw = yaw - yaw0
    c, s = math.cos(dyaw), math.sin(dyaw)
    rx, ry = st[:, 0] - x0, st[:, 1] - y0
    st[:, 0] = x + c * rx - s * ry
    st[:, 1] = y + s * rx + c * ry
    st[:, YAW] = wrap_angle(st[:, YAW] + dyaw)
    return ag, ag.ids[i]


def _speed(scene: Scene, e: SetSpeed) -> tuple[AgentTracks, str | None]:
    if (e.speed is None) == (e.scale is None):
        raise _fail(e.agent_id, "speed", "give exactly one of speed or scale")
    i = _index(scene, e.agent_id)
    ag = _copy_agents(scene.agents)
    k = _ref_step(ag, i)
    steps = np.flatnonzero(ag.valid[i])  # (K,) valid steps, steps[0] == k
    st = ag.states[i]
    pts, yaws = st[steps, :2], st[steps, YAW]
    cum = arc_length(pts)
    if e.scale is not None:
        f = _finite(e.agent_id, "speed_scale", e.scale, minimum=0.0)
        s = f * cum
        speed, accel = f * st[steps, SPEED], f * st[steps, ACCEL]
    else:
        v = _finite(e.agent_id, "speed", e.speed, minimum=0.0)
        s = v * (steps - k) * scene.meta.dt
        speed, accel = np.full(len(steps), v), np.zeros(len(steps))
    xy, yaw = _along(pts, yaws, s, float(st[k, YAW]))
    st[steps, :2], st[steps, YAW] = xy, yaw
    st[steps, SPEED], st[steps, ACCEL] = speed, accel
    return ag, None


def _add(scene: Scene, e: AddAgent) -> tuple[AgentTracks, str | None]:
    ids = scene.agents.ids
    if e.agent_id is None:
        n = 0
        while f"new_{n}" in ids:
            n += 1
        agent_id = f"new_{n}"
    else:
        agent_id = str(e.agent_id)
        if not agent_id or agent_id in ids:
            raise _fail(agent_id, "id", "agent id is empty or already used")
    arc = _finite(agent_id, "arc_length", e.arc_length, minimum=0.0)
    v = _finite(agent_id, "speed", e.speed, minimum=0.0)
    length = _finite(agent_id, "length", e.length, positive=True)
    width = _finite(agent_id, "width", e.width, positive=True)
    atype = _enum(agent_id, "type", AgentType, e.agent_type)
    behavior = _enum(agent_id, "behavior", Behavior, e.behavior)
    role = _enum(agent_id, "role", Role, e.role)
    try:
        lane = scene.map.lane(int(e.lane_id))
    except (KeyError, TypeError, ValueError):
        raise _fail(agent_id, "lane_id", f"unknown lane id {e.lane_id!r}") from None
    lane_len = polyline_length(lane.centerline)
    if arc > lane_len:
        raise _fail(agent_id, "arc_length", f"{arc} m is past the lane's end ({lane_len:.2f} m)")
    S, dt = scene.num_steps, scene.meta.dt
    s = arc + v * np.arange(S) * dt
    path = _lane_path(scene, lane.id, float(s[-1]))
    xy, yaw = _along(path, _path_yaws(path), s, 0.0)
    states = np.zeros((1, S, 5))
    states[0, :, :2], states[0, :, YAW], states[0, :, SPEED] = xy, yaw, v
    new = AgentTracks.build([agent_id], [atype], [length], [width], states, np.ones((1, S), bool),
                            behavior=[behavior], role=[role])
    old = scene.agents
    ag = AgentTracks(
        ids=list(old.ids) + new.ids,
        **{f.name: np.concatenate([getattr(old, f.name), getattr(new, f.name)])
           for f in dataclasses.fields(AgentTracks) if f.name != "ids"},
    )
    return ag, agent_id


def _attribute(scene: Scene, e: Edit) -> tuple[AgentTracks, str | None]:
    i = _index(scene, e.agent_id)  # type: ignore[union-attr]
    aid = scene.agents.ids[i]
    ag = _copy_agents(scene.agents)
    if isinstance(e, SetType):
        ag.types[i] = _enum(aid, "type", AgentType, e.agent_type)
        return ag, None
    if isinstance(e, SetSize):
        ag.length[i] = _finite(aid, "length", e.length, positive=True)
        ag.width[i] = _finite(aid, "width", e.width, positive=True)
        return ag, aid
    if isinstance(e, SetRole):
        if i == scene.ego_index:
            raise _fail(aid, "role", "the ego's role cannot be changed")
        ag.role[i] = _enum(aid, "role", Role, e.role)
        return ag, None
    if isinstance(e, SetBehavior):
        ag.behavior[i] = _enum(aid, "behavior", Behavior, e.behavior)
        return ag, None
    assert isinstance(e, SetPlanner)
    try:
        planner = int(e.planner)
    except (TypeError, ValueError):
        raise _fail(aid, "planner", f"must be an integer, got {e.planner!r}") from None
    if planner != -1 and not 1 <= planner <= np.iinfo(np.int16).max:
        raise _fail(aid, "planner", f"must be -1 (by behavior) or a pool id >= 1, got {planner}")
    ag.planner[i] = planner - 1 if planner > 0 else -1  # the scene stores an index from 0
    return ag, None


def apply_edit(scene: Scene, edit: Edit) -> Scene:
    """``scene`` with ``edit`` applied: a new, validated scene (``meta.source`` "edited").

    Raises :class:`MapleInputError` (``field`` ``agents[<id>].<attribute>``) for non-finite or
    negative values, an unknown agent or lane id, deleting the ego, and (for move, size and
    add) an agent off the map or overlapping another at step 0. ``scene`` is never changed.
    """
    ego = scene.ego_index
    if isinstance(edit, DeleteAgent):
        i = _index(scene, edit.agent_id)
        if i == ego:
            raise _fail(edit.agent_id, "id", "the ego cannot be deleted")
        keep = np.arange(scene.agents.num_agents) != i
        agents, placed = scene.agents.select(keep), None
        ego = ego - int(i < ego)
    elif isinstance(edit, MoveAgent):
        agents, placed = _move(scene, edit)
    elif isinstance(edit, SetSpeed):
        agents, placed = _speed(scene, edit)
    elif isinstance(edit, AddAgent):
        agents, placed = _add(scene, edit)
    elif isinstance(edit, SetType | SetSize | SetRole | SetBehavior | SetPlanner):
        agents, placed = _attribute(scene, edit)
    else:
        raise MapleInputError(f"unknown edit {type(edit).__name__}", field="edit")
    meta = dataclasses.replace(scene.meta, source="edited")
    out = scene.replace(agents=agents, ego_index=ego, meta=meta)
    if placed is not None:
        check_placement(out, placed)
    validate_scene(out)
    return out


# ------------------------------------------------------------------------------------------
# history and saving


class EditHistory:
    """The original scene, the edits applied since, and the scene after each (undo stack).

    :meth:`apply` leaves the history unchanged when the edit is invalid (it raises).
    """

    def __init__(self, original: Scene):
        self.original = original
        self._scenes: list[Scene] = [original]
        self._edits: list[Edit] = []

    @property
    def current(self) -> Scene:
        return self._scenes[-1]

    @property
    def edits(self) -> tuple[Edit, ...]:
        return tuple(self._edits)

    @property
    def can_undo(self) -> bool:
        return bool(self._edits)

    def apply(self, edit: Edit) -> Scene:
        scene = apply_edit(self.current, edit)
        self._scenes.append(scene)
        self._edits.append(edit)
        return scene

    def undo(self) -> Scene:
        """Drops the last edit (nothing to undo: no change); returns the current scene."""
        if self._edits:
            self._scenes.pop()
            self._edits.pop()
        return self.current

    def reset(self) -> Scene:
        """Back to the original scene; returns it."""
        self._scenes, self._edits = [self.original], []
        return self.original


SCENE_SUFFIXES = (".json", ".json.gz")
MAX_NAME_BYTES = 200
"""Longest file name the workbench writes (the file systems' limit is 255 bytes; temporary
names add a prefix and a suffix)."""
MAX_PATH_BYTES = 1024


def safe_path(path: str | Path, root: str | Path, suffixes: tuple[str, ...] = SCENE_SUFFIXES
              ) -> Path:
    """``path`` (relative names are taken inside ``root``) resolved, refused with
    :class:`MapleInputError` (field ``path``) when it leaves ``root`` or lacks a suffix."""
    text = str(path)
    if not text.strip():
        raise MapleInputError("a file name is needed", field="path")
    if any(ord(c) < 32 or ord(c) == 127 for c in text):
        raise MapleInputError(f"{text!r} holds a control character (NUL, newline, ...): not a "
                              "file name", field="path")
    if len(text.encode("utf-8", "surrogateescape")) > MAX_PATH_BYTES or any(
            len(p.encode("utf-8", "surrogateescape")) > MAX_NAME_BYTES
            for p in Path(text).parts):
        raise MapleInputError(f"{text[:40]!r}... is too long (at most {MAX_NAME_BYTES} bytes "
                              f"a name, {MAX_PATH_BYTES} in all)", field="path")
    base = Path(root).resolve()
    target = (base / Path(path)).resolve()
    if target == base or not target.is_relative_to(base):
        raise MapleInputError(f"{str(path)!r} is outside the directory {str(base)!r}",
                              field="path")
    if not target.name.endswith(suffixes):
        raise MapleInputError(f"{target.name!r} must end with one of {suffixes}", field="path")
    return target


def save_scene_json(scene: Scene, path: str | Path, root: str | Path) -> Path:
    """Writes ``scene`` atomically (:func:`maple.scene.io.save_scene`) to ``path`` inside
    ``root`` (see :func:`safe_path`); returns the resolved path."""
    return save_scene(scene, safe_path(path, root))
