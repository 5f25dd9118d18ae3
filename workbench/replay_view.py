"""A recording replayed as the live view draws it: recorded traces as :class:`SampleView` s.

:func:`trace_view` turns one :class:`~workbench.recordings.TraceData` (read by
:func:`~workbench.recordings.read_recording`) into the
:class:`~workbench.sample_view.SampleView` the live view draws, so a replay goes through the
same drawing path: :func:`~workbench.views.frame_drawables` (boxes, ids and planner labels,
plans, background motion, driven paths, collisions), :func:`~workbench.views.comparison_table`
and :func:`~workbench.views.comparison_series`. :func:`read_lines` reads the logged plans and
followed motion modes back (for :mod:`workbench.recordings`); :func:`replay_box`,
:func:`map_segments` and :func:`trace_choices` are the rest of what a replay shows.

What a recording does not hold is left empty, and the view says so (:data:`NOT_RECORDED`):
the map's traffic lights (:data:`NO_LIGHTS` stands in for the scene), the TTC above the
logger's clip (``RolloutLogger(ttc_clip=3.0)``: a TTC of 3 s reads "3 s or none"), the
rollout's origin and heading (the ego's first recorded pose instead), the values of invalid
agents (NaN) and the reward configuration (the progress uses the caller's ``rc_norm``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench import views
from workbench.rerun.schema import REWARD_TERMS
from workbench.sample_view import SampleView

if TYPE_CHECKING:
    from workbench.recordings import MapData, RecordingData, TraceData

NOT_RECORDED = ("traffic lights", "TTC above the logger's clip (3 s)", "origin and heading",
                "invalid agents' states", "the reward configuration")
"""What a replayed :class:`SampleView` lacks (see the module docstring)."""
NO_LIGHTS: Any = SimpleNamespace(meta=SimpleNamespace(dt=1.0),
                                 map=SimpleNamespace(traffic_lights=()), num_steps=1)
"""The stand-in for the :class:`~maple.scene.types.Scene` that
:func:`~workbench.views.frame_drawables` reads the traffic lights of: none (a recording holds
no lights)."""
FOCUS_MARGIN = 50.0
"""Metres around the replayed ego paths (as :func:`workbench.views.focus_box`)."""


def _first(v: Any) -> Any:
    return v[0] if isinstance(v, list) and v else v


def read_lines(tables: Mapping[str, dict[str, list]], world: str, key: str, group_size: int,
               frames: int, agents: int, num_controlled: int
               ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The plans (G, R, Nc, W, 2) and the followed motion modes (G, R, A, W, 2) of trace
    ``key``, read from its ``<world>/group_<q>/plans`` and ``.../background`` line strips
    (each the agent's box centre, then its W waypoints; world frame). NaN where nothing was
    logged (invalid agents, controlled slots of the background); None for a kind the
    recording has no entity of. ``tables`` as :func:`workbench.rerun.rrd.chunk_tables`."""
    out: list[np.ndarray | None] = []
    for name, n in (("plans", num_controlled), ("background", agents)):
        got: list[tuple[int, int, list, list]] = []
        found = False
        for q in range(group_size):
            tab = tables.get(f"{world}/group_{q}/{name}")
            if tab is None:
                continue
            found = True
            trace = tab.get("trace", [None] * len(tab["__static"]))
            for i, static in enumerate(tab["__static"]):
                if not static and _first(trace[i]) == key:
                    got.append((q, int(tab["rollout_step"][i]), tab["slot"][i] or [],
                                tab["LineStrips3D:strips"][i] or []))
        if not found:
            out.append(None)
            continue
        w = max((len(s) - 1 for *_, strips in got for s in strips), default=0)
        arr = np.full((group_size, frames, n, w, 2), np.nan)
        for q, d, slots, strips in got:
            for slot, strip in zip(slots, strips, strict=True):
                pts = np.asarray(strip, dtype=np.float64).reshape(-1, 3)[1:, :2]
                if 0 <= int(slot) < n and 0 <= d < frames:
                    arr[q, d, int(slot), :len(pts)] = pts
        out.append(arr)
    return out[0], out[1]


