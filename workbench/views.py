"""Scenes and rollout traces as drawable arrays for the top-down view: pure functions.

The viser glue only hands these arrays to scene handles. Coordinates are the world frame of
the scene (metres, z up, z = 0 on the ground); line strips are lists of (N, 3) float32 arrays,
colours uint8 RGB. Traces are read through :func:`workbench.sample_view.sample_view`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maple.rewards import RewardConfig
from maple.scene.types import LightState, Scene
from workbench.rerun.schema import BOX_HEIGHT, ROLE_COLORS, ROLES
from workbench.sample_view import SampleView, sample_view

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
    height]; ``roles`` list of :data:`~workbench.rerun.schema.ROLES` names; ``rgb`` (n, 3) uint8 by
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


def _as_view(trace: Any, sample: int) -> SampleView:
    return trace if isinstance(trace, SampleView) else sample_view(trace, sample)


def comparison_table(traces: Mapping[str, Any], sample: int = 0, member: int = 0,
                     reward_config: RewardConfig | None = None) -> list[dict[str, Any]]:
    """One row per setup (``traces``: setup name -> :class:`~maple.rollout.RolloutTrace`, or
    its :func:`~workbench.sample_view.sample_view` of sample ``sample``, which saves computing
    it again) for sample ``sample``, group member ``member``. Keys:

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
        v = _as_view(trace, sample)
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
    """Series for plots (``traces`` as for :func:`comparison_table`), per setup name:
    ``frames`` setup -> (R,) frame indices; ``ttc_min`` setup -> (R,) minimum TTC over valid
    agents (clipped to ``ttc_clip`` s, which also stands for none; NaN where no agent is
    valid); ``ego_ttc`` setup -> (R,) the ego's (same clipping); ``reward_step`` setup -> (T,)
    the controlled agents' vehicle reward summed per step d = 1..T (empty without rewards)."""
    out: dict[str, dict[str, np.ndarray]] = {"frames": {}, "ttc_min": {}, "ego_ttc": {},
                                             "reward_step": {}}
    for name, trace in traces.items():
        v = _as_view(trace, sample)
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


# ------------------------------------------------------------------------------------------
# trajectories and the comparison as text

PLANNER_PALETTE = np.array([
    [230, 60, 60], [31, 119, 180], [255, 127, 14], [44, 160, 44], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [188, 189, 34], [23, 190, 207], [127, 127, 127],
], dtype=np.uint8)
"""Colour of pool id p (0 = the ego planner) is ``PLANNER_PALETTE[p % 10]``."""
LOG_COLOR = np.array([60, 60, 60], dtype=np.uint8)
"""Colour of a controlled agent's plan when no planner drives it (the expert's logged track)."""


