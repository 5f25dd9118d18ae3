"""The edits of a scene's agents: one small frozen dataclass per kind (see
:mod:`workbench.edits` for what each does to the tracks)."""

from __future__ import annotations

from dataclasses import dataclass

from maple.scene.types import AgentType, Behavior, Role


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


__all__ = ["AddAgent", "DeleteAgent", "Edit", "MoveAgent", "SetBehavior", "SetPlanner", "SetRole",
           "SetSize", "SetSpeed", "SetType"]
