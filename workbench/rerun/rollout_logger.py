"""The training / workbench Rerun logger, :class:`RolloutLogger`: rollout traces, maps, losses.

The logger owns its :class:`rerun.RecordingStream` (no global recording), writes it to one
``.rrd`` file and flushes after every logged trace, so the file stays readable when the process
is killed. Per-rollout-step data goes out with ``send_columns`` (one call per entity and trace).
The entity paths are listed in :mod:`workbench.rerun`; the layout is
:func:`~workbench.rerun.blueprints.default_blueprint`, sent again with a tab for every new trace.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from workbench.map_lines import map_lines
from workbench.rerun.blueprints import TraceTab, default_blueprint, framing
from workbench.rerun.schema import (
    APPLICATION_ID,
    BOX_HEIGHT,
    MAP_COLORS,
    MAP_KINDS,
    REWARD_TERMS,
    ROLE_COLORS,
    ROLES,
    STEP_TERMS,
    part,
    planner_table_path,
    reward_path,
    step_reward_path,
    trace_key,
    ttc_path,
    world_root,
)
from workbench.sample_view import SampleView, sample_view


def _quat_z(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (xyzw) of rotations by ``yaw`` about z."""
    h = 0.5 * yaw
    return np.stack([np.zeros_like(h), np.zeros_like(h), np.sin(h), np.cos(h)], -1)


