"""Rerun recordings of latent rollouts: :class:`RolloutLogger` and :class:`RerunObserver`.

The logger owns its :class:`rerun.RecordingStream` (no global recording), writes it to one
``.rrd`` file and flushes after every logged trace, so the file stays readable when the process
is killed. Per-rollout-step data goes out with ``send_columns`` (one call per entity and trace).

Frame: everything is in the **world frame** of each scene (``world = origin + R(yaw) p`` from
the trace's ego frame; headings ``yaw + yaw_ego``). Every scene sits under its own entity
``world/<scene>`` whose static translation places the scenes seen so far side by side (one every
``scene_spacing`` metres along x), so samples of different scenes do not overlap in the view;
the logged coordinates themselves stay the scene's world coordinates.

Timelines: ``train_step`` and ``rollout_step`` (frame d = 0..T of a rollout) on all trace data,
plus ``sim_time`` (seconds, ``sim_time + d * dt``) when ``log_trace(..., sim_time=...)`` is given
(evaluation runs). Per-rollout rewards are points at (train_step, rollout_step = T).

Entity paths (``<S>`` the escaped scene id, ``<p>/`` the optional ``prefix`` (e.g. the stage),
``<k>`` the trace key ``<p>/step_<train_step:06d>``, ``<q>`` the GRPO group member 0..G-1):

- ``world``: view coordinates (right-handed, z up), static.
- ``world/<S>``: static translation (scene layout); ``world/<S>/map/{centerlines, boundaries,
  road_edges, crosswalks, stop_lines}``: line strips, static, logged once per scene.
- ``world/<S>/<p>group_<q>/agents``: Boxes3D per rollout step, coloured by role (ego red,
  reactive blue, background grey), labelled ``<agent id>`` (controlled agents: ``<agent id>
  [<planner>]``); extra components ``slot`` (agent slot per box) and ``trace`` (the trace key).
- ``world/<S>/<p>group_<q>/plans``: each controlled agent's decoded trajectory (from its
  current position), labelled with its planner's name; ``.../background``: the motion mode each
  background agent follows. Both carry ``slot`` and ``trace`` like the boxes.
- ``tables/<p>planners``: markdown table (TextDocument) of the planner assignment of every
  controlled agent of every group member, plus the same as AnyValues ``group``, ``slot``,
  ``agent_id``, ``planner``, ``planner_name`` (logged at rollout_step 0).
- ``plots/ttc/<k>/group_<q>``: TTC of every agent slot (one series per slot, named by agent id;
  clipped to ``ttc_clip`` seconds, which also stands for "none within the horizon"; NaN for
  invalid slots); ``plots/ttc_min/<k>/group_<q>``: minimum over the valid agents.
- ``plots/reward/<term>/<p>group_<q>`` for term in :data:`REWARD_TERMS` (``global``,
  ``vehicle`` (= w_ego r^e + sum_j r^{a_j}), ``diversity``, ``total``, ``advantage`` = total -
  group mean): one point per logged trace (with a ``trace`` component), a learning curve on
  ``train_step``;
  ``plots/reward/vehicle_agent/<p>group_<q>``: each controlled slot's vehicle reward.
- ``plots/reward_step/<k>/<term>/group_<q>`` for term in :data:`STEP_TERMS`: per controlled
  agent and step d = 1..T (NaN where the agent is invalid).
- ``events/collisions``: TextLog (WARN) per colliding agent and frame, with ``group``, ``slot``
  and ``trace`` components.
- ``traces/<k>``: AnyValues describing the trace (scene, group size, agent ids, roles, ...),
  what :mod:`workbench.recordings` reads first.
- ``losses/<name>``, ``metrics/<name>``: Scalars on ``train_step``.

Closed-loop simulator runs go through :class:`SimLogger` (same stream handling, maps, layout
and colours) on the ``sim_time`` and ``route`` timelines; its docstring lists its entities.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import torch

from maple.train.hooks import BaseObserver, RunInfo, TraceInfo

logger = logging.getLogger(__name__)

APPLICATION_ID = "maple"
REWARD_TERMS: tuple[str, ...] = ("global", "vehicle", "diversity", "total", "advantage")
"""Per-rollout reward series under ``plots/reward/<term>``."""
STEP_TERMS: tuple[str, ...] = ("rc", "ttc_penalty", "prog_loss", "vehicle_step")
"""Per-step, per-controlled-agent reward terms under ``plots/reward_step/<k>/<term>``."""
MAP_KINDS: tuple[str, ...] = ("centerlines", "boundaries", "road_edges", "crosswalks",
                              "stop_lines")
ROLES: tuple[str, ...] = ("ego", "reactive", "background")
ROLE_COLORS = np.array([[230, 60, 60], [40, 120, 230], [150, 150, 150]], dtype=np.uint8)
MAP_COLORS = {"centerlines": (120, 120, 120), "boundaries": (200, 200, 200),
              "road_edges": (240, 240, 240), "crosswalks": (230, 200, 60),
              "stop_lines": (230, 80, 80)}
BOX_HEIGHT = 1.5


def part(name: object) -> str:
    """One entity-path component for an arbitrary name (scene id, agent id)."""
    return rr.escape_entity_path_part(str(name))


def trace_key(train_step: int, prefix: str | None = None) -> str:
    """The key ``[<prefix>/]step_<train_step:06d>`` of a logged trace."""
    step = f"step_{int(train_step):06d}"
    return f"{prefix}/{step}" if prefix else step


def world_root(scene_id: str, prefix: str | None = None) -> str:
    """``world/<S>[/<prefix>]``: the parent of the ``group_<q>`` entities of a trace."""
    return f"world/{part(scene_id)}" + (f"/{prefix}" if prefix else "")


def reward_path(term: str, group: int, prefix: str | None = None) -> str:
    return f"plots/reward/{term}/" + (f"{prefix}/" if prefix else "") + f"group_{group}"


def planner_table_path(prefix: str | None = None) -> str:
    return "tables/" + (f"{prefix}/" if prefix else "") + "planners"


def default_blueprint() -> rrb.Blueprint:
    """Top-down 3D view of ``world``; TTC and reward time series; planner table; event log."""
    top_down = rrb.Spatial3DView(
        name="Top-down", origin="world",
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=[0.0, -1.0, 250.0],
                                       look_target=[0.0, 0.0, 0.0], eye_up=[0.0, 0.0, 1.0]))
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="TTC (s)", origin="plots/ttc"),
        rrb.TimeSeriesView(name="Minimum TTC (s)", origin="plots/ttc_min"),
        rrb.Tabs(rrb.TimeSeriesView(name="Rewards per rollout", origin="plots/reward"),
                 rrb.TimeSeriesView(name="Rewards per step", origin="plots/reward_step"),
                 rrb.TimeSeriesView(name="Losses", origin="losses")),
    )
    side = rrb.Vertical(
        rrb.Tabs(rrb.TextDocumentView(name="Planners", origin="tables"),
                 rrb.DataframeView(name="Planner table", origin="tables")),
        rrb.TextLogView(name="Events", origin="events"),
    )
    return rrb.Blueprint(rrb.Horizontal(top_down, plots, side, column_shares=[3, 2, 2]),
                         collapse_panels=False)


# ------------------------------------------------------------------------------------------
# a trace sample as world-frame arrays


@dataclass
class SampleView:
    """One sample of a :class:`~maple.rollout.RolloutTrace` with all its G group members, as
    numpy arrays in the world frame. Axis order: G group members, R frames, A agent slots,
    Nc controlled slots, W waypoints, T = R - 1 steps.

    ``positions`` (G, R, A, 2) float64 and ``yaw`` (G, R, A) world; ``valid`` (G, R, A);
    ``mask`` (A,) slot in use; ``roles`` (A,) 0 ego / 1 reactive / 2 background; ``size``
    (A, 2) [length, width]; ``plans`` (G, R, Nc, W, 2) world; ``background`` (G, R, A, W, 2)
    the followed motion mode (world; meaningful for background slots); ``planner`` (G, Nc) pool
    ids (-1 padding); ``ttc`` (G, R, A) seconds (inf: none); ``collision`` (G, R, A);
    ``rewards`` per rollout term (G,) (:data:`REWARD_TERMS`, empty without rewards);
    ``vehicle`` (G, Nc); ``step_rewards`` term -> (G, Nc, T); ``step_valid`` (G, Nc, T).
    """

    scene_id: str
    sample: int
    agent_ids: list[str]
    planner_names: list[str]
    dt: float
    origin: np.ndarray
    heading: float
    positions: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    mask: np.ndarray
    roles: np.ndarray
    size: np.ndarray
    plans: np.ndarray
    background: np.ndarray
    planner: np.ndarray
    ttc: np.ndarray
    collision: np.ndarray
    rewards: dict[str, np.ndarray]
    vehicle: np.ndarray | None
    step_rewards: dict[str, np.ndarray]
    step_valid: np.ndarray | None

    @property
    def group_size(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def num_controlled(self) -> int:
        return int(self.planner.shape[1])


def _np(t: Any, rows: slice) -> np.ndarray:
    if torch.is_tensor(t):
        return t[rows].detach().to("cpu", torch.float64 if t.is_floating_point() else None
                                   ).numpy()
    return np.asarray(t)[rows]


def to_world(p: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Ego-frame points (..., 2) to the world: ``origin + R(heading) p``."""
    c, s = math.cos(heading), math.sin(heading)
    return np.stack([origin[0] + c * p[..., 0] - s * p[..., 1],
                     origin[1] + s * p[..., 0] + c * p[..., 1]], -1)


