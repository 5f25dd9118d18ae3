"""Scenes and rollout traces as drawable arrays for the top-down view: pure functions.

The viser glue only hands these arrays to scene handles. Coordinates are the world frame of
the scene (metres, z up, z = 0 on the ground); line strips are lists of (N, 3) float32 arrays,
colours uint8 RGB. Traces are read through :func:`workbench.rerun_log.sample_view`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from maple.rewards import RewardConfig
from maple.scene.types import LightState, Scene
from workbench.rerun_log import BOX_HEIGHT, ROLE_COLORS, ROLES, SampleView, sample_view

MAP_ARRAY_KINDS: tuple[str, ...] = ("centerlines", "boundaries", "road_edges", "crosswalks",
                                    "stop_lines")
LIGHT_COLORS: dict[int, tuple[int, int, int]] = {
    int(LightState.UNKNOWN): (150, 150, 150),
    int(LightState.RED): (230, 40, 40),
    int(LightState.YELLOW): (240, 200, 40),
    int(LightState.GREEN): (40, 200, 80),
}
TABLE_REWARDS: tuple[str, ...] = ("global", "vehicle", "diversity", "total")
"""Reward terms (per rollout) in every :func:`comparison_table` row, as ``reward/<term>``."""


def _xyz(p: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(N, 2) -> (N, 3) float32 at height ``z``."""
    p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([p, np.full((len(p), 1), z)], axis=1).astype(np.float32)


def map_arrays(scene: Scene) -> dict[str, list[np.ndarray]]:
    """The map as line strips: kind (:data:`MAP_ARRAY_KINDS`) -> list of (N, 3) float32 at z = 0.

    ``centerlines`` one per lane; ``boundaries`` the non-empty left and right boundaries;
    ``road_edges``; ``crosswalks`` closed (first point repeated); ``stop_lines`` (2, 3) each.
    """
    m = scene.map
    bounds = [b for lane in m.lanes for b in (lane.left_boundary, lane.right_boundary)
              if len(b) >= 2]
    return {
        "centerlines": [_xyz(lane.centerline) for lane in m.lanes],
        "boundaries": [_xyz(b) for b in bounds],
        "road_edges": [_xyz(e) for e in m.road_edges if len(e) >= 2],
        "crosswalks": [_xyz(np.concatenate([c, c[:1]])) for c in m.crosswalks if len(c) >= 3],
        "stop_lines": [_xyz(sl.points) for sl in m.stop_lines],
    }