def _segments(strips: list[np.ndarray], colors: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Line strips (each (n_i, 3)) with one colour each -> segments (N, 2, 3) float32 and
    per-endpoint colours (N, 2, 3) uint8 (strips of fewer than two points are skipped)."""
    if len(strips) != len(colors):
        raise ValueError(f"{len(strips)} strips but {len(colors)} colours")
    keep = [i for i, p in enumerate(strips) if len(p) >= 2]
    if not keep:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    pts = np.concatenate([np.asarray(strips[i], np.float32) for i in keep])
    lens = np.array([len(strips[i]) for i in keep])
    start = np.ones(len(pts), bool)
    start[np.cumsum(lens) - 1] = False  # a strip's last point starts no segment
    idx = np.flatnonzero(start)
    segs = np.stack([pts[idx], pts[idx + 1]], 1)
    rgb = np.repeat(np.stack([np.asarray(colors[i], np.uint8) for i in keep]), lens - 1, 0)
    return segs, np.ascontiguousarray(np.broadcast_to(rgb[:, None], (len(rgb), 2, 3)))


def _polyline_segments(pts: np.ndarray, z: float) -> np.ndarray:
    """(n, K, 2) polylines of K points -> (n (K - 1), 2, 3) float32 segments at height z."""
    n, k = pts.shape[:2]
    segs = np.empty((n, max(k - 1, 0), 2, 3), np.float32)
    segs[:, :, 0, :2] = pts[:, :-1]
    segs[:, :, 1, :2] = pts[:, 1:]
    segs[..., 2] = z
    return segs.reshape(-1, 2, 3)


def _endpoint_colors(rgb: np.ndarray, per: int) -> np.ndarray:
    """(n, 3) colours, each for ``per`` consecutive segments -> (n per, 2, 3) uint8."""
    rgb = np.repeat(np.asarray(rgb, np.uint8).reshape(-1, 3), per, 0)
    return np.ascontiguousarray(np.broadcast_to(rgb[:, None], (len(rgb), 2, 3)))


def strips_to_segments(strips: list[np.ndarray], color: Any) -> tuple[np.ndarray, np.ndarray]:
    """Map line strips of one colour -> (segments (N, 2, 3), colours (N, 2, 3))."""
    return _segments(list(strips), [np.asarray(color, np.uint8)] * len(strips))


def trajectory_segments(view: SampleView, step: int, member: int = 0, z: float = 0.05
                        ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Drawable trajectories at rollout frame ``step`` (clipped) of group member ``member``:

    ``plans``: each valid controlled agent's decoded plan at that frame, from its box centre,
    coloured by its planner (:data:`PLANNER_PALETTE`; :data:`LOG_COLOR` without one);
    ``motion``: each valid background agent's followed motion mode (grey);
    ``driven``: every valid agent's path over frames 0..step (its valid frames joined in
    order) in its role colour.
    Each is ``(segments (N, 2, 3) float32, colours (N, 2, 3) uint8)`` at height ``z``, agents
    in slot order (computed without a loop over agents).
    """
    d = int(np.clip(step, 0, view.num_frames - 1))
    ok = view.mask & view.valid[member, d]
    nc = view.num_controlled
    ctrl = np.flatnonzero(ok[:nc])
    bg = nc + np.flatnonzero(ok[nc:])
    start = view.positions[member, d]
    plans = np.concatenate([start[ctrl, None], view.plans[member, d, ctrl]], 1)
    motion = np.concatenate([start[bg, None], view.background[member, d, bg]], 1)
    p = view.planner[member, ctrl]
    pc = np.where((p >= 0)[:, None], PLANNER_PALETTE[np.maximum(p, 0) % len(PLANNER_PALETTE)],
                  LOG_COLOR)
    w = plans.shape[1] - 1
    wm = motion.shape[1] - 1
    # driven: consecutive valid frames 0..d of each agent in use, agent by agent
    seen = (view.valid[member, : d + 1] & view.mask).T  # (A, d + 1)
    agent, frame = np.nonzero(seen)
    pts = view.positions[member, frame, agent]
    join = np.flatnonzero(agent[:-1] == agent[1:])
    driven = np.empty((len(join), 2, 3), np.float32)
    driven[:, 0, :2], driven[:, 1, :2], driven[..., 2] = pts[join], pts[join + 1], z
    dc = ROLE_COLORS[view.roles[agent[join]]].astype(np.uint8)
    return {"plans": (_polyline_segments(plans, z), _endpoint_colors(pc, w)),
            "motion": (_polyline_segments(motion, z),
                       _endpoint_colors(np.full((len(bg), 3), 170, np.uint8), wm)),
            "driven": (driven, np.ascontiguousarray(np.broadcast_to(dc[:, None],
                                                                    (len(dc), 2, 3))))}


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        if math.isinf(v):
            return "none"
        return f"{v:.2f}"
    return str(v)


TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("collisions", "collisions (agents)"), ("ego_collision", "ego collision"),
    ("min_ttc", "min TTC (s)"), ("progress", "ego progress (m)"),
    ("reward/global", "reward: global"), ("reward/vehicle", "reward: vehicle"),
    ("reward/diversity", "reward: diversity"), ("reward/total", "reward: total"),
    ("planners_used", "planners used"),
)
"""The metrics of :func:`table_markdown`, one per table row: (row key, label)."""