def sample_view(trace: Any, sample: int = 0) -> SampleView:
    """The arrays of sample ``sample`` of ``trace`` (all its group members) in the world frame."""
    B, G = trace.batch_size, trace.group_size
    if not 0 <= sample < B:
        raise ValueError(f"sample {sample} outside 0..{B - 1}")
    rows = slice(sample * G, sample * G + G)
    origin = _np(trace.origin, rows)[0]
    heading = float(_np(trace.yaw, rows)[0])
    states = _np(trace.states, rows)  # (G, A, R, 5)
    G_, A, R = states.shape[:3]
    nc = trace.num_controlled
    positions = to_world(states[..., :2], origin, heading).transpose(0, 2, 1, 3)
    yaw = (states[..., 2] + heading).transpose(0, 2, 1)
    plans = to_world(_np(trace.plans, rows), origin, heading).transpose(0, 2, 1, 3, 4)
    motion = _np(trace.motion, rows)  # (G, A, R, Km, W, 2)
    mode = _np(trace.motion_mode, rows).astype(np.int64)  # (G, A, R)
    followed = np.take_along_axis(motion, mode[..., None, None, None], axis=3)[:, :, :, 0]
    background = to_world(followed, origin, heading).transpose(0, 2, 1, 3, 4)
    roles = np.full(A, 2, dtype=np.int64)
    roles[0] = 0
    roles[1:nc] = 1
    rewards: dict[str, np.ndarray] = {}
    vehicle = step_valid = None
    step_rewards: dict[str, np.ndarray] = {}
    rt = trace.rewards
    if rt is not None:
        total = _np(rt.total, rows)
        rewards = {"global": _np(rt.global_, rows), "vehicle": _np(rt.vehicle_total, rows),
                   "diversity": _np(rt.diversity, rows), "total": total,
                   "advantage": total - total.mean()}
        vehicle = _np(rt.vehicle, rows)
        step_valid = _np(rt.step_valid, rows).astype(bool)
        step_rewards = {k: _np(getattr(rt, k), rows) for k in STEP_TERMS}
    return SampleView(
        scene_id=str(trace.scene_id[sample]), sample=sample,
        agent_ids=[str(a) for a in trace.agent_ids[sample]],
        planner_names=list(trace.planner_names), dt=float(_np(trace.dt, rows)[0]),
        origin=origin, heading=heading, positions=positions, yaw=yaw,
        valid=_np(trace.valid, rows).astype(bool).transpose(0, 2, 1),
        mask=_np(trace.agent_mask, rows).astype(bool)[0], roles=roles,
        size=_np(trace.size, rows)[0], plans=plans, background=background,
        planner=_np(trace.planner, rows).astype(np.int64),
        ttc=_np(trace.ttc, rows).transpose(0, 2, 1),
        collision=_np(trace.collision, rows).astype(bool).transpose(0, 2, 1),
        rewards=rewards, vehicle=vehicle, step_rewards=step_rewards, step_valid=step_valid)


# ------------------------------------------------------------------------------------------
# the logger


