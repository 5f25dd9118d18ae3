"""Argoverse 2 motion-forecasting scenarios -> :class:`~maple.scene.types.Scene`.

Input: ``scenario_<id>.parquet`` (one row per track and time step) and its map
``log_map_archive_<id>.json`` (found beside the parquet file unless given).

Agents
    Columns used: ``track_id``, ``object_type``, ``timestep``, ``position_x``, ``position_y``,
    ``heading``, ``velocity_x``, ``velocity_y`` (required); ``scenario_id``, ``city``,
    ``num_timestamps`` (optional). ``track_id == "AV"`` is the ego. A step is valid where a row
    exists for it. Speed is ``|velocity|`` signed by its alignment with the heading;
    acceleration is the central difference of speed across valid consecutive steps (0 at the
    edges). Agents are kept in order of first appearance in the file.

    AV2 has no box sizes; per-type defaults (length x width, metres) and types:

    ================== ============ ==============================================
    object_type        AgentType    size
    ================== ============ ==============================================
    vehicle            car          4.5 x 2.0
    bus                truck        12.0 x 2.6
    pedestrian         pedestrian   0.6 x 0.6
    cyclist            cyclist      2.0 x 0.8
    motorcyclist       cyclist      2.2 x 0.9
    riderless_bicycle  cyclist      1.8 x 0.6 (a parked bicycle, usually still)
    static             static       1.0 x 1.0 (a static obstacle of unknown size;
                                    kept so that planners must avoid it)
    construction       static       1.0 x 1.0 (same)
    background         dropped      (far, low-quality detections)
    unknown / other    dropped      (no class to give them)
    ================== ============ ==============================================

Map
    Every lane segment (vehicle, bike and bus lanes) becomes a :class:`Lane` with its
    centerline, left / right lane boundaries, ``is_intersection``, successors / predecessors and
    left / right neighbours; references to lanes that are not in the map file are dropped.
    Pedestrian crossings (``edge1``, ``edge2``) become crosswalk polygons
    ``[edge1[0], edge1[1], edge2[1], edge2[0]]``; drivable areas their ``area_boundary``
    polygon. AV2 has no traffic light states, stop signs or speed limits: none are produced
    (lanes keep the default speed limit).

Route
    :func:`maple.data.route.ego_route` on the ego's logged path (nearest vehicle / bus lane per
    step). Scenario type "Unlabeled", ability NONE.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from maple.data import route as rt
from maple.errors import SceneFormatError
from maple.geometry.planar import centerline_between
from maple.scene.bounds import check_count
from maple.scene.fields import FILE_NOT_FOUND, FieldReader, read_json
from maple.scene.types import (
    DT,
    Ability,
    AgentTracks,
    AgentType,
    Lane,
    LaneType,
    Scene,
    SceneMap,
    SceneMeta,
)

EGO_TRACK_ID = "AV"

# object_type -> (AgentType, length, width); types not listed are dropped.
AGENT_TYPES: dict[str, tuple[AgentType, float, float]] = {
    "vehicle": (AgentType.CAR, 4.5, 2.0),
    "bus": (AgentType.TRUCK, 12.0, 2.6),
    "pedestrian": (AgentType.PEDESTRIAN, 0.6, 0.6),
    "cyclist": (AgentType.CYCLIST, 2.0, 0.8),
    "motorcyclist": (AgentType.CYCLIST, 2.2, 0.9),
    "riderless_bicycle": (AgentType.CYCLIST, 1.8, 0.6),
    "static": (AgentType.STATIC, 1.0, 1.0),
    "construction": (AgentType.STATIC, 1.0, 1.0),
}

KNOWN_OTHER_TYPES = ("background", "unknown")  # AV2's own types without an agent class
LANE_TYPES = {"VEHICLE": LaneType.VEHICLE, "BIKE": LaneType.BIKE, "BUS": LaneType.BUS}

REQUIRED_COLUMNS = ("track_id", "object_type", "timestep", "position_x", "position_y",
                    "heading", "velocity_x", "velocity_y")
FLOAT_COLUMNS = ("position_x", "position_y", "heading", "velocity_x", "velocity_y")
MAX_STEPS = 100_000


def find_map_file(parquet_path: Path) -> Path:
    """The ``log_map_archive_*.json`` beside a scenario parquet (the one naming the same
    scenario id when there are several)."""
    parquet_path = Path(parquet_path)
    folder = parquet_path.parent
    sid = parquet_path.stem.removeprefix("scenario_")
    exact = folder / f"log_map_archive_{sid}.json"
    if exact.is_file():
        return exact
    found = sorted(p for p in folder.glob("log_map_archive_*.json") if p.is_file())
    if len(found) == 1:
        return found[0]
    if not found:
        raise SceneFormatError("missing map file: no log_map_archive_*.json beside the "
                               "scenario", source=parquet_path, field="map")
    raise SceneFormatError(f"{len(found)} log_map_archive_*.json files beside the scenario "
                           f"and none named log_map_archive_{sid}.json", source=parquet_path,
                           field="map")


def load_av2(parquet_path: str | Path, map_path: str | Path | None = None) -> Scene:
    """Loads one AV2 scenario (parquet + map JSON) as a validated :class:`Scene`.

    Raises :class:`SceneFormatError` naming the file and the column / field on bad input.
    """
    parquet_path = Path(parquet_path)
    cols = _read_columns(parquet_path)
    map_file = find_map_file(parquet_path) if map_path is None else Path(map_path)
    scene_map = load_av2_map(map_file)
    notes: list[str] = []
    agents, ego_index, sid, city = _agents(cols, parquet_path, notes)
    if sid is None:
        sid = parquet_path.stem.removeprefix("scenario_")
    meta = SceneMeta(
        scene_id=str(sid), source="av2", scenario_type="Unlabeled", ability=Ability.NONE,
        description=f"Argoverse 2 log in {city}" if city else "Argoverse 2 log",
        dt=DT, town=city or "", notes=notes,
    )
    return rt.logged_scene(meta, scene_map, agents, ego_index, parquet_path)


# --------------------------------------------------------------------------------------------
# Tracks


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise SceneFormatError("file not found", source=path)
    try:
        table = pq.read_table(path)
    except Exception as err:  # pyarrow raises many types for corrupt files
        raise SceneFormatError(f"not a readable parquet file ({type(err).__name__}: {err})",
                               source=path) from None
    names = set(table.column_names)
    missing = [c for c in REQUIRED_COLUMNS if c not in names]
    if missing:
        raise SceneFormatError(f"missing column(s) {', '.join(missing)}", source=path,
                               field=missing[0])
    if table.num_rows == 0:
        raise SceneFormatError("no rows", source=path, field="track_id")
    out: dict[str, np.ndarray] = {}
    for name in (*REQUIRED_COLUMNS, "scenario_id", "city", "num_timestamps"):
        if name not in names:
            continue
        col = table.column(name)
        t = col.type
        if col.null_count:
            raise SceneFormatError(f"{col.null_count} null value(s)", source=path, field=name)
        if name in ("track_id", "object_type", "scenario_id", "city"):
            ok = pa.types.is_string(t) or pa.types.is_large_string(t) or (
                name == "track_id" and pa.types.is_integer(t))
        elif name in ("timestep", "num_timestamps"):
            ok = pa.types.is_integer(t)
        else:
            ok = pa.types.is_floating(t) or pa.types.is_integer(t)
        if not ok:
            raise SceneFormatError(f"unexpected column type {t}", source=path, field=name)
        arr = col.to_numpy()
        if name in FLOAT_COLUMNS:
            arr = arr.astype(np.float64)
            bad = ~np.isfinite(arr)
            if bad.any():
                raise SceneFormatError(f"non-finite value in row {int(np.argmax(bad))}",
                                       source=path, field=name)
        elif name in ("track_id", "object_type", "scenario_id", "city"):
            arr = np.array([str(v) for v in arr], dtype=object)
        else:
            arr = arr.astype(np.int64)
        out[name] = arr
    return out


def _agents(cols: dict[str, np.ndarray], path: Path, notes: list[str]
            ) -> tuple[AgentTracks, int, str | None, str | None]:
    ts = cols["timestep"]
    if ts.min() < 0:
        raise SceneFormatError(f"negative timestep {int(ts.min())}", source=path,
                               field="timestep")
    S = int(ts.max()) + 1
    if "num_timestamps" in cols:
        n = int(cols["num_timestamps"][0])
        if n < S or n > MAX_STEPS:
            raise SceneFormatError(f"num_timestamps {n} does not cover timestep {S - 1}",
                                   source=path, field="num_timestamps")
        S = n
    if S > MAX_STEPS:
        raise SceneFormatError(f"timestep {S - 1} is implausibly large", source=path,
                               field="timestep")
    track_ids = cols["track_id"]
    order: dict[str, int] = {}
    for t in track_ids:
        order.setdefault(t, len(order))
    if EGO_TRACK_ID not in order:
        raise SceneFormatError(f'no ego track (track_id "{EGO_TRACK_ID}")', source=path,
                               field="track_id")
    row_track = np.array([order[t] for t in track_ids])
    if len(set(zip(row_track.tolist(), ts.tolist(), strict=True))) != len(ts):
        raise SceneFormatError("duplicate rows for one track and timestep", source=path,
                               field="timestep")
    first_row = {}
    for i, k in enumerate(row_track.tolist()):
        first_row.setdefault(k, i)

    ids, types, length, width, rows_of = [], [], [], [], []
    dropped: dict[str, list[str]] = {}
    for tid, k in order.items():
        otype = str(cols["object_type"][first_row[k]]).lower()
        if tid == EGO_TRACK_ID:
            spec = AGENT_TYPES["vehicle"]
        elif otype in AGENT_TYPES:
            spec = AGENT_TYPES[otype]
        else:
            dropped.setdefault(otype, []).append(tid)
            continue
        ids.append(tid)
        types.append(int(spec[0]))
        length.append(spec[1])
        width.append(spec[2])
        rows_of.append(np.flatnonzero(row_track == k))

    A = len(ids)
    try:  # counts first (maple.limits): no (A, S, 5) array beyond them
        check_count("track_id", A, "max_agents")
        check_count("tracks x timesteps", A * S, "max_agent_steps")
    except SceneFormatError as err:
        raise err.with_source(path) from None
    states = np.zeros((A, S, 5))
    valid = np.zeros((A, S), bool)
    for a, rows in enumerate(rows_of):
        steps = ts[rows]
        x = np.zeros(S)
        y = np.zeros(S)
        yaw = np.zeros(S)
        vx = np.zeros(S)
        vy = np.zeros(S)
        x[steps] = cols["position_x"][rows]
        y[steps] = cols["position_y"][rows]
        yaw[steps] = rt.wrap_angle(cols["heading"][rows])
        vx[steps] = cols["velocity_x"][rows]
        vy[steps] = cols["velocity_y"][rows]
        v = np.zeros(S, bool)
        v[steps] = True
        speed = np.where(v, rt.signed_speed(vx, vy, yaw), 0.0)
        states[a, :, 0] = rt.fill_invalid(x, v)
        states[a, :, 1] = rt.fill_invalid(y, v)
        states[a, :, 2] = rt.fill_invalid(yaw, v)
        states[a, :, 3] = speed
        states[a, :, 4] = rt.accel_from_speed(speed, v, DT)
        valid[a] = v
    agents = AgentTracks.build(ids, types, length, width, states, valid)
    sid = str(cols["scenario_id"][0]) if "scenario_id" in cols else None
    city = str(cols["city"][0]) if "city" in cols else None
    notes += rt.dropped_notes(dropped, KNOWN_OTHER_TYPES)
    return agents, ids.index(EGO_TRACK_ID), sid, city


# --------------------------------------------------------------------------------------------
# Map


def _read_map_json(path: Path) -> Any:
    try:
        return read_json(path, allow_gzip=False)
    except SceneFormatError as err:
        if err.reason == FILE_NOT_FOUND:
            raise SceneFormatError("missing map file (not found)", source=path) from None
        raise


def _points(r: FieldReader, v: Any, f: str, min_points: int) -> np.ndarray:
    pts = rt.dedupe_points(r.xy_points(v, f))
    if len(pts) < min_points:
        raise r.fail(f, f"needs at least {min_points} distinct points, got {len(pts)}")
    return pts


def _polygon(pts: np.ndarray) -> np.ndarray:
    if len(pts) > 1 and np.allclose(pts[0], pts[-1]):
        return pts[:-1]
    return pts


def _section(r: FieldReader, d: dict, key: str) -> list[tuple[str, dict]]:
    sec = r.key(d, key)
    items = sec.items() if isinstance(sec, dict) else enumerate(sec) if isinstance(sec, list) \
        else None
    if items is None:
        raise r.fail(key, f"expected an object or a list, got {type(sec).__name__}")
    return [(str(k), r.obj(v, f"{key}[{k}]")) for k, v in items]


def load_av2_map(path: str | Path, *, derive_centerlines: bool = False) -> SceneMap:
    """Reads an AV2 ``log_map_archive_*.json`` (lanes, crosswalks, drivable areas).
    ``derive_centerlines``: the lanes have boundaries only (sensor-dataset maps); centerlines
    come from :func:`maple.geometry.planar.centerline_between`."""
    path = Path(path)
    r = FieldReader(path)
    d = r.obj(_read_map_json(path), "<root>")
    lanes: list[Lane] = []
    for k, ld in _section(r, d, "lane_segments"):
        f = f"lane_segments[{k}]"
        needed = ("id", "left_lane_boundary", "right_lane_boundary", "lane_type",
                  "is_intersection", "successors", "predecessors")
        for key in (*needed, *(() if derive_centerlines else ("centerline",))):
            r.key(ld, key, f)
        lt = r.str(ld["lane_type"], f"{f}.lane_type")
        min_b = 2 if derive_centerlines else 0
        left = _points(r, ld["left_lane_boundary"], f"{f}.left_lane_boundary", min_b)
        right = _points(r, ld["right_lane_boundary"], f"{f}.right_lane_boundary", min_b)
        if derive_centerlines:

            center = centerline_between(left, right)
            if len(center) < 2:
                raise r.fail(f, "boundaries give a centerline of one point")
        else:
            center = _points(r, ld["centerline"], f"{f}.centerline", 2)
        lanes.append(Lane(
            id=r.int(ld["id"], f"{f}.id"),
            centerline=center,
            left_boundary=left,
            right_boundary=right,
            lane_type=LANE_TYPES.get(lt.upper(), LaneType.UNKNOWN),
            successors=r.ints(ld["successors"], f"{f}.successors", skip_null=True),
            predecessors=r.ints(ld["predecessors"], f"{f}.predecessors", skip_null=True),
            left_neighbor=r.opt_int(ld.get("left_neighbor_id"), f"{f}.left_neighbor_id"),
            right_neighbor=r.opt_int(ld.get("right_neighbor_id"), f"{f}.right_neighbor_id"),
            is_intersection=r.bool(ld["is_intersection"], f"{f}.is_intersection"),
        ))
    known = [ln.id for ln in lanes]
    if len(set(known)) != len(known):
        raise r.fail("lane_segments", "duplicate lane ids")
    known_set = set(known)
    for ln in lanes:
        ln.successors = [j for j in dict.fromkeys(ln.successors) if j in known_set]
        ln.predecessors = [j for j in dict.fromkeys(ln.predecessors) if j in known_set]
        if ln.left_neighbor not in known_set:
            ln.left_neighbor = None
        if ln.right_neighbor not in known_set:
            ln.right_neighbor = None

    crosswalks = []
    for k, cd in _section(r, d, "pedestrian_crossings"):
        f = f"pedestrian_crossings[{k}]"
        e1 = _points(r, r.key(cd, "edge1", f), f"{f}.edge1", 2)
        e2 = _points(r, r.key(cd, "edge2", f), f"{f}.edge2", 2)
        crosswalks.append(np.array([e1[0], e1[-1], e2[-1], e2[0]]))

    areas = []
    for k, ad in _section(r, d, "drivable_areas"):
        f = f"drivable_areas[{k}]"
        poly = _polygon(_points(r, r.key(ad, "area_boundary", f), f"{f}.area_boundary", 3))
        if len(poly) < 3:
            raise r.fail(f"{f}.area_boundary", "a polygon needs at least 3 points")
        areas.append(poly)
    return SceneMap(lanes=lanes, drivable_areas=areas, crosswalks=crosswalks)
