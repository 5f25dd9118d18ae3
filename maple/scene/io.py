"""Versioned JSON save / load of :class:`~maple.scene.types.Scene`.

File layout (``schema = "maple.scene"``, ``version = 1``)::

    {"schema": "maple.scene", "version": 1,
     "meta":   {"scene_id", "source", "scenario_type", "ability", "description", "seed", "dt",
                "town", "notes" (optional: an importer's notes)},
     "map":    {"lanes": [{"id", "type", "centerline", "left_boundary", "right_boundary",
                           "successors", "predecessors", "left_neighbor", "right_neighbor",
                           "is_intersection", "speed_limit"}],
                "road_edges", "drivable_areas", "crosswalks": [[[x, y], ...], ...],
                "stop_lines": [{"id", "points", "lane_ids"}],
                "traffic_lights": [{"id", "position", "stop_point", "lane_ids", "states"}],
                "stop_signs": [{"id", "position", "lane_ids"}]},
     "num_steps": S,
     "agents": [{"id", "type", "length", "width", "behavior", "role", "planner",
                 "x", "y", "yaw", "speed", "accel", "valid"}],
     "ego":    {"index", "route_lanes", "route"},
     "commands": [...],
     "goal":   {"polygons", "step_start", "step_end", "lane_ids", "problem_id"} (optional:
               a planning problem's goal region; the ego then has no logged future)}

Enums are stored by name (``"car"``, ``"red"``, ``"lanefollow"``); per-step agent values are
column lists of length S; ``valid`` is a list of 0/1. A path ending in ``.gz`` is gzip-compressed.
Loading checks everything and raises :class:`~maple.errors.SceneFormatError` naming the file
and the field; saving writes a temporary file and renames it. The bounds of
:mod:`maple.limits` hold at load: the file's size after decompression, then the step and agent
counts (before any array is built), then every physical value (:mod:`maple.scene.bounds`).
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np

from maple import fileio
from maple.errors import SceneFormatError
from maple.limits import current as current_limits
from maple.scene.bounds import check_count, check_dt, check_steps
from maple.scene.fields import FieldReader, parse_json, read_json
from maple.scene.types import (
    Ability,
    AgentTracks,
    AgentType,
    Behavior,
    Command,
    GoalRegion,
    Lane,
    LaneType,
    LightState,
    Role,
    Scene,
    SceneMap,
    SceneMeta,
    StopLine,
    StopSign,
    TrafficLight,
    validate_scene,
)

SCHEMA = "maple.scene"
SCHEMA_VERSION = 1


# --------------------------------------------------------------------------------------------
# Encoding


def _name(e: Any) -> str:
    return e.name.lower()


def _pts(a: np.ndarray) -> list:
    return np.asarray(a, dtype=np.float64).tolist()


def scene_to_dict(scene: Scene) -> dict:
    m, ag = scene.map, scene.agents
    return {
        "schema": SCHEMA,
        "version": SCHEMA_VERSION,
        "meta": {
            "scene_id": scene.meta.scene_id,
            "source": scene.meta.source,
            "scenario_type": scene.meta.scenario_type,
            "ability": scene.meta.ability.value,
            "description": scene.meta.description,
            "seed": scene.meta.seed,
            "dt": scene.meta.dt,
            "town": scene.meta.town,
            **({"notes": list(scene.meta.notes)} if scene.meta.notes else {}),
        },
        "map": {
            "lanes": [
                {
                    "id": ln.id,
                    "type": _name(ln.lane_type),
                    "centerline": _pts(ln.centerline),
                    "left_boundary": _pts(ln.left_boundary),
                    "right_boundary": _pts(ln.right_boundary),
                    "successors": list(ln.successors),
                    "predecessors": list(ln.predecessors),
                    "left_neighbor": ln.left_neighbor,
                    "right_neighbor": ln.right_neighbor,
                    "is_intersection": bool(ln.is_intersection),
                    "speed_limit": float(ln.speed_limit),
                }
                for ln in m.lanes
            ],
            "road_edges": [_pts(p) for p in m.road_edges],
            "drivable_areas": [_pts(p) for p in m.drivable_areas],
            "crosswalks": [_pts(p) for p in m.crosswalks],
            "stop_lines": [
                {"id": s.id, "points": _pts(s.points), "lane_ids": list(s.lane_ids)}
                for s in m.stop_lines
            ],
            "traffic_lights": [
                {
                    "id": t.id,
                    "position": _pts(t.position),
                    "stop_point": _pts(t.stop_point),
                    "lane_ids": list(t.lane_ids),
                    "states": [_name(LightState(int(v))) for v in t.states],
                }
                for t in m.traffic_lights
            ],
            "stop_signs": [
                {"id": s.id, "position": _pts(s.position), "lane_ids": list(s.lane_ids)}
                for s in m.stop_signs
            ],
        },
        "num_steps": ag.num_steps,
        "agents": [
            {
                "id": ag.ids[i],
                "type": _name(AgentType(int(ag.types[i]))),
                "length": float(ag.length[i]),
                "width": float(ag.width[i]),
                "behavior": _name(Behavior(int(ag.behavior[i]))),
                "role": _name(Role(int(ag.role[i]))),
                "planner": int(ag.planner[i]),
                "x": ag.states[i, :, 0].tolist(),
                "y": ag.states[i, :, 1].tolist(),
                "yaw": ag.states[i, :, 2].tolist(),
                "speed": ag.states[i, :, 3].tolist(),
                "accel": ag.states[i, :, 4].tolist(),
                "valid": ag.valid[i].astype(np.int8).tolist(),
            }
            for i in range(ag.num_agents)
        ],
        "ego": {
            "index": int(scene.ego_index),
            "route_lanes": list(scene.route_lanes),
            "route": _pts(scene.route),
        },
        "commands": [_name(Command(int(c))) for c in scene.commands],
        **({"goal": {"polygons": [_pts(p) for p in scene.goal.polygons],
                     "step_start": scene.goal.step_start, "step_end": scene.goal.step_end,
                     "lane_ids": list(scene.goal.lane_ids),
                     "problem_id": scene.goal.problem_id}} if scene.goal is not None else {}),
    }


def dumps(scene: Scene) -> str:
    """The scene as canonical JSON text (deterministic: the same scene gives the same bytes)."""
    return json.dumps(scene_to_dict(scene), separators=(",", ":"), allow_nan=False)


def save_scene(scene: Scene, path: str | Path) -> Path:
    """Validates, then writes ``path`` atomically (temporary file + rename)."""
    path = Path(path)
    try:
        validate_scene(scene)
    except SceneFormatError as err:
        raise err.with_source(path) from None
    data = dumps(scene).encode("utf-8")
    if path.suffix == ".gz":
        data = gzip.compress(data, compresslevel=6, mtime=0)
    atomic_write_bytes(path, data)
    return path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (:func:`maple.fileio.atomic_write_bytes`)."""
    fileio.atomic_write_bytes(path, data)