def _quat_z(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (xyzw) of rotations by ``yaw`` about z."""
    h = 0.5 * yaw
    return np.stack([np.zeros_like(h), np.zeros_like(h), np.sin(h), np.cos(h)], -1)


def _xyz(p: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.concatenate([p, np.full(p.shape[:-1] + (1,), z)], -1)


class RolloutLogger:
    """Writes rollout traces, maps and losses to ``path`` through its own recording stream.

    ``recording_id``: shared by every process writing the same run (None: a fresh one).
    ``blueprint``: store :func:`default_blueprint` in the file. ``ttc_clip``: TTC values are
    clipped here (s) so that "none within the horizon" (inf) plots. ``scene_spacing``: metres
    between the scenes laid out along x. See the module docstring for the entity paths.
    """

    def __init__(self, path: str | Path, *, recording_id: str | None = None,
                 application_id: str = APPLICATION_ID, blueprint: bool = True,
                 ttc_clip: float = 3.0, scene_spacing: float = 400.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream: rr.RecordingStream | None = rr.RecordingStream(
            application_id, recording_id=recording_id)
        self._recording_id = str(self.stream.get_recording_id())
        if blueprint:
            _save_with_blueprint(self.stream, self.path, default_blueprint())
        else:
            self.stream.save(self.path)
        self.ttc_clip = float(ttc_clip)
        self.scene_spacing = float(scene_spacing)
        self._scenes: dict[str, np.ndarray] = {}
        self._mapped: set[str] = set()
        self._keys: set[str] = set()
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.flush()

    @property
    def recording_id(self) -> str:
        return self._recording_id

    # -- bookkeeping --------------------------------------------------------------------

    def _scene(self, scene_id: str, center: np.ndarray) -> str:
        """``world/<S>``, placed on the layout the first time the scene is seen."""
        path = f"world/{part(scene_id)}"
        if scene_id not in self._scenes:
            slot = np.array([len(self._scenes) * self.scene_spacing, 0.0])
            offset = slot - np.asarray(center, dtype=np.float64)
            self._scenes[scene_id] = offset
            self.stream.log(path, rr.Transform3D(translation=[*offset, 0.0]), static=True)
        return path

    def _send(self, path: str, steps: np.ndarray, train_step: int, columns: list,
              sim_time: np.ndarray | None = None) -> None:
        steps = np.asarray(steps, dtype=np.int64)
        idx = [rr.TimeColumn("train_step", sequence=np.full(len(steps), int(train_step))),
               rr.TimeColumn("rollout_step", sequence=steps)]
        if sim_time is not None:
            idx.append(rr.TimeColumn("sim_time", duration=np.asarray(sim_time, np.float64)))
        self.stream.send_columns(path, indexes=idx, columns=columns)

    # -- map -------------------------------------------------------------------------------

    def log_map(self, scene_or_batch: Any, sample: int = 0) -> str:
        """The map once, as static data: a :class:`~maple.scene.types.Scene` (world
        coordinates: lanes, boundaries, road edges, crosswalks, stop lines) or sample
        ``sample`` of a :class:`~maple.data.dataset.Batch` (its map polylines, taken to the
        world). Logging a scene's map again does nothing. Returns ``world/<S>/map``."""
        lines = (_scene_lines(scene_or_batch) if hasattr(scene_or_batch, "map")
                 else _batch_lines(scene_or_batch, sample))
        scene_id, center, polylines = lines
        root = self._scene(scene_id, center) + "/map"
        if scene_id in self._mapped:
            return root
        self._mapped.add(scene_id)
        for kind in MAP_KINDS:
            strips = [_xyz(p) for p in polylines.get(kind, []) if len(p) >= 2]
            if strips:
                self.stream.log(f"{root}/{kind}", rr.LineStrips3D(
                    strips, colors=MAP_COLORS[kind], radii=0.08 if kind != "road_edges" else 0.12),
                    static=True)
        self.flush()
        return root

    # -- traces ----------------------------------------------------------------------------

    def log_trace(self, trace: Any, *, train_step: int, sample: int = 0,
                  prefix: str | None = None, sim_time: float | None = None) -> str:
        """Every frame of sample ``sample`` of ``trace`` (all its GRPO group members) at
        ``train_step``; ``sim_time``: start time (s) of a ``sim_time`` timeline (evaluation).
        ``prefix`` (e.g. a stage or planner-setup name) keeps traces of one step apart.
        Flushes the file. Returns the trace key (``traces/<key>``)."""
        if prefix is not None and (not re.fullmatch(r"[A-Za-z0-9_\-]+", prefix)
                                   or prefix in ("map",) or prefix.startswith("group_")):
            raise ValueError(f"prefix {prefix!r}: letters, digits, '_' and '-' only; not 'map'")
        v = sample_view(trace, sample)
        key = trace_key(train_step, prefix)
        n = 1
        while key in self._keys:
            n += 1
            key = f"{trace_key(train_step, prefix)}_{n}"
        self._keys.add(key)
        self._scene(v.scene_id, v.origin)
        R = v.num_frames
        sim = None if sim_time is None else float(sim_time) + v.dt * np.arange(R)
        ctx = _Ctx(key, int(train_step), prefix, sim)
        self.log_meta(v, ctx)
        self.log_agents(v, ctx)
        self.log_plans(v, ctx)
        self.log_planners(v, ctx)
        self.log_ttc(v, ctx)
        self.log_rewards(v, ctx)
        self.log_collisions(v, ctx)
        self.flush()
        return key

    def log_meta(self, v: SampleView, ctx: _Ctx) -> None:
        """``traces/<k>``: what the trace is (read back first by :mod:`workbench.recordings`)."""
        cols = rr.AnyValues.columns(
            key=[ctx.key], scene=[v.scene_id], prefix=[ctx.prefix or ""], sample=[v.sample],
            group_size=[v.group_size], frames=[v.num_frames], dt=[v.dt],
            num_controlled=[v.num_controlled], world=[world_root(v.scene_id, ctx.prefix)],
            has_rewards=[bool(v.rewards)])
        extra = [*rr.AnyValues.columns(agent_ids=v.agent_ids).partition([len(v.agent_ids)]),
                 *rr.AnyValues.columns(roles=v.roles, mask=v.mask).partition([len(v.roles)]),
                 *rr.AnyValues.columns(planner_names=v.planner_names).partition(
                     [len(v.planner_names)]),
                 *rr.AnyValues.columns(planner=v.planner.reshape(-1)).partition(
                     [v.planner.size])]
        self._send(f"traces/{ctx.key}", np.zeros(1), ctx.step, [*cols, *extra],
                   None if ctx.sim is None else ctx.sim[:1])

    def log_agents(self, v: SampleView, ctx: _Ctx) -> None:
        """Boxes of the valid agents per frame, coloured by role, labelled by agent id."""
        R = v.num_frames
        nc = v.num_controlled
        labels = list(v.agent_ids)
        for q in range(v.group_size):
            names = [v.planner_names[p] if 0 <= p < len(v.planner_names) else "?"
                     for p in v.planner[q]]
            lab = np.array([f"{a} [{names[i]}]" if i < nc else a for i, a in enumerate(labels)],
                           dtype=object)
            ok = v.valid[q] & v.mask[None]  # (R, A)
            d, a = np.nonzero(ok)
            centers = _xyz(v.positions[q][d, a], BOX_HEIGHT / 2)
            half = np.concatenate([v.size[a] / 2, np.full((len(a), 1), BOX_HEIGHT / 2)], -1)
            lengths = ok.sum(1).tolist()
            cols = [
                *rr.Boxes3D.columns(centers=centers, half_sizes=half,
                                    quaternions=_quat_z(v.yaw[q][d, a]),
                                    colors=ROLE_COLORS[v.roles[a]],
                                    labels=lab[a].tolist(),
                                    class_ids=v.roles[a]).partition(lengths),
                *rr.AnyValues.columns(slot=a).partition(lengths),
                *rr.AnyValues.columns(trace=[ctx.key] * R),
            ]
            self._send(f"{world_root(v.scene_id, ctx.prefix)}/group_{q}/agents", np.arange(R),
                       ctx.step, cols, ctx.sim)

    def log_plans(self, v: SampleView, ctx: _Ctx) -> None:
        """Per frame: each valid controlled agent's decoded plan (label: its planner's name)
        and the motion mode each valid background agent follows."""
        R = v.num_frames
        nc = v.num_controlled
        root = world_root(v.scene_id, ctx.prefix)
        for q in range(v.group_size):
            ok = v.valid[q] & v.mask[None]  # (R, A)
            for name, sl, traj in (("plans", slice(0, nc), v.plans[q]),
                                   ("background", slice(nc, None), v.background[q][:, nc:])):
                okk = ok[:, sl]
                d, a = np.nonzero(okk)
                slot = a + (sl.start or 0)
                start = v.positions[q][d, slot][:, None]
                strips = _xyz(np.concatenate([start, traj[d, a]], 1), 0.2)
                lengths = okk.sum(1).tolist()
                if name == "plans":
                    lab = [v.planner_names[p] if 0 <= p < len(v.planner_names) else "?"
                           for p in v.planner[q][a]]
                    style = rr.LineStrips3D.columns(strips=strips, labels=lab,
                                                    colors=ROLE_COLORS[v.roles[slot]],
                                                    radii=np.full(len(a), 0.15))
                else:
                    style = rr.LineStrips3D.columns(strips=strips,
                                                    colors=ROLE_COLORS[np.full(len(a), 2)],
                                                    radii=np.full(len(a), 0.08))
                cols = [*style.partition(lengths),
                        *rr.AnyValues.columns(slot=slot).partition(lengths),
                        *rr.AnyValues.columns(trace=[ctx.key] * R)]
                self._send(f"{root}/group_{q}/{name}", np.arange(R), ctx.step, cols, ctx.sim)

    def log_planners(self, v: SampleView, ctx: _Ctx) -> None:
        """``tables/<p>planners``: the planner of every controlled agent (markdown + values)."""
        rows, group, slot, agent, pid, pname = [], [], [], [], [], []
        for q in range(v.group_size):
            for i in range(v.num_controlled):
                p = int(v.planner[q, i])
                if p < 0 or not v.mask[i]:
                    continue
                name = v.planner_names[p] if p < len(v.planner_names) else "?"
                role = ROLES[v.roles[i]]
                rows.append(f"| {q} | {i} | {v.agent_ids[i]} | {role} | {p} | {name} |")
                group.append(q)
                slot.append(i)
                agent.append(v.agent_ids[i])
                pid.append(p)
                pname.append(name)
        md = (f"**{ctx.key}**, scene `{v.scene_id}`\n\n| group | slot | agent | role | id | "
              "planner |\n|---|---|---|---|---|---|\n" + "\n".join(rows))
        n = [len(group)]
        cols = [*rr.TextDocument.columns(text=[md], media_type=[rr.MediaType.MARKDOWN]),
                *rr.AnyValues.columns(group=group, slot=slot, agent_id=agent, planner=pid,
                                      planner_name=pname).partition(n),
                *rr.AnyValues.columns(trace=[ctx.key])]
        self._send(planner_table_path(ctx.prefix), np.zeros(1), ctx.step, cols,
                   None if ctx.sim is None else ctx.sim[:1])

    def log_ttc(self, v: SampleView, ctx: _Ctx) -> None:
        """TTC per agent slot and its minimum over valid agents, series over rollout steps."""
        R = v.num_frames
        for q in range(v.group_size):
            ok = v.valid[q] & v.mask[None]
            ttc = np.where(ok, np.minimum(v.ttc[q], self.ttc_clip), np.nan)  # (R, A)
            path = f"plots/ttc/{ctx.key}/group_{q}"
            self.stream.log(path, rr.SeriesLines(names=v.agent_ids), static=True)
            self._send(path, np.arange(R), ctx.step, rr.Scalars.columns(scalars=ttc), ctx.sim)
            low = np.where(ok.any(1), np.nanmin(np.where(ok, ttc, np.inf), 1), np.nan)
            self._send(f"plots/ttc_min/{ctx.key}/group_{q}", np.arange(R), ctx.step,
                       rr.Scalars.columns(scalars=low), ctx.sim)

    def log_rewards(self, v: SampleView, ctx: _Ctx) -> None:
        """Reward terms of every group member: per rollout (a point at rollout_step T) and per
        controlled agent and step (series over d = 1..T). Nothing without rewards."""
        if not v.rewards:
            return
        R = v.num_frames
        last = np.array([R - 1])
        sim_last = None if ctx.sim is None else ctx.sim[-1:]
        ctrl = [v.agent_ids[i] for i in range(v.num_controlled)]
        for q in range(v.group_size):
            tag = rr.AnyValues.columns(trace=[ctx.key])
            for term in REWARD_TERMS:
                self._send(reward_path(term, q, ctx.prefix), last, ctx.step,
                           [*rr.Scalars.columns(scalars=v.rewards[term][q:q + 1]), *tag],
                           sim_last)
            self._send(reward_path("vehicle_agent", q, ctx.prefix), last, ctx.step,
                       [*rr.Scalars.columns(scalars=v.vehicle[q][None]), *tag], sim_last)
            for term in STEP_TERMS:
                vals = np.where(v.step_valid[q], v.step_rewards[term][q], np.nan).T  # (T, Nc)
                path = f"plots/reward_step/{ctx.key}/{term}/group_{q}"
                self.stream.log(path, rr.SeriesLines(names=ctrl), static=True)
                self._send(path, np.arange(1, R), ctx.step, rr.Scalars.columns(scalars=vals),
                           None if ctx.sim is None else ctx.sim[1:])

    def log_collisions(self, v: SampleView, ctx: _Ctx) -> None:
        """``events/collisions``: one WARN TextLog per colliding valid agent and frame."""
        hit = v.collision & v.valid & v.mask[None, None]  # (G, R, A)
        q, d, a = np.nonzero(hit)
        if len(q) == 0:
            return
        text = [f"collision: {v.agent_ids[j]} ({ROLES[v.roles[j]]}) group {g} frame {f} "
                f"[{ctx.key}, scene {v.scene_id}]" for g, f, j in zip(q, d, a, strict=True)]
        cols = [*rr.TextLog.columns(text=text, level=["WARN"] * len(text)),
                *rr.AnyValues.columns(group=q, slot=a, trace=[ctx.key] * len(q))]
        self._send("events/collisions", d, ctx.step, cols,
                   None if ctx.sim is None else ctx.sim[d])

    # -- scalars ---------------------------------------------------------------------------

    def log_losses(self, train_step: int, losses: Mapping[str, float]) -> None:
        """``losses/<name>`` scalars at ``train_step`` (a ``loss/`` start of a name is dropped)."""
        self._scalars("losses", train_step, {re.sub(r"^loss/", "", k): v
                                             for k, v in losses.items()})

    def log_metrics(self, train_step: int, metrics: Mapping[str, float]) -> None:
        """``metrics/<name>`` scalars at ``train_step`` (slash-named keys become sub-paths)."""
        self._scalars("metrics", train_step, metrics)

    def _scalars(self, root: str, train_step: int, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            path = f"{root}/" + "/".join(part(p) for p in str(name).split("/") if p)
            self.stream.send_columns(
                path, indexes=[rr.TimeColumn("train_step", sequence=[int(train_step)])],
                columns=rr.Scalars.columns(scalars=[float(value)]))
        self.flush()

    # -- file ------------------------------------------------------------------------------

    def flush(self) -> None:
        """Write everything logged so far to the file."""
        self.stream.flush()

    def close(self) -> None:
        """Flush and close the file (writes the footer), then release the stream: a
        :class:`rerun.RecordingStream` keeps its native threads (batcher, file sink) until the
        SDK's sweep of orphaned recordings drops it, which only ``rr.init`` and this call run
        (``del`` alone leaves them: a long-lived server leaked threads per export). Closing
        twice does nothing."""
        stream, self.stream = self.stream, None
        if stream is None:
            return
        try:
            stream.flush()
            stream.disconnect()
        finally:
            del stream
            rr.bindings.flush_and_cleanup_orphaned_recordings()

    def __enter__(self) -> RolloutLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _save_with_blueprint(stream: rr.RecordingStream, path: Path, blueprint: rrb.Blueprint
                         ) -> None:
    """``stream.save(path, default_blueprint=blueprint)``, releasing the blueprint's stream.

    rerun-sdk 0.41's ``save`` builds the blueprint in a stream of its own
    (``rerun.blueprint.api.create_in_memory_blueprint``) that it never disconnects: its two
    native threads outlive the file (two leaked threads per recording written, which a
    long-running server exporting recordings piles up). This is the same code with the
    blueprint stream disconnected once its messages are in the file; the orphan sweep in
    :meth:`RolloutLogger.close` then frees it. Falls back to the public call where these
    internals moved (the pin in pyproject keeps them)."""
    from rerun import bindings
    from rerun.recording_stream import RecordingStream

    try:
        native = bindings.new_blueprint(application_id=stream.get_application_id(),
                                        make_default=False, make_thread_default=False,
                                        default_enabled=True)
        bp = RecordingStream._from_native(native)
        log_to = blueprint.to_blueprint()._log_to_stream
    except AttributeError:  # pragma: no cover - another rerun-sdk minor
        stream.save(path, default_blueprint=blueprint)
        return
    try:
        bp.set_time("blueprint", sequence=0)
        log_to(bp)
        memory = bp.memory_recording()
        bindings.save(path=str(path), default_blueprint=memory.storage,
                      recording=stream.to_native(), write_footer=True)
    finally:
        bp.disconnect()


@dataclass(frozen=True)
class _Ctx:
    key: str
    step: int
    prefix: str | None
    sim: np.ndarray | None


def _scene_lines(scene: Any) -> tuple[str, np.ndarray, dict[str, list[np.ndarray]]]:
    m = scene.map
    lines: dict[str, list[np.ndarray]] = {
        "centerlines": [np.asarray(ln.centerline) for ln in m.lanes],
        "boundaries": [np.asarray(b) for ln in m.lanes
                       for b in (ln.left_boundary, ln.right_boundary) if len(b) >= 2],
        "road_edges": [np.asarray(e) for e in m.road_edges],
        "crosswalks": [np.concatenate([c, c[:1]]) for c in map(np.asarray, m.crosswalks)
                       if len(c) >= 2],
        "stop_lines": [np.asarray(s.points) for s in m.stop_lines],
    }
    x0, y0, x1, y1 = m.bounds()
    return str(scene.meta.scene_id), np.array([(x0 + x1) / 2, (y0 + y1) / 2]), lines


def _batch_lines(batch: Any, b: int) -> tuple[str, np.ndarray, dict[str, list[np.ndarray]]]:
    origin = batch.origin[b].detach().cpu().numpy().astype(np.float64)
    heading = float(batch.yaw[b])
    w = lambda t: to_world(t[b].detach().cpu().numpy().astype(np.float64), origin, heading)  # noqa: E731
    mask = batch.map_mask[b].cpu().numpy().astype(bool)
    bounds = batch.map_has_bounds[b].cpu().numpy().astype(bool) & mask
    pts, left, right = w(batch.map_points), w(batch.map_left), w(batch.map_right)
    edges = w(batch.edge_points)
    emask = batch.edge_mask[b].cpu().numpy().astype(bool)
    lines = {"centerlines": list(pts[mask]),
             "boundaries": list(left[bounds]) + list(right[bounds]),
             "road_edges": list(edges[emask])}
    return str(batch.scene_id[b]), origin, lines


# ------------------------------------------------------------------------------------------
# training observer


class RerunObserver(BaseObserver):
    """Training observer (:mod:`maple.train.hooks`) writing ``<out_dir>/<run_id>.rrd``.

    Logs sample 0 (with all its GRPO group members) of every ``every``-th trace it is handed,
    the first one included, under the stage as prefix; the metrics of every log step
    (``loss/*`` to ``losses/``, the rest to ``metrics/``). Only rank ``rank_logs`` logs traces;
    all ranks share ``recording_id`` (default: derived from ``info.run_id``). Metrics arrive on
    rank 0 only: when another rank logs traces, rank 0 writes them to
    ``<run_id>.rank0.rrd`` with the same recording id (the viewer merges the two files).
    ``scenes``: scene id -> :class:`~maple.scene.types.Scene` (a mapping or a callable
    returning None when unknown) whose maps are logged the first time a scene's trace is;
    traces carry no map, so without it the recording has no map. ``sim_time``: add the
    ``sim_time`` timeline (None: for stages named ``eval*``). A file that exists already (a
    resumed run) is kept: the new one is ``<run_id>.<n>.rrd``.
    """

    def __init__(self, out_dir: str | Path = "recordings", every: int = 10, rank_logs: int = 0,
                 recording_id: str | None = None,
                 scenes: Mapping[str, Any] | Callable[[str], Any] | None = None,
                 sim_time: bool | None = None):
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.out_dir = Path(out_dir)
        self.every = int(every)
        self.rank_logs = int(rank_logs)
        self.recording_id = recording_id
        self.scenes = scenes
        self.sim_time = sim_time
        self.logger: RolloutLogger | None = None
        self.path: Path | None = None
        self._info: RunInfo | None = None
        self._seen = 0

    @staticmethod
    def derived_recording_id(run_id: str) -> str:
        """The recording id every rank derives from the run id."""
        digest = hashlib.sha1(run_id.encode()).hexdigest()[:16]
        return f"maple-{part(run_id)[:48]}-{digest}"

    def on_start(self, info: RunInfo) -> None:
        self.on_end()
        self._info = info
        self._seen = 0
        if info.rank == self.rank_logs:
            self._open("")

    def _open(self, suffix: str) -> RolloutLogger:
        info = self._info
        assert info is not None
        name = re.sub(r"[^\w.\-]+", "_", info.run_id) + suffix
        path = self.out_dir / f"{name}.rrd"
        n = 0
        while path.exists():
            n += 1
            path = self.out_dir / f"{name}.{n}.rrd"
        rid = self.recording_id or self.derived_recording_id(info.run_id)
        self.logger = RolloutLogger(path, recording_id=rid, blueprint=not suffix)
        self.path = path
        return self.logger

    def on_trace(self, trace: object, info: TraceInfo) -> None:
        if self.logger is None or self._info is None or self._info.rank != self.rank_logs:
            return
        n = self._seen
        self._seen += 1
        if n % self.every:
            return
        scene_id = str(trace.scene_id[0])  # type: ignore[attr-defined]
        scene = self._lookup(scene_id)
        if scene is not None:
            self.logger.log_map(scene)
        use_sim = info.stage.startswith("eval") if self.sim_time is None else self.sim_time
        prefix = re.sub(r"[^A-Za-z0-9_\-]", "_", info.stage) or None
        if prefix is not None and info.batch_index:
            prefix = f"{prefix}_b{info.batch_index}"
        self.logger.log_trace(trace, train_step=info.step, sample=0, prefix=prefix,
                              sim_time=0.0 if use_sim else None)

    def _lookup(self, scene_id: str) -> Any:
        if self.scenes is None:
            return None
        if callable(self.scenes):
            return self.scenes(scene_id)
        return self.scenes.get(scene_id)

    def on_metrics(self, step: int, stage: str, metrics: dict[str, float]) -> None:
        if self._info is None:
            return
        if self.logger is None:
            self._open(f".rank{self._info.rank}")
        assert self.logger is not None
        losses = {k: v for k, v in metrics.items() if k.startswith("loss")}
        rest = {k: v for k, v in metrics.items() if not k.startswith("loss")}
        self.logger.log_losses(step, losses)
        self.logger.log_metrics(step, rest)

    def on_end(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


# ------------------------------------------------------------------------------------------
# closed-loop simulation


SIM_EVENT_LEVELS = {"route_deviation": "ERROR", "blocked": "ERROR", "timeout": "ERROR"}
"""TextLog level of a :class:`~maple.eval.sim.SimEvent` kind (default ``WARN``)."""
ROUTE_METRICS: tuple[str, ...] = ("route_completion", "progress", "route_length", "driven",
                                  "off_route_share", "time_budget", "num_events")
"""Final metrics of a route: ``plots/route_metrics/<name>`` and the ``routes/<r>`` values."""
_REPLAYED_TYPES = (2, 4)  # AgentType.PEDESTRIAN, AgentType.STATIC: replayed by the simulator


def sim_route_key(route_id: object) -> str:
    """``route_<id>``: the entity name of a route (the id escaped into one path part)."""
    return f"route_{part(route_id)}"


def sim_blueprint() -> rrb.Blueprint:
    """Top-down 3D view of ``world``; ego speed and progress; route summaries; event log."""
    top_down = rrb.Spatial3DView(
        name="Top-down", origin="world",
        eye_controls=rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=[0.0, -1.0, 250.0],
                                       look_target=[0.0, 0.0, 0.0], eye_up=[0.0, 0.0, 1.0]))
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="Ego speed (m/s)", origin="plots/ego_speed"),
        rrb.TimeSeriesView(name="Route progress (m)", origin="plots/progress"),
        rrb.TimeSeriesView(name="Route metrics", origin="plots/route_metrics"),
    )
    side = rrb.Vertical(rrb.TextDocumentView(name="Routes", origin="routes"),
                        rrb.TextLogView(name="Events", origin="events"))
    return rrb.Blueprint(rrb.Horizontal(top_down, plots, side, column_shares=[3, 2, 2]),
                         collapse_panels=False)