def light_colors(scene: Scene, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Traffic lights at scene step ``step`` (clipped to the scene): positions (L, 3) float32
    at z = 0 and colours (L, 3) uint8 by :class:`LightState` (:data:`LIGHT_COLORS`)."""
    lights = scene.map.traffic_lights
    if not lights:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    k = int(np.clip(step, 0, scene.num_steps - 1))
    pos = _xyz(np.stack([tl.position for tl in lights]))
    states = [int(tl.states[min(k, len(tl.states) - 1)]) for tl in lights]
    rgb = np.array([LIGHT_COLORS.get(s, LIGHT_COLORS[0]) for s in states], dtype=np.uint8)
    return pos, rgb


def agent_boxes(view: SampleView, step: int, member: int = 0) -> dict[str, Any]:
    """Boxes of the agents valid at rollout frame ``step`` (clipped to 0..R-1) of group member
    ``member`` of a :func:`sample_view`. n boxes:

    ``slots`` (n,) int agent slots; ``ids`` list of agent ids; ``centers`` (n, 3) float32 (z at
    half the box height); ``yaws`` (n,) float32; ``sizes`` (n, 3) float32 [length, width,
    height]; ``roles`` list of :data:`~workbench.rerun_log.ROLES` names; ``rgb`` (n, 3) uint8 by
    role; ``labels`` list (controlled agents: ``<id> [<planner>]``); ``ttc`` (n,) float32 s
    (inf: none); ``collision`` (n,) bool.
    """
    d = int(np.clip(step, 0, view.num_frames - 1))
    sel = np.flatnonzero(view.mask & view.valid[member, d])
    nc = view.num_controlled
    labels = []
    for a in sel:
        label = view.agent_ids[a]
        if a < nc and view.planner[member, a] >= 0:
            label += f" [{view.planner_names[int(view.planner[member, a])]}]"
        labels.append(label)
    n = len(sel)
    sizes = np.concatenate([view.size[sel].reshape(n, 2), np.full((n, 1), BOX_HEIGHT)], 1)
    return {
        "slots": sel.astype(np.int64),
        "ids": [view.agent_ids[a] for a in sel],
        "centers": _xyz(view.positions[member, d, sel], BOX_HEIGHT / 2),
        "yaws": view.yaw[member, d, sel].astype(np.float32),
        "sizes": sizes.astype(np.float32),
        "roles": [ROLES[int(r)] for r in view.roles[sel]],
        "rgb": ROLE_COLORS[view.roles[sel]],
        "labels": labels,
        "ttc": view.ttc[member, d, sel].astype(np.float32),
        "collision": view.collision[member, d, sel].copy(),
    }


def scene_extent(scene: Scene, margin: float = 20.0) -> float:
    """The larger side (m) of the map's bounding box plus ``margin``: a spacing for
    :func:`setup_offsets`."""
    x0, y0, x1, y1 = scene.map.bounds()
    return float(max(x1 - x0, y1 - y0) + margin)


def setup_offsets(n_setups: int, extent: float) -> np.ndarray:
    """(n, 2) float64 translations placing n = 1..4 copies of a scene side by side, ``extent``
    metres apart: one row for n <= 2, a 2 x 2 grid for 3 and 4 (row-major, rows going -y)."""
    if not 1 <= int(n_setups) <= 4:
        raise ValueError(f"n_setups must be 1..4, got {n_setups}")
    if not (math.isfinite(extent) and extent > 0):
        raise ValueError(f"extent must be positive and finite, got {extent}")
    n = int(n_setups)
    cols = 1 if n == 1 else 2
    idx = np.arange(n)
    return np.stack([(idx % cols) * extent, -(idx // cols) * extent], 1).astype(np.float64)


# ------------------------------------------------------------------------------------------
# comparing setups


def _min_finite(x: np.ndarray) -> float:
    return float(np.min(x)) if x.size else math.inf


def comparison_table(traces: Mapping[str, Any], sample: int = 0, member: int = 0,
                     reward_config: RewardConfig | None = None) -> list[dict[str, Any]]:
    """One row per setup (``traces``: setup name -> :class:`~maple.rollout.RolloutTrace`) for
    sample ``sample``, group member ``member``. Keys:

    ``setup``; ``collisions`` number of agents in a collision at some frame 1..T;
    ``ego_collision`` bool; ``min_ttc`` seconds over valid agents and frames 1..T (inf: none);
    ``progress`` the ego's route progress over the rollout (m: sum of its RC terms times
    ``reward_config.rc_norm``; NaN without rewards); ``reward/<term>`` for every
    :data:`TABLE_REWARDS` term (NaN without rewards); ``planners_used``; ``planners`` the
    ``<agent id>: <planner>`` assignment of the controlled agents.
    """
    cfg = reward_config or RewardConfig()
    rows = []
    for name, trace in traces.items():
        v = sample_view(trace, sample)
        valid = v.valid[member, 1:] & v.mask  # (T, A)
        coll = (v.collision[member, 1:] & valid).any(0)
        ttc = v.ttc[member, 1:][valid]
        row: dict[str, Any] = {"setup": str(name), "collisions": int(coll.sum()),
                               "ego_collision": bool(coll[0]), "min_ttc": _min_finite(ttc)}
        if "rc" in v.step_rewards:
            rc, ok = v.step_rewards["rc"][member, 0], v.step_valid[member, 0]
            row["progress"] = float(np.nansum(np.where(ok, rc, 0.0)) * cfg.rc_norm)
        else:
            row["progress"] = math.nan
        for term in TABLE_REWARDS:
            row[f"reward/{term}"] = (float(v.rewards[term][member]) if term in v.rewards
                                     else math.nan)
        ids = v.planner[member]
        row["planners_used"] = int(len(set(ids[ids >= 0].tolist())))
        row["planners"] = [f"{v.agent_ids[j]}: {v.planner_names[int(p)]}"
                           for j, p in enumerate(ids) if p >= 0 and v.mask[j]]
        rows.append(row)
    return rows


def comparison_series(traces: Mapping[str, Any], sample: int = 0, member: int = 0,
                      ttc_clip: float = 3.0) -> dict[str, Any]:
    """Series for plots, per setup name: ``frames`` setup -> (R,) frame indices; ``ttc_min``
    setup -> (R,) minimum TTC over valid agents (clipped to ``ttc_clip`` s, which also stands
    for none; NaN where no agent is valid); ``ego_ttc`` setup -> (R,) the ego's (same
    clipping); ``reward_step`` setup -> (T,) the controlled agents' vehicle reward summed per
    step d = 1..T (empty without rewards)."""
    out: dict[str, dict[str, np.ndarray]] = {"frames": {}, "ttc_min": {}, "ego_ttc": {},
                                             "reward_step": {}}
    for name, trace in traces.items():
        v = sample_view(trace, sample)
        valid = v.valid[member] & v.mask  # (R, A)
        ttc = np.minimum(v.ttc[member], ttc_clip)
        masked = np.where(valid, ttc, np.inf).min(1)
        out["frames"][name] = np.arange(v.num_frames)
        out["ttc_min"][name] = np.where(valid.any(1), masked, np.nan)
        out["ego_ttc"][name] = np.where(valid[:, 0], ttc[:, 0], np.nan)
        if "vehicle_step" in v.step_rewards:
            r = np.where(v.step_valid[member], v.step_rewards["vehicle_step"][member], 0.0)
            out["reward_step"][name] = np.nansum(r, 0)
        else:
            out["reward_step"][name] = np.zeros(0)
    return out