# --------------------------------------------------------------------------------------------
# Decoding: :class:`~maple.scene.fields.FieldReader` names the field on every failure.


def scene_from_dict(d: Any) -> Scene:
    """The validated :class:`Scene` of a parsed scene document (errors name no file)."""
    r = FieldReader()
    d = r.obj(d, "<root>")
    schema = r.key(d, "schema", "")
    if schema != SCHEMA:
        raise r.fail("schema", f"not a MAPLE scene file (schema {schema!r}, expected {SCHEMA!r})")
    version = r.int(r.key(d, "version", ""), "version")
    if version != SCHEMA_VERSION:
        raise r.fail("version", f"unsupported schema version {version} (this build reads "
                          f"{SCHEMA_VERSION})")

    md = r.obj(r.key(d, "meta", ""), "meta")
    ability = r.enum(r.key(md, "ability", "meta"), Ability, "meta.ability", by_value=True)
    seed = r.key(md, "seed", "meta", None)
    meta = SceneMeta(
        scene_id=r.str(r.key(md, "scene_id", "meta"), "meta.scene_id"),
        source=r.str(r.key(md, "source", "meta"), "meta.source"),
        scenario_type=r.str(r.key(md, "scenario_type", "meta"), "meta.scenario_type"),
        ability=ability,
        description=r.str(r.key(md, "description", "meta", ""), "meta.description"),
        seed=r.opt_int(seed, "meta.seed"),
        dt=r.num(r.key(md, "dt", "meta"), "meta.dt"),
        town=r.str(r.key(md, "town", "meta", ""), "meta.town"),
        notes=[r.str(v, f"meta.notes[{k}]")
               for k, v in enumerate(r.list(r.key(md, "notes", "meta", []), "meta.notes"))],
    )

    lim = current_limits()
    check_dt(meta.dt, lim)
    S = r.int(r.key(d, "num_steps", ""), "num_steps")
    check_steps(S, lim)
    # counts first: nothing of size agents x steps is built for a scene beyond the limits
    agents_l = r.list(r.key(d, "agents", ""), "agents")
    check_count("agents", len(agents_l), "max_agents", lim)
    check_count("agents x num_steps", len(agents_l) * S, "max_agent_steps", lim)

    mp = r.obj(r.key(d, "map", ""), "map")
    lanes = []
    for i, ld in enumerate(r.list(r.key(mp, "lanes", "map"), "map.lanes")):
        f = f"map.lanes[{i}]"
        ld = r.obj(ld, f)
        lanes.append(Lane(
            id=r.int(r.key(ld, "id", f), f + ".id"),
            centerline=r.points(r.key(ld, "centerline", f), f + ".centerline", 2),
            left_boundary=r.points(r.key(ld, "left_boundary", f), f + ".left_boundary"),
            right_boundary=r.points(r.key(ld, "right_boundary", f), f + ".right_boundary"),
            lane_type=r.enum(r.key(ld, "type", f), LaneType, f + ".type"),
            successors=r.ints(r.key(ld, "successors", f), f + ".successors"),
            predecessors=r.ints(r.key(ld, "predecessors", f), f + ".predecessors"),
            left_neighbor=r.opt_int(r.key(ld, "left_neighbor", f), f + ".left_neighbor"),
            right_neighbor=r.opt_int(r.key(ld, "right_neighbor", f), f + ".right_neighbor"),
            is_intersection=r.bool(r.key(ld, "is_intersection", f), f + ".is_intersection"),
            speed_limit=r.num(r.key(ld, "speed_limit", f), f + ".speed_limit"),
        ))

    def polys(name: str, min_points: int) -> list[np.ndarray]:
        items = r.list(r.key(mp, name, "map"), f"map.{name}")
        return [r.points(p, f"map.{name}[{i}]", min_points) for i, p in enumerate(items)]

    stop_lines = []
    for i, sd in enumerate(r.list(r.key(mp, "stop_lines", "map"), "map.stop_lines")):
        f = f"map.stop_lines[{i}]"
        sd = r.obj(sd, f)
        stop_lines.append(StopLine(
            id=r.int(r.key(sd, "id", f), f + ".id"),
            points=r.points(r.key(sd, "points", f), f + ".points", exact=2),
            lane_ids=r.ints(r.key(sd, "lane_ids", f), f + ".lane_ids"),
        ))
    lights = []
    for i, td in enumerate(r.list(r.key(mp, "traffic_lights", "map"), "map.traffic_lights")):
        f = f"map.traffic_lights[{i}]"
        td = r.obj(td, f)
        st = r.list(r.key(td, "states", f), f + ".states", S, "per-step states (num_steps)")
        lights.append(TrafficLight(
            id=r.int(r.key(td, "id", f), f + ".id"),
            position=r.point(r.key(td, "position", f), f + ".position"),
            stop_point=r.point(r.key(td, "stop_point", f), f + ".stop_point"),
            lane_ids=r.ints(r.key(td, "lane_ids", f), f + ".lane_ids"),
            states=np.array([int(r.enum(v, LightState, f"{f}.states[{k}]"))
                             for k, v in enumerate(st)], dtype=np.int8),
        ))
    signs = []
    for i, sd in enumerate(r.list(r.key(mp, "stop_signs", "map"), "map.stop_signs")):
        f = f"map.stop_signs[{i}]"
        sd = r.obj(sd, f)
        signs.append(StopSign(
            id=r.int(r.key(sd, "id", f), f + ".id"),
            position=r.point(r.key(sd, "position", f), f + ".position"),
            lane_ids=r.ints(r.key(sd, "lane_ids", f), f + ".lane_ids"),
        ))
    scene_map = SceneMap(
        lanes=lanes,
        road_edges=polys("road_edges", 2),
        drivable_areas=polys("drivable_areas", 3),
        crosswalks=polys("crosswalks", 3),
        stop_lines=stop_lines,
        traffic_lights=lights,
        stop_signs=signs,
    )

    A = len(agents_l)
    ids, types, length, width, beh, role, planner = [], [], [], [], [], [], []
    states = np.zeros((A, S, 5))
    valid = np.zeros((A, S), bool)
    for i, ad in enumerate(agents_l):
        f = f"agents[{i}]"
        ad = r.obj(ad, f)
        ids.append(r.str(r.key(ad, "id", f), f + ".id"))
        types.append(int(r.enum(r.key(ad, "type", f), AgentType, f + ".type")))
        length.append(r.num(r.key(ad, "length", f), f + ".length"))
        width.append(r.num(r.key(ad, "width", f), f + ".width"))
        beh.append(int(r.enum(r.key(ad, "behavior", f), Behavior, f + ".behavior")))
        role.append(int(r.enum(r.key(ad, "role", f, "auto"), Role, f + ".role")))
        planner.append(r.int(r.key(ad, "planner", f, -1), f + ".planner"))
        for k, name in enumerate(("x", "y", "yaw", "speed", "accel")):
            states[i, :, k] = r.nums(r.key(ad, name, f), f"{f}.{name}", S)
        vl = r.list(r.key(ad, "valid", f), f + ".valid", S, "values (num_steps)")
        for k, v in enumerate(vl):
            if v not in (0, 1) or isinstance(v, float):
                raise r.fail(f"{f}.valid[{k}]", f"expected 0 or 1, got {v!r}")
        valid[i] = np.asarray(vl, dtype=bool)
    if any(not (-1 <= p < 2**15) for p in planner):
        raise r.fail("agents.planner", "planner override must be -1 or a small non-negative index")
    agents = AgentTracks.build(ids, types, length, width, states, valid, beh, role, planner)

    ed = r.obj(r.key(d, "ego", ""), "ego")
    cmds = r.list(r.key(d, "commands", ""), "commands", S, "per-step commands (num_steps)")
    scene = Scene(
        meta=meta,
        map=scene_map,
        agents=agents,
        ego_index=r.int(r.key(ed, "index", "ego"), "ego.index"),
        route_lanes=r.ints(r.key(ed, "route_lanes", "ego"), "ego.route_lanes"),
        route=r.points(r.key(ed, "route", "ego"), "ego.route"),
        commands=np.array([int(r.enum(c, Command, f"commands[{k}]"))
                           for k, c in enumerate(cmds)], dtype=np.int8),
        goal=_goal(r, d["goal"]) if d.get("goal") is not None else None,
    )
    validate_scene(scene)
    return scene