def table_markdown(rows: list[dict[str, Any]], deltas: bool = False) -> str:
    """The rows of :func:`comparison_table` as a markdown table with one column per setup
    and one row per metric (:data:`TABLE_COLUMNS`): narrow enough for a side panel. With
    ``deltas`` the numbers of setups 2..n are followed by their difference to setup 1's
    (:func:`workbench.diagnostics.delta_text`, e.g. ``1.60 (+0.12)``)."""
    from workbench.diagnostics import delta_text

    def cell(r: dict[str, Any], k: str) -> str:
        d = delta_text(r.get(k), rows[0].get(k)) if deltas and r is not rows[0] else ""
        return _fmt(r.get(k, math.nan)) + (f" ({d})" if d else "")

    head = "| metric | " + " | ".join(str(r["setup"]) for r in rows) + " |"
    rule = "|---|" + "|".join("---:" for _ in rows) + "|"
    body = ["| " + label + " | " + " | ".join(cell(r, k) for r in rows) + " |"
            for k, label in TABLE_COLUMNS]
    return "\n".join([head, rule, *body])


# ------------------------------------------------------------------------------------------
# the part of the map on screen


def focus_box(scene: Scene, t: int, steps: int, margin: float = 50.0
              ) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)``: the ego's logged path over scene steps ``t .. t + steps`` (its
    valid poses) widened by ``margin`` metres on every side. The side-by-side copies and the
    camera frame this box (a long highway map would otherwise shrink the agents to dots)."""
    ag = scene.agents
    e = scene.ego_index
    s1 = int(np.clip(t + steps, 0, scene.num_steps - 1))
    s0 = int(np.clip(t, 0, s1))
    ok = ag.valid[e, s0: s1 + 1]
    pts = ag.states[e, s0: s1 + 1, :2][ok]
    if not len(pts):
        x0, y0, x1, y1 = scene.map.bounds()
        return float(x0), float(y0), float(x1), float(y1)
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def clip_strips(strips: list[np.ndarray], box: tuple[float, float, float, float]
                ) -> list[np.ndarray]:
    """The pieces of line strips ((n, 2) or (n, 3)) whose points lie inside ``box``
    (``(x0, y0, x1, y1)``): a strip leaving the box is cut there (pieces of one point are
    dropped; a segment crossing the box with both ends outside is dropped too)."""
    x0, y0, x1, y1 = box
    out = []
    for p in strips:
        p = np.asarray(p)
        inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
        if inside.all():
            out.append(p)
            continue
        edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(np.int8), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= 2:
                out.append(p[a:b])
    return out


def box_extent(box: tuple[float, float, float, float], margin: float = 15.0) -> float:
    """Spacing of the side-by-side copies for a :func:`focus_box`: its larger side plus
    ``margin``."""
    x0, y0, x1, y1 = box
    return float(max(x1 - x0, y1 - y0) + margin)


def pick_box(centers: np.ndarray, yaws: np.ndarray, sizes: np.ndarray, point: np.ndarray,
             max_distance: float = 2.0) -> int | None:
    """Index of the box (centres (n, 2), yaws (n,), sizes (n, 2) [length, width]) whose
    footprint holds ``point`` (2,) (the smallest such box), else of the nearest centre within
    ``max_distance`` m, else None."""
    if not len(centers):
        return None
    rel = np.asarray(point, np.float64)[None] - np.asarray(centers, np.float64)
    c, s = np.cos(yaws), np.sin(yaws)
    lon = rel[:, 0] * c + rel[:, 1] * s
    lat = -rel[:, 0] * s + rel[:, 1] * c
    inside = (np.abs(lon) <= sizes[:, 0] / 2) & (np.abs(lat) <= sizes[:, 1] / 2)
    if inside.any():
        idx = np.flatnonzero(inside)
        return int(idx[np.argmin(sizes[idx, 0] * sizes[idx, 1])])
    dist = np.hypot(rel[:, 0], rel[:, 1])
    j = int(np.argmin(dist))
    return j if dist[j] <= max_distance else None


# ------------------------------------------------------------------------------------------
# what one redraw shows

COLLISION_RGB = np.array([255, 0, 255], np.uint8)
"""Box colour of an agent in a collision at the shown frame."""
SELECTED_RGB = np.array([255, 200, 0], np.uint8)
"""Box colour of the selected agent."""


@dataclass
class CopyDrawables:
    """One setup's copy of the scene at one rollout frame, moved to its offset: the arrays its
    scene handles show. n boxes (the agents valid at the frame):

    ``ids`` agent ids; ``centers`` (n, 3) float32; ``yaws`` (n,) float32; ``sizes`` (n, 3)
    float32 [length, width, height]; ``rgb`` (n, 3) uint8 (role, :data:`COLLISION_RGB`,
    :data:`SELECTED_RGB`); ``labels`` controlled slot -> (text, position (3,) above its box);
    ``lines`` ``plans`` / ``motion`` / ``driven`` -> (segments (N, 2, 3) float32, colours
    (N, 2, 3) uint8) as :func:`trajectory_segments`; ``lights`` (positions (L, 3) float32,
    colours (L, 3) uint8) at the frame's scene step.
    """

    ids: list[str]
    centers: np.ndarray
    yaws: np.ndarray
    sizes: np.ndarray
    rgb: np.ndarray
    labels: dict[int, tuple[str, np.ndarray]]
    lines: dict[str, tuple[np.ndarray, np.ndarray]]
    lights: tuple[np.ndarray, np.ndarray]


def frame_drawables(views: Sequence[SampleView], offsets: np.ndarray, step: int, scene: Scene,
                    t: int, selected: str | None = None, label_height: float = 1.5
                    ) -> list[CopyDrawables]:
    """The drawables of every setup's copy (``views`` in setup order, ``offsets`` (n, 2) from
    :func:`setup_offsets`) at rollout frame ``step`` of the window starting at scene step
    ``t``; the agent ``selected`` is coloured :data:`SELECTED_RGB`."""
    out = []
    for v, o in zip(views, offsets, strict=True):
        off = np.array([o[0], o[1], 0.0], np.float32)
        boxes = agent_boxes(v, step)
        rgb = boxes["rgb"].astype(np.uint8)
        rgb[boxes["collision"]] = COLLISION_RGB
        if selected is not None:
            rgb[[i == selected for i in boxes["ids"]]] = SELECTED_RGB
        centers = boxes["centers"] + off
        top = np.array([0.0, 0.0, label_height], np.float32)
        labels = {int(slot): (boxes["labels"][j], centers[j] + top)
                  for j, slot in enumerate(boxes["slots"]) if slot < v.num_controlled}
        lines = {k: (s + off, c) for k, (s, c) in trajectory_segments(v, step).items()}
        d = int(np.clip(step, 0, v.num_frames - 1))
        lp, lc = light_colors(scene, int(t + d * round(v.dt / scene.meta.dt)))
        out.append(CopyDrawables(ids=boxes["ids"], centers=centers, yaws=boxes["yaws"],
                                 sizes=boxes["sizes"], rgb=rgb, labels=labels, lines=lines,
                                 lights=(lp + off, lc)))
    return out


def strip_drawables(strips: Mapping[str, list[np.ndarray]], box: tuple[float, float, float,
                    float], offsets: np.ndarray, colors: Mapping[str, Any]
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Line strips per kind (``strips[kind]``, (n, 3) each; a missing kind is empty) inside
    ``box`` repeated at every offset (n, 2): kind (the keys of ``colors``) -> (segments
    (N, 2, 3) float32, colours (N, 2, 3) uint8 in that kind's colour)."""
    out = {}
    for kind, rgb in colors.items():
        segs, cols = strips_to_segments(clip_strips(list(strips.get(kind, [])), box), rgb)
        if len(segs):
            shift = np.zeros((len(offsets), 1, 1, 3), np.float32)
            shift[:, 0, 0, :2] = offsets
            segs = (segs[None] + shift).reshape(-1, 2, 3)
            cols = np.ascontiguousarray(np.tile(cols, (len(offsets), 1, 1)))
        out[kind] = (segs, cols)
    return out


def map_drawables(scene: Scene, box: tuple[float, float, float, float], offsets: np.ndarray,
                  colors: Mapping[str, Any]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The map inside ``box`` (:func:`focus_box`) repeated at every offset (n, 2): kind (the
    keys of ``colors``, from :data:`MAP_ARRAY_KINDS`) -> (segments (N, 2, 3) float32, colours
    (N, 2, 3) uint8 in that kind's colour)."""
    return strip_drawables(map_arrays(scene), box, offsets, colors)
