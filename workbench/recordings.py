"""Reading Rerun recordings of :mod:`workbench.rerun` back into arrays.

:func:`read_recording` loads a ``.rrd`` file through ``rerun.chunk.RrdReader`` (rerun-sdk 0.41;
``rerun.dataframe`` no longer exists) into a :class:`RecordingData`: the maps, one
:class:`TraceData` per logged trace (per-rollout-step arrays of every group member) and the
loss / metric series. A file without footer (the writer was killed) is read by a whole-file
scan; one whose last message was cut off mid-write is read up to its last complete message.
:func:`list_entities` lists the entity paths; :func:`check_complete` refuses a file cut off
inside a message; :func:`read_sim_recording` reads the routes of a
:class:`~workbench.rerun.sim_logger.SimLogger` (closed-loop simulator) recording. Bad files raise
:class:`~maple.errors.MapleInputError` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from workbench.replay_view import read_lines
from workbench.rerun.rrd import check_complete, chunk_tables, list_entities, read_chunks
from workbench.rerun.schema import (
    MAP_KINDS,
    REWARD_TERMS,
    ROUTE_METRICS,
    STEP_TERMS,
    reward_path,
    step_reward_path,
    ttc_path,
)


@dataclass
class MapData:
    """A scene's static map: ``polylines[kind]`` (P, 2) world arrays for kind in
    :data:`~workbench.rerun.schema.MAP_KINDS`; ``offset`` (2,) its layout translation."""

    scene: str
    offset: np.ndarray
    polylines: dict[str, list[np.ndarray]] = field(default_factory=dict)


@dataclass
class Collision:
    group: int
    rollout_step: int
    slot: int
    agent_id: str
    text: str


@dataclass
class TraceData:
    """One logged trace. Axis order: G group members, R frames (``rollout_step`` 0..T), A agent
    slots, Nc controlled slots, T steps (d = 1..T). World frame.

    ``positions`` (G, R, A, 2) and ``yaw`` (G, R, A) box centres and headings (NaN where no box
    was logged: invalid or padding); ``planner`` (G, Nc) pool ids (-1 padding) with
    ``planner_name`` (G, Nc) names ("" padding); ``ttc`` (G, R, A) seconds, clipped as logged
    (NaN invalid); ``min_ttc`` (G, R); ``rewards[term]`` (G,) for
    :data:`~workbench.rerun.schema.REWARD_TERMS` plus ``vehicle_agent`` (G, Nc); ``step_rewards
    [term]`` (G, Nc, T); ``collisions`` the collision events; ``sim_time`` (R,) or None;
    ``plans`` (G, R, Nc, W, 2) the controlled agents' plans and ``background`` (G, R, A, W, 2)
    the followed motion modes (NaN where none was logged; None: not in the recording).
    :func:`workbench.replay_view.trace_view` makes the live view's arrays of it.
    """

    key: str
    train_step: int
    prefix: str
    scene: str
    sample: int
    group_size: int
    num_controlled: int
    agent_ids: list[str]
    roles: np.ndarray
    mask: np.ndarray
    planner_names: list[str]
    dt: float
    rollout_step: np.ndarray
    sim_time: np.ndarray | None
    positions: np.ndarray
    yaw: np.ndarray
    planner: np.ndarray
    planner_name: list[list[str]]
    ttc: np.ndarray
    min_ttc: np.ndarray
    rewards: dict[str, np.ndarray]
    step_rewards: dict[str, np.ndarray]
    collisions: list[Collision]
    size: np.ndarray | None = None
    plans: np.ndarray | None = None
    background: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.rollout_step.shape[0])


@dataclass
class RecordingData:
    """Everything read from one recording file."""

    path: Path
    application_id: str
    recording_id: str
    entities: list[str]
    blueprint_entities: list[str]
    maps: dict[str, MapData]
    traces: list[TraceData]
    losses: dict[str, tuple[np.ndarray, np.ndarray]]
    """name -> (train steps, values)."""
    metrics: dict[str, tuple[np.ndarray, np.ndarray]]

    @property
    def has_blueprint(self) -> bool:
        return bool(self.blueprint_entities)

    def trace(self, train_step: int | None = None, prefix: str | None = None) -> TraceData:
        """The (first) trace of ``train_step`` and ``prefix`` (None: any); KeyError if none."""
        for t in self.traces:
            if (train_step is None or t.train_step == train_step) and (
                    prefix is None or t.prefix == prefix):
                return t
        raise KeyError(f"no trace at train_step {train_step} with prefix {prefix!r}")


# ------------------------------------------------------------------------------------------
# decoding


def _one(v: Any) -> Any:
    return v[0] if isinstance(v, list) and v else v


def _rows(tab: dict[str, list], **where: Any) -> list[int]:
    n = len(tab.get("__static", []))
    keep = []
    for i in range(n):
        if all(_one(tab.get(k, [None] * n)[i]) == v for k, v in where.items()):
            keep.append(i)
    return keep


def _read_map(tables: dict, ent: str) -> tuple[str, np.ndarray] | None:
    parts = ent.split("/")
    if len(parts) != 2 or parts[0] != "world":
        return None
    tr = tables[ent].get("Transform3D:translation")
    if not tr or tr[-1] is None:
        return None
    return parts[1], np.asarray(_one(tr[-1]), dtype=np.float64)[:2]


def _scalars(tab: dict[str, list] | None, rows: list[int]) -> list[np.ndarray]:
    if tab is None:
        return []
    return [np.asarray(tab["Scalars:scalars"][i], dtype=np.float64) for i in rows]


def _decode_trace(tables: dict, meta_ent: str, row: int) -> TraceData:
    meta = {k: v[row] for k, v in tables[meta_ent].items()}
    key = str(_one(meta["key"]))
    step = int(_one(meta["train_step"]))
    prefix = str(_one(meta["prefix"])) or None
    G, R = int(_one(meta["group_size"])), int(_one(meta["frames"]))
    nc = int(_one(meta["num_controlled"]))
    ids = [str(a) for a in meta["agent_ids"]]
    A = len(ids)
    names = [str(n) for n in meta["planner_names"]]
    world = str(_one(meta["world"]))
    pos = np.full((G, R, A, 2), np.nan)
    yaw = np.full((G, R, A), np.nan)
    ttc = np.full((G, R, A), np.nan)
    min_ttc = np.full((G, R), np.nan)
    size = np.full((A, 2), np.nan)
    for q in range(G):
        tab = tables.get(f"{world}/group_{q}/agents")
        for i in _rows(tab, trace=key) if tab else []:
            d = int(tab["rollout_step"][i])
            slot = np.asarray(tab["slot"][i], dtype=np.int64)
            if len(slot) == 0:
                continue
            c = np.asarray(tab["Boxes3D:centers"][i], dtype=np.float64)
            quat = np.asarray(tab["Boxes3D:quaternions"][i], dtype=np.float64)
            pos[q, d, slot] = c[:, :2]
            yaw[q, d, slot] = 2 * np.arctan2(quat[:, 2], quat[:, 3])
            half = tab.get("Boxes3D:half_sizes")
            if half is not None and half[i] is not None:
                size[slot] = 2 * np.asarray(half[i], dtype=np.float64).reshape(-1, 3)[:, :2]
        for ent, out in ((ttc_path(key, q), ttc[q]),
                         (ttc_path(key, q, minimum=True), min_ttc[q])):
            tab = tables.get(ent)
            if tab is None:
                continue
            rows = _rows(tab)
            rows = [i for i in rows if not tab["__static"][i]]
            for i, vals in zip(rows, _scalars(tab, rows), strict=True):
                out[int(tab["rollout_step"][i])] = vals if out.ndim == 2 else vals[0]
    planner = np.asarray(meta["planner"], dtype=np.int64).reshape(G, nc)
    pname = [[names[p] if 0 <= p < len(names) else "" for p in planner[q]] for q in range(G)]
    rewards: dict[str, np.ndarray] = {}
    step_rewards: dict[str, np.ndarray] = {}
    if bool(_one(meta["has_rewards"])):
        for term in (*REWARD_TERMS, "vehicle_agent"):
            vals = []
            for q in range(G):
                tab = tables.get(reward_path(term, q, prefix))
                rows = _rows(tab, trace=key) if tab else []
                got = _scalars(tab, rows)
                vals.append(got[-1] if got else np.full(nc if term == "vehicle_agent" else 1,
                                                        np.nan))
            arr = np.stack(vals)
            rewards[term] = arr if term == "vehicle_agent" else arr[:, 0]
        for term in STEP_TERMS:
            arr = np.full((G, nc, R - 1), np.nan)
            for q in range(G):
                tab = tables.get(step_reward_path(key, term, q))
                if tab is None:
                    continue
                rows = [i for i in _rows(tab) if not tab["__static"][i]]
                for i, v in zip(rows, _scalars(tab, rows), strict=True):
                    arr[q, :, int(tab["rollout_step"][i]) - 1] = v
            step_rewards[term] = arr
    collisions = []
    tab = tables.get("events/collisions")
    for i in _rows(tab, trace=key) if tab else []:
        for g, s, text in zip(tab["group"][i], tab["slot"][i], tab["TextLog:text"][i],
                              strict=True):
            collisions.append(Collision(int(g), int(tab["rollout_step"][i]), int(s),
                                        ids[int(s)], str(text)))
    sim = None
    tab = tables.get(f"{world}/group_0/agents")
    if tab and "sim_time" in tab:
        rows = _rows(tab, trace=key)
        st = [tab["sim_time"][i] for i in rows]
        if st and all(s is not None for s in st):
            sim = np.array([s.total_seconds() if hasattr(s, "total_seconds") else s / 1e9
                            for s in st])
    plans, background = read_lines(tables, world, key, G, R, A, nc)
    return TraceData(
        key=key, train_step=step, prefix=prefix or "", scene=str(_one(meta["scene"])),
        sample=int(_one(meta["sample"])), group_size=G, num_controlled=nc, agent_ids=ids,
        roles=np.asarray(meta["roles"], dtype=np.int64),
        mask=np.asarray(meta["mask"], dtype=bool), planner_names=names,
        dt=float(_one(meta["dt"])), rollout_step=np.arange(R), sim_time=sim, positions=pos,
        yaw=yaw, planner=planner, planner_name=pname, ttc=ttc, min_ttc=min_ttc,
        rewards=rewards, step_rewards=step_rewards, collisions=collisions, size=size,
        plans=plans, background=background)


def _series(tables: dict, root: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for ent, tab in tables.items():
        if not ent.startswith(root + "/") or "Scalars:scalars" not in tab:
            continue
        rows = [i for i in range(len(tab["__static"])) if not tab["__static"][i]]
        steps = np.array([int(tab["train_step"][i]) for i in rows], dtype=np.int64)
        vals = np.array([_one(tab["Scalars:scalars"][i]) for i in rows], dtype=np.float64)
        order = np.argsort(steps, kind="stable")
        out[ent[len(root) + 1:]] = (steps[order], vals[order])
    return out


def read_recording(path: str | Path) -> RecordingData:
    """Load a recording written by :class:`workbench.rerun.rollout_logger.RolloutLogger`."""
    path = Path(path)
    entry, chunks = read_chunks(path)
    if entry is None:
        raise MapleInputError("the file holds no recording", source=path)
    try:
        _, bp = read_chunks(path, "blueprint")
        tables = chunk_tables(chunks)
        maps: dict[str, MapData] = {}
        for ent in list(tables):
            found = _read_map(tables, ent)
            if found:
                maps[found[0]] = MapData(found[0], found[1])
        for scene, m in maps.items():
            for kind in MAP_KINDS:
                tab = tables.get(f"world/{scene}/map/{kind}")
                if tab and tab.get("LineStrips3D:strips"):
                    m.polylines[kind] = [np.asarray(s, dtype=np.float64)[:, :2]
                                         for s in tab["LineStrips3D:strips"][-1]]
        traces = []
        for ent in sorted(e for e in tables if e.startswith("traces/")):
            for row in range(len(tables[ent]["__static"])):
                traces.append(_decode_trace(tables, ent, row))
        traces.sort(key=lambda t: (t.train_step, t.prefix, t.key))
        return RecordingData(
            path=path, application_id=str(entry.application_id),
            recording_id=str(entry.recording_id), entities=sorted(tables),
            blueprint_entities=sorted({str(c.entity_path).lstrip("/") for c in bp}),
            maps=maps, traces=traces, losses=_series(tables, "losses"),
            metrics=_series(tables, "metrics"))
    except (KeyError, ValueError, TypeError, IndexError) as err:
        raise MapleInputError(f"not a MAPLE rollout recording ({err!r})", source=path) from None


# ------------------------------------------------------------------------------------------
# closed-loop simulator recordings (workbench.rerun.sim_logger.SimLogger)


@dataclass
class SimEventData:
    """One logged :class:`~maple.eval.sim.SimEvent`: ``time`` (s), ``step``, ``kind``, ``other``
    (None when it had none) and the logged ``text``."""

    time: float
    step: int
    kind: str
    other: str | None
    text: str


@dataclass
class SimRouteData:
    """One route of a :class:`~workbench.rerun.sim_logger.SimLogger` recording. Axis order: T logged
    steps, A agents (the scene's agent order), P plan points. World frame.

    ``time`` (T,) seconds (the ``sim_time`` timeline) and ``step`` (T,) simulator steps;
    ``positions`` (T, A, 2) and ``yaw`` (T, A) box centres and headings (NaN where the agent was
    invalid); ``roles`` (A,) 0 ego / 1 reactive / 2 background; ``sizes`` (A, 2) [length,
    width]; ``plan`` (T, P, 2) the ego's plan (NaN-padded; all NaN before the first plan);
    ``speed`` (T,) ego speed (m/s); ``progress`` (T,) metres along the route; ``route`` (N, 2)
    the route polyline; ``events`` the infractions in time order; ``metrics`` the final
    :data:`~workbench.rerun.schema.ROUTE_METRICS`; ``summary`` the markdown summary.
    """

    key: str
    route_id: str
    index: int
    scene: str
    world: str
    termination: str
    agent_ids: list[str]
    ego_index: int
    roles: np.ndarray
    sizes: np.ndarray
    time: np.ndarray
    step: np.ndarray
    positions: np.ndarray
    yaw: np.ndarray
    plan: np.ndarray
    speed: np.ndarray
    progress: np.ndarray
    route: np.ndarray
    events: list[SimEventData]
    metrics: dict[str, float]
    summary: str

    @property
    def num_steps(self) -> int:
        return int(self.time.shape[0])

    @property
    def ego_positions(self) -> np.ndarray:
        """(T, 2) the ego's positions."""
        return self.positions[:, self.ego_index]


def _seconds(v: Any) -> float:
    return v.total_seconds() if hasattr(v, "total_seconds") else float(v) / 1e9


def _timed(tab: dict[str, list] | None) -> list[int]:
    """Non-static rows of ``tab``, ordered by ``sim_time``."""
    if tab is None:
        return []
    rows = [i for i in range(len(tab["__static"])) if not tab["__static"][i]]
    return sorted(rows, key=lambda i: _seconds(tab["sim_time"][i]))


def _decode_route(tables: dict, meta: dict[str, Any]) -> SimRouteData:
    key, world = str(_one(meta["key"])), str(_one(meta["world"]))
    ids = [str(a) for a in (meta.get("agent_ids") or [])]
    A = len(ids)
    tab = tables.get(f"{world}/agents")
    rows = _timed(tab)
    T = len(rows)
    time = np.array([_seconds(tab["sim_time"][i]) for i in rows]) if T else np.zeros(0)
    step = np.array([int(_one(tab["step"][i])) for i in rows], dtype=np.int64)
    pos, yaw = np.full((T, A, 2), np.nan), np.full((T, A), np.nan)
    for t, i in enumerate(rows):
        slot = np.asarray(tab["slot"][i] or [], dtype=np.int64)
        if len(slot):
            pos[t, slot] = np.asarray(tab["Boxes3D:centers"][i], dtype=np.float64)[:, :2]
            q = np.asarray(tab["Boxes3D:quaternions"][i], dtype=np.float64)
            yaw[t, slot] = 2 * np.arctan2(q[:, 2], q[:, 3])
    at = {round(float(x), 6): t for t, x in enumerate(time)}

    def per_step(ent: str) -> list[tuple[int, Any, int]]:
        """(step slot, table, row) of every row of ``ent`` at a logged step time."""
        tb = tables.get(ent)
        got = [(at.get(round(_seconds(tb["sim_time"][i]), 6)), tb, i) for i in _timed(tb)]
        return [g for g in got if g[0] is not None]

    strips = [(t, np.asarray(tb["LineStrips3D:strips"][i][0], dtype=np.float64)[:, :2])
              for t, tb, i in per_step(f"{world}/plan") if tb["LineStrips3D:strips"][i]]
    plan = np.full((T, max((len(p) for _, p in strips), default=0), 2), np.nan)
    for t, p in strips:
        plan[t, :len(p)] = p
    series = {}
    for name in ("ego_speed", "progress"):
        out = np.full(T, np.nan)
        for t, tb, i in per_step(f"plots/{name}/{key}"):
            out[t] = float(_one(tb["Scalars:scalars"][i]))
        series[name] = out
    events = []
    tab = tables.get("events/sim")
    for i in _timed(tab):
        if str(_one(tab["route_key"][i])) != key:
            continue
        for text, kind, st, other in zip(tab["TextLog:text"][i], tab["kind"][i], tab["step"][i],
                                         tab["other"][i], strict=True):
            events.append(SimEventData(_seconds(tab["sim_time"][i]), int(st), str(kind),
                                       str(other) or None, str(text)))
    route = np.zeros((0, 2))
    tab = tables.get(f"{world}/route")
    if tab and tab.get("LineStrips3D:strips") and tab["LineStrips3D:strips"][-1]:
        route = np.asarray(tab["LineStrips3D:strips"][-1][0], dtype=np.float64)[:, :2]
    return SimRouteData(
        key=key, route_id=str(_one(meta["route_id"])), index=int(_one(meta["index"])),
        scene=str(_one(meta["scene"])), world=world, termination=str(_one(meta["termination"])),
        agent_ids=ids, ego_index=int(_one(meta["ego_index"])),
        roles=np.asarray(meta.get("roles") or [], dtype=np.int64),
        sizes=np.asarray(meta.get("sizes") or [], dtype=np.float64).reshape(-1, 2),
        time=time, step=step, positions=pos, yaw=yaw, plan=plan, speed=series["ego_speed"],
        progress=series["progress"], route=route, events=events,
        metrics={m: float(_one(meta[m])) for m in ROUTE_METRICS if m in meta},
        summary=str(_one(meta.get("TextDocument:text")) or ""))


def read_sim_recording(path: str | Path) -> list[SimRouteData]:
    """The routes (ordered by their ``route`` index) of a recording written by
    :class:`workbench.rerun.sim_logger.SimLogger`; a route whose ``end_route`` never ran (a killed
    writer) is absent. Bad files raise :class:`~maple.errors.MapleInputError`."""
    path = Path(path)
    entry, chunks = read_chunks(path)
    if entry is None:
        raise MapleInputError("the file holds no recording", source=path)
    try:
        tables = chunk_tables(chunks)
        routes = []
        for ent in sorted(e for e in tables if e.startswith("routes/")):
            tab = tables[ent]
            rows = [i for i in range(len(tab["__static"])) if tab["key"][i] is not None]
            if rows:
                routes.append(_decode_route(tables, {k: v[rows[-1]] for k, v in tab.items()}))
        return sorted(routes, key=lambda r: (r.index, r.key))
    except (KeyError, ValueError, TypeError, IndexError) as err:
        raise MapleInputError(f"not a MAPLE simulator recording ({err!r})", source=path) from None


__all__ = ["Collision", "MapData", "RecordingData", "SimEventData", "SimRouteData", "TraceData",
           "check_complete", "list_entities", "read_recording", "read_sim_recording"]