def _goal(r: FieldReader, gd: Any) -> GoalRegion:
    gd = r.obj(gd, "goal")
    polys = r.list(r.key(gd, "polygons", "goal"), "goal.polygons")
    return GoalRegion(
        polygons=[r.points(p, f"goal.polygons[{k}]") for k, p in enumerate(polys)],
        step_start=r.int(r.key(gd, "step_start", "goal"), "goal.step_start"),
        step_end=r.int(r.key(gd, "step_end", "goal"), "goal.step_end"),
        lane_ids=r.ints(r.key(gd, "lane_ids", "goal", []), "goal.lane_ids"),
        problem_id=r.opt_int(gd.get("problem_id"), "goal.problem_id"))


def _decode(d: Any, source: str | Path) -> Scene:
    try:
        return scene_from_dict(d)
    except SceneFormatError as err:
        raise err.with_source(source) from None


def loads(text: str | bytes, source: str | Path = "<string>") -> Scene:
    """Parses scene JSON text; errors name ``source``."""
    return _decode(parse_json(text, source), source)


def load_scene(path: str | Path) -> Scene:
    """Reads a scene written by :func:`save_scene` (``.json`` or ``.json.gz``). A raw file of a
    real-data format (WOMD / GPUDrive JSON, Argoverse 2, CommonRoad) is refused with the import
    command that turns it into a scene."""
    path = Path(path)
    hint = _raw_format_hint(path)
    if hint:
        raise SceneFormatError(hint, source=path)
    data = read_json(path)
    try:
        return _decode(data, path)
    except SceneFormatError:
        hint = _raw_format_hint(path, data)
        if hint:
            raise SceneFormatError(hint, source=path) from None
        raise


