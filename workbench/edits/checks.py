"""Checked values of an edit and the validation of a step-0 footprint (on the map, no
overlap); every refusal is a :class:`~maple.errors.MapleInputError` whose ``field`` reads
``agents[<agent id>].<attribute>``."""

from __future__ import annotations

import math

import numpy as np
import torch

from maple.errors import MapleInputError
from maple.geometry import pairwise_overlap, points_in_any_polygon, project_to_polyline
from maple.scene.types import YAW, AgentTracks, Scene

MAX_LANE_DISTANCE = 5.0
"""An agent whose step-0 centre is farther than this (m) from every lane centerline, and
outside every drivable area and crosswalk, is off the map."""


def fail(agent_id: object, attribute: str, reason: str) -> MapleInputError:
    return MapleInputError(reason, field=f"agents[{agent_id}].{attribute}")


def finite(agent_id: object, attribute: str, value: object, *, minimum: float | None = None,
            positive: bool = False) -> float:
    """``value`` as a float, checked finite (and >= ``minimum`` / > 0)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise fail(agent_id, attribute, f"must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise fail(agent_id, attribute, f"must be finite, got {v}")
    if positive and v <= 0:
        raise fail(agent_id, attribute, f"must be positive, got {v}")
    if minimum is not None and v < minimum:
        raise fail(agent_id, attribute, f"must be >= {minimum}, got {v}")
    return v


def enum_value(agent_id: str, attribute: str, cls: type, value: object):
    try:
        return cls(int(value))  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise fail(agent_id, attribute, f"unknown {cls.__name__} {value!r}") from None


def agent_index(scene: Scene, agent_id: str, attribute: str = "id") -> int:
    try:
        return scene.agents.ids.index(str(agent_id))
    except ValueError:
        raise fail(agent_id, attribute, "unknown agent id") from None


def ref_step(agents: AgentTracks, i: int) -> int:
    steps = np.flatnonzero(agents.valid[i])
    if len(steps) == 0:
        raise fail(agents.ids[i], "valid", "the agent is never valid")
    return int(steps[0])


def check_placement(scene: Scene, agent_id: str) -> None:
    """Raises :class:`MapleInputError` when agent ``agent_id`` is off the map or overlaps
    another agent valid at its reference step (both judged at that step)."""
    ag = scene.agents
    i = agent_index(scene, agent_id)
    k = ref_step(ag, i)
    xy = ag.states[i, k, :2]
    p = torch.as_tensor(xy, dtype=torch.float64)
    near = any(float(project_to_polyline(p, torch.as_tensor(lane.centerline)).distance)
               <= MAX_LANE_DISTANCE for lane in scene.map.lanes)
    areas = list(scene.map.drivable_areas) + list(scene.map.crosswalks)
    inside = bool(areas) and bool(points_in_any_polygon(p, areas))
    if not (near or inside):
        raise fail(agent_id, "position",
                    f"off the map: ({xy[0]:.2f}, {xy[1]:.2f}) is more than {MAX_LANE_DISTANCE} m "
                    "from every lane and outside every drivable area")
    overlap = pairwise_overlap(torch.as_tensor(ag.states[:, k, :2]),
                               torch.as_tensor(ag.states[:, k, YAW]),
                               torch.as_tensor(ag.length), torch.as_tensor(ag.width),
                               torch.as_tensor(ag.valid[:, k]))[i].numpy()
    if overlap.any():
        other = ag.ids[int(np.flatnonzero(overlap)[0])]
        raise fail(agent_id, "position", f"overlaps agent {other!r} at step {k}")


__all__ = ["MAX_LANE_DISTANCE", "agent_index", "check_placement", "enum_value", "fail", "finite",
           "ref_step"]