def _xyz(p: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.concatenate([p, np.full(p.shape[:-1] + (1,), z)], -1)


class RolloutLogger:
    """Writes rollout traces, maps and losses to ``path`` through its own recording stream.

    ``recording_id``: shared by every process writing the same run (None: a fresh one).
    ``blueprint``: store :func:`default_blueprint` in the file (and send it again with a tab for
    each new trace). ``ttc_clip``: TTC values are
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
        self._blueprint = bool(blueprint)
        if blueprint:
            _save_with_blueprint(self.stream, self.path, default_blueprint())
        else:
            self.stream.save(self.path)
        self._tabs: list[TraceTab] = []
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
        lines = map_lines(scene_or_batch, sample)
        scene_id, center, polylines = lines.scene_id, lines.center, lines.polylines
        root = self._scene(scene_id, center) + "/map"
        if scene_id in self._mapped:
            return root
        self._mapped.add(scene_id)
        for kind in MAP_KINDS:
            strips = [_xyz(p) for p in polylines.get(kind, [])]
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
        if self._blueprint:
            ego = np.where(v.valid[0, :, :1], v.positions[0, :, 0], np.nan)  # (R, 2)
            self._tabs.append(framing(key, world_root(v.scene_id, key), world_root(v.scene_id),
                                      ego, self._scenes[v.scene_id]))
            _send_blueprint(self.stream, default_blueprint(self._tabs))
        self.flush()
        return key

    def log_meta(self, v: SampleView, ctx: _Ctx) -> None:
        """``traces/<k>``: what the trace is (read back first by :mod:`workbench.recordings`)."""
        cols = rr.AnyValues.columns(
            key=[ctx.key], scene=[v.scene_id], prefix=[ctx.prefix or ""], sample=[v.sample],
            group_size=[v.group_size], frames=[v.num_frames], dt=[v.dt],
            num_controlled=[v.num_controlled], world=[world_root(v.scene_id, ctx.key)],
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
            self._send(f"{world_root(v.scene_id, ctx.key)}/group_{q}/agents", np.arange(R),
                       ctx.step, cols, ctx.sim)

    def log_plans(self, v: SampleView, ctx: _Ctx) -> None:
        """Per frame: each valid controlled agent's decoded plan (label: its planner's name)
        and the motion mode each valid background agent follows."""
        R = v.num_frames
        nc = v.num_controlled
        root = world_root(v.scene_id, ctx.key)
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
                if name == "plans":  # no labels: the box says the planner
                    style = rr.LineStrips3D.columns(strips=strips,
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
        """``tables/<k>/planners``: one row per controlled agent, its planner in every group
        member (markdown), plus the same as AnyValues ``group``, ``slot``, ``agent_id``,
        ``planner``, ``planner_name`` (one entry per group member and agent)."""
        def name(p: int) -> str:
            return v.planner_names[p] if 0 <= p < len(v.planner_names) else "?"

        rows, group, slot, agent, pid, pname = [], [], [], [], [], []
        for i in range(v.num_controlled):
            if not v.mask[i]:
                continue
            cells = []
            for q in range(v.group_size):
                p = int(v.planner[q, i])
                cells.append(f"{name(p)} ({p})" if p >= 0 else "-")
                if p >= 0:
                    group.append(q)
                    slot.append(i)
                    agent.append(v.agent_ids[i])
                    pid.append(p)
                    pname.append(name(p))
            rows.append(f"| {v.agent_ids[i]} | {i} | {ROLES[v.roles[i]]} | "
                        + " | ".join(cells) + " |")
        members = " | ".join(f"group {q}" for q in range(v.group_size))
        md = (f"**{ctx.key}**, scene `{v.scene_id}`: the planner (pool id) of each controlled "
              f"agent\n\n| agent | slot | role | {members} |\n|---|---|---|"
              + "---|" * v.group_size + "\n" + "\n".join(rows))
        n = [len(group)]
        cols = [*rr.TextDocument.columns(text=[md], media_type=[rr.MediaType.MARKDOWN]),
                *rr.AnyValues.columns(group=group, slot=slot, agent_id=agent, planner=pid,
                                      planner_name=pname).partition(n),
                *rr.AnyValues.columns(trace=[ctx.key])]
        self._send(planner_table_path(ctx.key), np.zeros(1), ctx.step, cols,
                   None if ctx.sim is None else ctx.sim[:1])

    def log_ttc(self, v: SampleView, ctx: _Ctx) -> None:
        """TTC per agent slot and its minimum over valid agents, series over rollout steps."""
        R = v.num_frames
        for q in range(v.group_size):
            ok = v.valid[q] & v.mask[None]
            ttc = np.where(ok, np.minimum(v.ttc[q], self.ttc_clip), np.nan)  # (R, A)
            path = ttc_path(ctx.key, q)
            self.stream.log(path, rr.SeriesLines(names=v.agent_ids), static=True)
            self._send(path, np.arange(R), ctx.step, rr.Scalars.columns(scalars=ttc), ctx.sim)
            low = np.where(ok.any(1), np.nanmin(np.where(ok, ttc, np.inf), 1), np.nan)
            self._send(ttc_path(ctx.key, q, minimum=True), np.arange(R), ctx.step,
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
                path = step_reward_path(ctx.key, term, q)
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

    bp = _blueprint_stream(stream, blueprint)
    if bp is None:  # pragma: no cover - another rerun-sdk minor
        stream.save(path, default_blueprint=blueprint)
        return
    try:
        memory = bp.memory_recording()
        bindings.save(path=str(path), default_blueprint=memory.storage,
                      recording=stream.to_native(), write_footer=True)
    finally:
        bp.disconnect()


def _send_blueprint(stream: rr.RecordingStream, blueprint: rrb.Blueprint) -> None:
    """``stream.send_blueprint(blueprint)`` (active and default), releasing the blueprint's
    stream like :func:`_save_with_blueprint` (the public call leaks the same two threads)."""
    from rerun import bindings

    bp = _blueprint_stream(stream, blueprint)
    if bp is None:  # pragma: no cover - another rerun-sdk minor
        stream.send_blueprint(blueprint)
        return
    try:
        bindings.send_blueprint(bp.memory_recording().storage, True, True,
                                recording=stream.to_native())
    finally:
        bp.disconnect()


def _blueprint_stream(stream: rr.RecordingStream, blueprint: rrb.Blueprint
                      ) -> rr.RecordingStream | None:
    """A new blueprint stream of ``stream``'s application holding ``blueprint`` (the caller
    disconnects it), or None where rerun-sdk's internals moved (then use the public call)."""
    from rerun import bindings
    from rerun.recording_stream import RecordingStream

    try:
        native = bindings.new_blueprint(application_id=stream.get_application_id(),
                                        make_default=False, make_thread_default=False,
                                        default_enabled=True)
        bp = RecordingStream._from_native(native)
        log_to = blueprint.to_blueprint()._log_to_stream
    except AttributeError:  # pragma: no cover - another rerun-sdk minor
        return None
    try:
        bp.set_time("blueprint", sequence=0)
        log_to(bp)
    except BaseException:
        bp.disconnect()
        raise
    return bp



@dataclass(frozen=True)
class _Ctx:
    key: str
    step: int
    prefix: str | None
    sim: np.ndarray | None


@contextmanager
def recording_file(path: str | Path, field: str) -> Iterator[RolloutLogger]:
    """A :class:`RolloutLogger` writing a new temporary file beside ``path``
    (:func:`maple.fileio.new_temp`), renamed over ``path`` when the block ends without an
    error; otherwise removed (``path`` is left as it was). An ``OSError`` becomes the one-line
    error naming ``path`` and the flag ``field`` (:func:`workbench.tempfiles.write_error`)."""
    from workbench.tempfiles import new_temp, replace_temp, write_error

    tmp = None
    try:
        tmp = new_temp(path)
        with RolloutLogger(tmp) as log:
            yield log
        replace_temp(tmp, path)
    except OSError as err:
        raise write_error(err, Path(path), field) from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)


__all__ = ["recording_file", "RolloutLogger"]
