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

The package's modules: :mod:`~workbench.edits.kinds` (the dataclasses),
:mod:`~workbench.edits.checks` (checked values, placement), :mod:`~workbench.edits.tracks`
(paths along tracks and lanes, the lane nearest to a point), :mod:`~workbench.edits.apply`,
:mod:`~workbench.edits.history` and :mod:`~workbench.edits.files` (safe paths, saving).
"""

from workbench.edits.apply import apply_edit
from workbench.edits.checks import MAX_LANE_DISTANCE, check_placement
from workbench.edits.files import (
    MAX_NAME_BYTES,
    MAX_PATH_BYTES,
    SCENE_SUFFIXES,
    safe_path,
    save_scene_json,
)
from workbench.edits.history import EditHistory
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
from workbench.edits.tracks import nearest_lane

__all__ = ["MAX_LANE_DISTANCE", "MAX_NAME_BYTES", "MAX_PATH_BYTES", "SCENE_SUFFIXES", "AddAgent",
           "DeleteAgent", "Edit", "EditHistory", "MoveAgent", "SetBehavior", "SetPlanner",
           "SetRole", "SetSize", "SetSpeed", "SetType", "apply_edit", "check_placement",
           "nearest_lane", "safe_path", "save_scene_json"]