RAW_FORMATS = {
    "womd": "a Waymo Open Motion scene (GPUDrive JSON)",
    "av2": "an Argoverse 2 motion-forecasting scenario",
    "av2-map": "an Argoverse 2 map (log_map_archive_*.json)",
    "av2-sensor": "an Argoverse 2 sensor log",
    "commonroad": "a CommonRoad scenario",
}


def sniff_raw_format(path: str | Path, data: Any = None) -> str | None:
    """Which real-data format ``path`` looks like (a key of :data:`RAW_FORMATS`), or None.
    ``data``: its parsed JSON when already read. Cheap checks only: names and top-level keys."""
    path = Path(path)
    name = path.name
    if path.is_dir():
        if (path / "annotations_with_ego.feather").exists():
            return "av2-sensor"
        if any(path.glob("scenario_*.parquet")):
            return "av2"
        return None
    if name.endswith(".parquet"):
        return "av2"
    if name.endswith(".feather"):
        return "av2-sensor"
    if name.endswith(".xml"):
        try:
            with open(path, "rb") as f:
                head = f.read(4096)
        except OSError:
            return None
        return "commonroad" if b"<commonRoad" in head else None
    if isinstance(data, dict):
        if {"objects", "roads"} <= data.keys():
            return "womd"
        if "lane_segments" in data and ("drivable_areas" in data
                                        or "pedestrian_crossings" in data):
            return "av2-map"
    return None