def trace_view(td: TraceData) -> SampleView:
    """The :class:`SampleView` of a recorded trace (every group member): what the live view
    made of the trace before it was logged, on the fields the recording holds. ``valid`` is
    where a box was logged (valid and in use); ``ttc`` the logged TTC (clipped as logged, inf
    where invalid); ``collision`` the logged collision events; ``step_valid`` where a step
    reward was logged; ``plans`` / ``background`` the logged lines (W = 0 without them); see
    :data:`NOT_RECORDED`."""
    G, R, nc = td.group_size, td.num_frames, td.num_controlled
    A = len(td.agent_ids)
    valid = np.isfinite(td.positions[..., 0]) & np.isfinite(td.yaw)
    ttc = np.where(valid, np.nan_to_num(td.ttc, nan=np.inf), np.inf)
    collision = np.zeros((G, R, A), bool)
    for c in td.collisions:
        if 0 <= c.group < G and 0 <= c.rollout_step < R and 0 <= c.slot < A:
            collision[c.group, c.rollout_step, c.slot] = True
    rewards = {t: np.asarray(td.rewards[t]) for t in REWARD_TERMS if t in td.rewards}
    vehicle = td.rewards.get("vehicle_agent") if td.rewards else None
    step_rewards = {k: np.asarray(v) for k, v in td.step_rewards.items()}
    step_valid = (np.isfinite(np.stack(list(step_rewards.values()))).any(0) if step_rewards
                  else None)
    plans = (td.plans if getattr(td, "plans", None) is not None
             else np.full((G, R, nc, 0, 2), np.nan))
    background = (td.background if getattr(td, "background", None) is not None
                  else np.full((G, R, A, 0, 2), np.nan))
    size = td.size if td.size is not None else np.full((A, 2), np.nan)
    ego = td.positions[0, 0, 0] if A else np.full(2, np.nan)
    return SampleView(
        scene_id=td.scene, sample=td.sample, agent_ids=list(td.agent_ids),
        planner_names=list(td.planner_names), dt=td.dt,
        origin=np.nan_to_num(np.asarray(ego, np.float64)),
        heading=float(np.nan_to_num(td.yaw[0, 0, 0])) if A else 0.0,
        positions=td.positions, yaw=td.yaw, valid=valid, mask=np.asarray(td.mask, bool),
        roles=np.asarray(td.roles, np.int64), size=size, plans=plans, background=background,
        planner=np.asarray(td.planner, np.int64), ttc=ttc, collision=collision,
        rewards=rewards, vehicle=vehicle, step_rewards=step_rewards, step_valid=step_valid)


def replay_box(vs: Sequence[SampleView], margin: float = FOCUS_MARGIN
               ) -> tuple[float, float, float, float]:
    """``(x0, y0, x1, y1)``: the recorded ego paths (group member 0) of ``vs`` widened by
    ``margin`` m (the live view frames the ego's logged path the same way); every valid
    agent where no ego is valid; a 100 m square at the origin without any."""
    ego = [v.positions[0, v.valid[0, :, 0], 0] for v in vs if len(v.agent_ids)]
    pts = np.concatenate(ego) if ego else np.zeros((0, 2))
    if not len(pts):
        pts = np.concatenate([v.positions[0][v.valid[0] & v.mask] for v in vs] or
                             [np.zeros((0, 2))])
    if not len(pts):
        pts = np.zeros((1, 2))
    lo, hi = pts.min(0) - margin, pts.max(0) + margin
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def map_segments(m: MapData | None, box: tuple[float, float, float, float],
                 offsets: np.ndarray, colors: Mapping[str, Any]
                 ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A recorded map (None: the recording has none) inside ``box`` repeated at every offset
    (n, 2), as :func:`workbench.views.map_drawables` draws a scene's: kind -> (segments
    (N, 2, 3) float32, colours (N, 2, 3) uint8)."""
    strips = {} if m is None else {kind: [np.c_[p, np.zeros(len(p))] for p in lines]
                                   for kind, lines in m.polylines.items()}
    return views.strip_drawables(strips, box, offsets, colors)


def trace_choices(data: RecordingData, max_side_by_side: int = 4) -> dict[str, list[int]]:
    """The trace picker's options -> indices into ``data.traces``: first "all traces" of a
    scene at one train step (2..``max_side_by_side`` of them, e.g. the setups of an exported
    comparison: replayed side by side), then every trace alone."""
    groups: dict[tuple[str, int], list[int]] = {}
    for i, t in enumerate(data.traces):
        groups.setdefault((t.scene, t.train_step), []).append(i)
    out = {f"all {len(idx)} traces of {scene} @ step {step}": idx
           for (scene, step), idx in groups.items() if 2 <= len(idx) <= max_side_by_side}
    for i, t in enumerate(data.traces):
        out[f"{i}: {t.prefix or 'trace'} @ step {t.train_step} ({t.scene})"] = [i]
    return out


def setup_names(traces: Sequence[TraceData]) -> list[str]:
    """One distinct name per replayed trace: its prefix (an exported comparison's setup
    name), else its key."""
    names: list[str] = []
    for t in traces:
        name = t.prefix or t.key
        while name in names:
            name += "'"
        names.append(name)
    return names


__all__ = ["FOCUS_MARGIN", "NOT_RECORDED", "NO_LIGHTS", "map_segments", "read_lines",
           "replay_box", "setup_names", "trace_choices", "trace_view"]