@dataclass
class _SimRoute:
    """The route being recorded: its identity and the steps buffered so far."""

    key: str
    route_id: str
    index: int
    scene_id: str
    root: str
    roles: np.ndarray | None = None
    ids: list[str] | None = None
    sizes: np.ndarray | None = None
    ego: int = 0
    steps: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None,
                      float]] = field(default_factory=list)
    """(step, time, positions (A, 2), yaws (A,), valid (A,), plan (W + 1, 2) or None,
    progress) per buffered step."""


class SimLogger(RolloutLogger):
    """Closed-loop recordings (:func:`maple.eval.sim.run_route`) with the training logger's
    stream handling, map logging, layout and colours.

    Use: ``begin_route(scene, route_id)``; ``run_route(..., on_step=logger.step)``;
    ``end_route(result)``. Steps are buffered per route and sent at ``end_route`` with one
    ``send_columns`` per entity, then the file is flushed, so a killed run leaves every ended
    route complete (and nothing of the route in progress).

    Timelines: ``sim_time`` (duration, ``step * DT`` seconds) and ``route`` (the route's index
    in the file, 0, 1, ...) on all per-step data; ``route`` alone on the route metrics.

    Entity paths (``<S>`` the escaped scene id, ``<r>`` :func:`sim_route_key` of the route id,
    made unique with ``_<n>`` when an id repeats):

    - ``world/<S>/map/...``: the map, static, once per scene (:meth:`log_map`).
    - ``world/<S>/<r>/route``: the route polyline, static.
    - ``world/<S>/<r>/agents``: Boxes3D of the valid agents per step, coloured by role (ego
      red; with ``agents="reactive"`` the vehicles and cyclists the simulator moves blue;
      replayed agents grey), labelled by agent id; components ``slot`` (agent index per box)
      and ``step``.
    - ``world/<S>/<r>/plan``: the plan the ego follows (world, its first point where it was
      made), one strip per step (none before the first plan).
    - ``plots/ego_speed/<r>``, ``plots/progress/<r>``: Scalars per step (m/s, m).
    - ``events/sim``: one TextLog per :class:`~maple.eval.sim.SimEvent` at its time, level
      from :data:`SIM_EVENT_LEVELS`, components ``route_key``, ``kind``, ``step``,
      ``other``.
    - ``routes/<r>``: static markdown summary (TextDocument) and the values the reader starts
      from (AnyValues: ids, roles, sizes, termination and :data:`ROUTE_METRICS`).
    - ``plots/route_metrics/<name>``: Scalars on the ``route`` timeline, one per route.
    """

    def __init__(self, path: str | Path, *, recording_id: str | None = None,
                 application_id: str = APPLICATION_ID, blueprint: bool = True,
                 scene_spacing: float = 400.0):
        super().__init__(path, recording_id=recording_id, application_id=application_id,
                         blueprint=False, scene_spacing=scene_spacing)
        if blueprint:
            self.stream.send_blueprint(sim_blueprint())
            self.flush()
        self._route: _SimRoute | None = None
        self._routes: set[str] = set()
        self._count = 0

    def begin_route(self, scene: Any, route_id: object, *, agents: str = "reactive",
                    index: int | None = None) -> str:
        """Start recording a route of ``scene`` (a :class:`~maple.scene.types.Scene`): logs
        the map (once per scene) and the route polyline. ``agents``: the simulator's agent mode
        (``"reactive"`` or ``"log"``; only the box colours depend on it). ``index``: the
        ``route`` timeline value (default: routes begun so far). A route begun and not ended
        is dropped. Returns the route key ``<r>``."""
        if agents not in ("reactive", "log"):
            raise ValueError(f"agents must be 'reactive' or 'log', got {agents!r}")
        if self._route is not None:
            logger.warning("route %s was not ended; its steps are dropped", self._route.key)
        self.log_map(scene)
        scene_id = str(scene.meta.scene_id)
        key = base = sim_route_key(route_id)
        n = 1
        while key in self._routes:
            n += 1
            key = f"{base}_{n}"
        self._routes.add(key)
        idx = self._count if index is None else int(index)
        self._count += 1
        self._route = r = _SimRoute(key, str(route_id), idx, scene_id, world_root(scene_id, key))
        ag = scene.agents
        types = np.asarray(ag.types, dtype=np.int64)
        r.ego = int(scene.ego_index)
        r.roles = np.where(np.isin(types, _REPLAYED_TYPES) | (agents == "log"), 2, 1)
        r.roles[r.ego] = 0
        route = np.asarray(scene.route, dtype=np.float64)
        if len(route) >= 2:
            self.stream.log(f"{r.root}/route", rr.LineStrips3D(
                [_xyz(route, 0.05)], colors=(60, 200, 90), radii=0.25,
                labels=[f"route {r.route_id}"]), static=True)
        return key

    def step(self, step: int, state: Mapping[str, Any]) -> None:
        """Buffer one simulator step (the ``on_step`` callback of
        :func:`~maple.eval.sim.run_route`)."""
        r = self._route
        if r is None:
            raise RuntimeError("SimLogger.step before begin_route")
        if r.ids is None:
            r.ids = [str(a) for a in state["ids"]]
            r.sizes = np.asarray(state["sizes"], dtype=np.float64).reshape(len(r.ids), 2)
            r.ego = int(state["ego_index"])
            if len(r.roles) != len(r.ids):
                raise ValueError(f"{len(r.ids)} agents in the step, {len(r.roles)} in the scene")
        plan = state.get("plan")
        r.steps.append((int(step), float(state["time"]),
                        np.asarray(state["positions"], dtype=np.float64),
                        np.asarray(state["yaws"], dtype=np.float64),
                        np.asarray(state["valid"], dtype=bool),
                        None if plan is None else np.asarray(plan, dtype=np.float64),
                        float(state["progress"])))

    def end_route(self, result: Any) -> str:
        """Send the buffered steps of the route, its events and final metrics (``result`` a
        :class:`~maple.eval.sim.SimResult`), and flush. Returns the route key."""
        r = self._route
        if r is None:
            raise RuntimeError("SimLogger.end_route before begin_route")
        self._route = None
        if r.steps:
            self._log_steps(r, np.asarray(result.speed, dtype=np.float64))
        self._log_events(r, list(result.events))
        self._log_summary(r, result)
        self.flush()
        return r.key

    # -- the parts of a route --------------------------------------------------------------

    def _send_sim(self, path: str, index: int, times: np.ndarray, columns: list) -> None:
        times = np.asarray(times, dtype=np.float64)
        idx = [rr.TimeColumn("route", sequence=np.full(len(times), index, dtype=np.int64)),
               rr.TimeColumn("sim_time", duration=times)]
        self.stream.send_columns(path, indexes=idx, columns=columns)

    def _log_steps(self, r: _SimRoute, speed: np.ndarray) -> None:
        step, time, pos, yaw, valid, plans, progress = zip(*r.steps, strict=True)
        steps = np.asarray(step, dtype=np.int64)
        times = np.asarray(time)
        pos, yaw, valid = np.stack(pos), np.stack(yaw), np.stack(valid)  # (T, A, ...)
        assert r.ids is not None and r.sizes is not None and r.roles is not None
        d, a = np.nonzero(valid)
        lengths = valid.sum(1).tolist()
        half = np.concatenate([r.sizes[a] / 2, np.full((len(a), 1), BOX_HEIGHT / 2)], -1)
        labels = np.asarray(r.ids, dtype=object)
        cols = [*rr.Boxes3D.columns(centers=_xyz(pos[d, a], BOX_HEIGHT / 2), half_sizes=half,
                                    quaternions=_quat_z(yaw[d, a]),
                                    colors=ROLE_COLORS[r.roles[a]], labels=labels[a].tolist(),
                                    class_ids=r.roles[a]).partition(lengths),
                *rr.AnyValues.columns(slot=a).partition(lengths),
                *rr.AnyValues.columns(step=steps)]
        self._send_sim(f"{r.root}/agents", r.index, times, cols)
        has = [p is not None and len(p) >= 2 for p in plans]
        if any(has):
            strips = [_xyz(p, 0.2) for p, h in zip(plans, has, strict=True) if h]
            cols = [*rr.LineStrips3D.columns(strips=strips,
                                             colors=ROLE_COLORS[np.zeros(len(strips), int)],
                                             radii=np.full(len(strips), 0.15)).partition(
                        [int(h) for h in has])]
            self._send_sim(f"{r.root}/plan", r.index, times, cols)
        v = np.full(len(steps), np.nan)  # the result's speed at each buffered step
        ok = (steps >= 0) & (steps < len(speed))
        v[ok] = speed[steps[ok]]
        self._send_sim(f"plots/ego_speed/{r.key}", r.index, times,
                       rr.Scalars.columns(scalars=v))
        self._send_sim(f"plots/progress/{r.key}", r.index, times,
                       rr.Scalars.columns(scalars=np.asarray(progress, dtype=np.float64)))

    def _log_events(self, r: _SimRoute, events: list) -> None:
        if not events:
            return
        text = [f"{e.kind}" + (f": {e.other}" if e.other else "") + f" at {e.time:.1f} s "
                f"(step {e.step}) [{r.key}, scene {r.scene_id}]" for e in events]
        cols = [*rr.TextLog.columns(text=text,
                                    level=[SIM_EVENT_LEVELS.get(e.kind, "WARN") for e in events]),
                *rr.AnyValues.columns(route_key=[r.key] * len(events),
                                      kind=[str(e.kind) for e in events],
                                      step=[int(e.step) for e in events],
                                      other=[e.other or "" for e in events])]
        self._send_sim("events/sim", r.index, np.array([float(e.time) for e in events]), cols)

    def _log_summary(self, r: _SimRoute, result: Any) -> None:
        metrics = {"route_completion": float(result.route_completion),
                   "progress": float(result.progress), "route_length": float(result.route_length),
                   "driven": float(result.driven),
                   "off_route_share": float(result.off_route_share),
                   "time_budget": float(result.time_budget),
                   "num_events": float(len(result.events))}
        kinds: dict[str, int] = {}
        for e in result.events:
            kinds[str(e.kind)] = kinds.get(str(e.kind), 0) + 1
        ids = r.ids if r.ids is not None else []
        sizes = r.sizes if r.sizes is not None else np.zeros((0, 2))
        rows = "\n".join(f"| {k} | {v:.3f} |" for k, v in metrics.items())
        md = (f"**{r.key}** (route {r.index}), scene `{r.scene_id}`: **{result.termination}**"
              f", {len(r.steps)} steps\n\n| metric | value |\n|---|---|\n{rows}\n\n"
              + ("events: " + ", ".join(f"{k} x{v}" for k, v in sorted(kinds.items()))
                 if kinds else "no events"))
        self.stream.log(f"routes/{r.key}", rr.TextDocument(md, media_type=rr.MediaType.MARKDOWN),
                        rr.AnyValues(key=r.key, route_id=r.route_id, index=r.index,
                                     scene=r.scene_id, world=r.root, ego_index=r.ego,
                                     agent_ids=ids, roles=np.asarray(r.roles, np.int64),
                                     sizes=np.asarray(sizes, np.float64).reshape(-1),
                                     steps=len(r.steps), termination=str(result.termination),
                                     **metrics), static=True)
        for name, value in metrics.items():
            self.stream.send_columns(
                f"plots/route_metrics/{name}",
                indexes=[rr.TimeColumn("route", sequence=[r.index])],
                columns=rr.Scalars.columns(scalars=[value]))


__all__ = [
    "APPLICATION_ID", "MAP_KINDS", "REWARD_TERMS", "ROLES", "ROUTE_METRICS", "SIM_EVENT_LEVELS",
    "STEP_TERMS", "RerunObserver", "RolloutLogger", "SampleView", "SimLogger",
    "default_blueprint", "part", "planner_table_path", "reward_path", "sample_view",
    "sim_blueprint", "sim_route_key", "to_world", "trace_key", "world_root",
]