def no_scene_files_error(path: str | Path) -> SceneFormatError:
    """The error for a folder without scene files: names the import command when the folder
    looks like raw real data."""
    return SceneFormatError(_raw_format_hint(Path(path))
                            or "no scene files (*.json, *.json.gz) found", source=path)


def _raw_format_hint(path: Path, data: Any = None) -> str | None:
    fmt = sniff_raw_format(path, data)
    if fmt is None:
        return None
    what = RAW_FORMATS[fmt]
    if fmt == "av2-map":
        return (f"this looks like {what}, not a MAPLE scene: import its scenario with "
                "`maple scenes import --format av2 SCENARIO_FOLDER --out DIR`")
    target = "LOG_FOLDER" if fmt == "av2-sensor" else "FILE"
    return (f"this looks like {what}, not a MAPLE scene: import it with `maple scenes import "
            f"--format {fmt} {target} --out DIR`")


def is_scene_file_name(name: str) -> bool:
    """Whether a file called ``name`` can be a scene: ``*.json`` / ``*.json.gz``, not hidden,
    not the ``summary.json`` that ``maple scenes generate`` / ``import`` write beside them."""
    return (name.endswith((".json", ".json.gz")) and not name.startswith(".")
            and name not in ("summary.json", "summary.json.gz"))


def scene_files(path: str | Path, *, recursive: bool = False) -> list[Path]:
    """Scene files at ``path``: the file itself, or the scene files in a folder (and its
    subfolders with ``recursive``), sorted."""
    path = Path(path)
    if path.is_dir():
        found = path.rglob("*") if recursive else path.iterdir()
        return sorted(p for p in found if p.is_file() and is_scene_file_name(p.name)
                      and not any(part.startswith(".") for part in p.relative_to(path).parts))
    if not path.exists():
        raise SceneFormatError("no such file or directory", source=path)
    return [path]
