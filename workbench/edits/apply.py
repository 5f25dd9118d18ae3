"""Applying one edit: a new, validated scene (the input is never changed)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from maple.errors import MapleInputError
from maple.geometry.planar import arc_length, polyline_length, wrap_angle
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
from workbench.edits.checks import agent_index, check_placement, enum_value, fail, finite, ref_step
from workbench.edits.kinds import (
    AddAgent,
    DeleteAgent,
    Edit,
    MoveAgent,
    SetBehavior,
    SetPlanner,
    SetRole,
    SetSize,
    SetSpeed,
    SetType,
)
from workbench.edits.tracks import along, copy_agents, lane_path, path_yaws


def _move(scene: Scene, e: MoveAgent) -> tuple[AgentTracks, str | None]:
    x = finite(e.agent_id, "x", e.x)
    y = finite(e.agent_id, "y", e.y)
    yaw = finite(e.agent_id, "yaw", e.yaw)
    i = agent_index(scene, e.agent_id)
    ag = copy_agents(scene.agents)
    k = ref_step(ag, i)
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
        raise fail(e.agent_id, "speed", "give exactly one of speed or scale")
    i = agent_index(scene, e.agent_id)
    ag = copy_agents(scene.agents)
    k = ref_step(ag, i)
    steps = np.flatnonzero(ag.valid[i])  # (K,) valid steps, steps[0] == k
    st = ag.states[i]
    pts, yaws = st[steps, :2], st[steps, YAW]
    cum = arc_length(pts)
    if e.scale is not None:
        f = finite(e.agent_id, "speed_scale", e.scale, minimum=0.0)
        s = f * cum
        speed, accel = f * st[steps, SPEED], f * st[steps, ACCEL]
    else:
        v = finite(e.agent_id, "speed", e.speed, minimum=0.0)
        s = v * (steps - k) * scene.meta.dt
        speed, accel = np.full(len(steps), v), np.zeros(len(steps))
    xy, yaw = along(pts, yaws, s, float(st[k, YAW]))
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
            raise fail(agent_id, "id", "agent id is empty or already used")
    arc = finite(agent_id, "arc_length", e.arc_length, minimum=0.0)
    v = finite(agent_id, "speed", e.speed, minimum=0.0)
    length = finite(agent_id, "length", e.length, positive=True)
    width = finite(agent_id, "width", e.width, positive=True)
    atype = enum_value(agent_id, "type", AgentType, e.agent_type)
    behavior = enum_value(agent_id, "behavior", Behavior, e.behavior)
    role = enum_value(agent_id, "role", Role, e.role)
    try:
        lane = scene.map.lane(int(e.lane_id))
    except (KeyError, TypeError, ValueError):
        raise fail(agent_id, "lane_id", f"unknown lane id {e.lane_id!r}") from None
    lane_len = polyline_length(lane.centerline)
    if arc > lane_len:
        raise fail(agent_id, "arc_length", f"{arc} m is past the lane's end ({lane_len:.2f} m)")
    S, dt = scene.num_steps, scene.meta.dt
    s = arc + v * np.arange(S) * dt
    path = lane_path(scene, lane.id, float(s[-1]))
    xy, yaw = along(path, path_yaws(path), s, 0.0)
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
    i = agent_index(scene, e.agent_id)  # type: ignore[union-attr]
    aid = scene.agents.ids[i]
    ag = copy_agents(scene.agents)
    if isinstance(e, SetType):
        ag.types[i] = enum_value(aid, "type", AgentType, e.agent_type)
        return ag, None
    if isinstance(e, SetSize):
        ag.length[i] = finite(aid, "length", e.length, positive=True)
        ag.width[i] = finite(aid, "width", e.width, positive=True)
        return ag, aid
    if isinstance(e, SetRole):
        if i == scene.ego_index:
            raise fail(aid, "role", "the ego's role cannot be changed")
        ag.role[i] = enum_value(aid, "role", Role, e.role)
        return ag, None
    if isinstance(e, SetBehavior):
        ag.behavior[i] = enum_value(aid, "behavior", Behavior, e.behavior)
        return ag, None
    assert isinstance(e, SetPlanner)
    try:
        planner = int(e.planner)
    except (TypeError, ValueError):
        raise fail(aid, "planner", f"must be an integer, got {e.planner!r}") from None
    if planner != -1 and not 1 <= planner <= np.iinfo(np.int16).max:
        raise fail(aid, "planner", f"must be -1 (by behavior) or a pool id >= 1, got {planner}")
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
        i = agent_index(scene, edit.agent_id)
        if i == ego:
            raise fail(edit.agent_id, "id", "the ego cannot be deleted")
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


__all__ = ["apply_edit"]
