"""The entity-path schema of MAPLE's Rerun recordings: application id, colours, path functions
and the closed lists of terms and kinds. The writers (:mod:`workbench.rerun.rollout_logger`,
:mod:`workbench.rerun.sim_logger`), the blueprints and the reader (:mod:`workbench.recordings`)
all name their entities through this module; the package docstring lists the paths.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

APPLICATION_ID = "maple"
REWARD_TERMS: tuple[str, ...] = ("global", "vehicle", "diversity", "total", "advantage")
"""Per-rollout reward series under ``plots/reward/<term>``."""
STEP_TERMS: tuple[str, ...] = ("rc", "ttc_penalty", "prog_loss", "vehicle_step")
"""Per-step, per-controlled-agent reward terms under ``plots/reward_step/<k>/<term>``."""
MAP_KINDS: tuple[str, ...] = ("centerlines", "boundaries", "road_edges", "crosswalks",
                              "stop_lines")
"""The kinds of map line strips under ``world/<S>/map/<kind>``."""
ROLES: tuple[str, ...] = ("ego", "reactive", "background")
ROLE_COLORS = np.array([[230, 60, 60], [40, 120, 230], [150, 150, 150]], dtype=np.uint8)
"""(3, 3) uint8 RGB per role index (ego red, reactive blue, background grey)."""
MAP_COLORS = {"centerlines": (120, 120, 120), "boundaries": (200, 200, 200),
              "road_edges": (240, 240, 240), "crosswalks": (230, 200, 60),
              "stop_lines": (230, 80, 80)}
BOX_HEIGHT = 1.5
"""Height (m) of the agent boxes."""

SIM_EVENT_LEVELS = {"route_deviation": "ERROR", "blocked": "ERROR", "timeout": "ERROR"}
"""TextLog level of a :class:`~maple.eval.sim.SimEvent` kind (default ``WARN``)."""
ROUTE_METRICS: tuple[str, ...] = ("route_completion", "progress", "route_length", "driven",
                                  "off_route_share", "time_budget", "num_events")
"""Final metrics of a route: ``plots/route_metrics/<name>`` and the ``routes/<r>`` values."""

DEFAULT_TIMELINE = "rollout_step"
"""The timeline a training or workbench recording opens on (frames d = 0..T of a rollout)."""
SIM_TIMELINE = "sim_time"
"""The timeline a closed-loop simulator recording opens on (seconds)."""


def part(name: object) -> str:
    """One entity-path component for an arbitrary name (scene id, agent id)."""
    return rr.escape_entity_path_part(str(name))


def trace_key(train_step: int, prefix: str | None = None) -> str:
    """The key ``[<prefix>/]step_<train_step:06d>`` of a logged trace."""
    step = f"step_{int(train_step):06d}"
    return f"{prefix}/{step}" if prefix else step


def world_root(scene_id: str, key: str | None = None) -> str:
    """``world/<S>[/<k>]``: the parent of the ``group_<q>`` entities of trace ``key`` (or of
    the entities of a simulator route ``key``); ``world/<S>`` alone without a key."""
    return f"world/{part(scene_id)}" + (f"/{key}" if key else "")


def reward_path(term: str, group: int, prefix: str | None = None) -> str:
    """``plots/reward/<term>/[<prefix>/]group_<q>``: a per-rollout reward series."""
    return f"plots/reward/{term}/" + (f"{prefix}/" if prefix else "") + f"group_{group}"


def planner_table_path(prefix: str | None = None) -> str:
    """``tables/[<prefix>/]planners``: the planner table of the traces of ``prefix``."""
    return "tables/" + (f"{prefix}/" if prefix else "") + "planners"


def ttc_path(key: str, group: int, minimum: bool = False) -> str:
    """``plots/ttc[_min]/<k>/group_<q>``: TTC per agent slot (or its minimum) of a trace."""
    return f"plots/{'ttc_min' if minimum else 'ttc'}/{key}/group_{group}"


def step_reward_path(key: str, term: str, group: int) -> str:
    """``plots/reward_step/<k>/<term>/group_<q>``: a per-step reward term of a trace."""
    return f"plots/reward_step/{key}/{term}/group_{group}"


def sim_route_key(route_id: object) -> str:
    """``route_<id>``: the entity name of a route (the id escaped into one path part)."""
    return f"route_{part(route_id)}"


__all__ = [
    "APPLICATION_ID", "BOX_HEIGHT", "DEFAULT_TIMELINE", "MAP_COLORS", "MAP_KINDS",
    "REWARD_TERMS", "ROLES", "ROLE_COLORS", "ROUTE_METRICS", "SIM_EVENT_LEVELS", "SIM_TIMELINE",
    "STEP_TERMS", "part", "planner_table_path", "reward_path", "sim_route_key",
    "step_reward_path", "trace_key", "ttc_path", "world_root",
]
