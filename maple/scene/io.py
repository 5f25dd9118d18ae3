"""Versioned JSON save / load of :class:`~maple.scene.types.Scene`.

File layout (``schema = "maple.scene"``, ``version = 1``)::

    {"schema": "maple.scene", "version": 1,
     "meta":   {"scene_id", "source", "scenario_type", "ability", "description", "seed", "dt",
                "town"},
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
     "commands": [...]}

Enums are stored by name (``"car"``, ``"red"``, ``"lanefollow"``); per-step agent values are
column lists of length S; ``valid`` is a list of 0/1. A path ending in ``.gz`` is gzip-compressed.
Loading checks everything and raises :class:`~maple.errors.SceneFormatError` naming the file
and the field; saving writes a temporary file and renames it.
"""

from __future__ import annotations

import gzip
import json
import math
import os
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import SceneFormatError
from maple.scene.types import (
    Ability,
    AgentTracks,
    AgentType,
    Behavior,
    Command,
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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# --------------------------------------------------------------------------------------------
# Decoding: a small strict reader that names the field on every failure.


class _Reader:
    def __init__(self) -> None:
        pass

    @staticmethod
    def fail(fieldname: str, reason: str):
        raise SceneFormatError(reason, field=fieldname)

    def obj(self, v: Any, f: str) -> dict:
        if not isinstance(v, dict):
            self.fail(f, f"expected an object, got {type(v).__name__}")
        return v

    def key(self, d: dict, k: str, f: str, default: Any = ...) -> Any:
        if k not in d:
            if default is ...:
                self.fail(f"{f}.{k}" if f else k, "missing")
            return default
        return d[k]

    def list(self, v: Any, f: str) -> list:
        if not isinstance(v, list):
            self.fail(f, f"expected a list, got {type(v).__name__}")
        return v

    def str(self, v: Any, f: str) -> str:
        if not isinstance(v, str):
            self.fail(f, f"expected a string, got {type(v).__name__}")
        return v

    def int(self, v: Any, f: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(f, f"expected an integer, got {type(v).__name__}")
        if abs(v) > 2**62:
            self.fail(f, f"integer {v} out of range")
        return v

    def opt_int(self, v: Any, f: str) -> int | None:
        return None if v is None else self.int(v, f)

    def bool(self, v: Any, f: str) -> bool:
        if not isinstance(v, bool):
            self.fail(f, f"expected true/false, got {type(v).__name__}")
        return v

    def num(self, v: Any, f: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(f, f"expected a number, got {type(v).__name__}")
        try:
            x = float(v)
        except OverflowError:
            self.fail(f, f"number {v} out of range")
        if not math.isfinite(x):
            self.fail(f, f"non-finite value {v}")
        return x

    def nums(self, v: Any, f: str, n: int | None = None) -> np.ndarray:
        v = self.list(v, f)
        if n is not None and len(v) != n:
            self.fail(f, f"expected {n} values, got {len(v)}")
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                self.fail(f"{f}[{i}]", f"expected a number, got {type(x).__name__}")
        try:
            arr = np.asarray(v, dtype=np.float64).reshape(len(v))
        except (OverflowError, ValueError) as err:
            self.fail(f, f"bad numbers ({err})")
        if not np.all(np.isfinite(arr)):
            i = int(np.argwhere(~np.isfinite(arr))[0][0])
            self.fail(f"{f}[{i}]", "non-finite value")
        return arr

    def points(self, v: Any, f: str, min_points: int = 0, exact: int | None = None) -> np.ndarray:
        v = self.list(v, f)
        if exact is not None and len(v) != exact:
            self.fail(f, f"expected {exact} points, got {len(v)}")
        if len(v) < min_points:
            self.fail(f, f"needs at least {min_points} points, got {len(v)}")
        out = np.zeros((len(v), 2), dtype=np.float64)
        for i, p in enumerate(v):
            out[i] = self.nums(p, f"{f}[{i}]", 2)
        return out

    def point(self, v: Any, f: str) -> np.ndarray:
        return self.nums(v, f, 2)

    def enum(self, v: Any, cls, f: str):
        s = self.str(v, f)
        try:
            return cls[s.upper()]
        except KeyError:
            allowed = ", ".join(e.name.lower() for e in cls)
            self.fail(f, f"unknown value {s!r} (allowed: {allowed})")

    def ints(self, v: Any, f: str) -> list[int]:
        return [self.int(x, f"{f}[{i}]") for i, x in enumerate(self.list(v, f))]


def scene_from_dict(d: Any) -> Scene:
    r = _Reader()
    d = r.obj(d, "<root>")
    schema = r.key(d, "schema", "")
    if schema != SCHEMA:
        r.fail("schema", f"not a MAPLE scene file (schema {schema!r}, expected {SCHEMA!r})")
    version = r.int(r.key(d, "version", ""), "version")
    if version != SCHEMA_VERSION:
        r.fail("version", f"unsupported schema version {version} (this build reads "
                          f"{SCHEMA_VERSION})")

    md = r.obj(r.key(d, "meta", ""), "meta")
    ability_s = r.str(r.key(md, "ability", "meta"), "meta.ability")
    try:
        ability = Ability(ability_s)
    except ValueError:
        r.fail("meta.ability", f"unknown value {ability_s!r} (allowed: "
                               f"{', '.join(a.value for a in Ability)})")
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
    )

    S = r.int(r.key(d, "num_steps", ""), "num_steps")
    if S < 1 or S > 1_000_000:
        r.fail("num_steps", f"must be between 1 and 1e6, got {S}")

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
        st = r.list(r.key(td, "states", f), f + ".states")
        if len(st) != S:
            r.fail(f + ".states", f"expected {S} per-step states (num_steps), got {len(st)}")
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

    agents_l = r.list(r.key(d, "agents", ""), "agents")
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
        vl = r.list(r.key(ad, "valid", f), f + ".valid")
        if len(vl) != S:
            r.fail(f + ".valid", f"expected {S} values (num_steps), got {len(vl)}")
        for k, v in enumerate(vl):
            if v not in (0, 1) or isinstance(v, float):
                r.fail(f"{f}.valid[{k}]", f"expected 0 or 1, got {v!r}")
        valid[i] = np.asarray(vl, dtype=bool)
    if any(not (-1 <= p < 2**15) for p in planner):
        r.fail("agents.planner", "planner override must be -1 or a small non-negative index")
    agents = AgentTracks.build(ids, types, length, width, states, valid, beh, role, planner)

    ed = r.obj(r.key(d, "ego", ""), "ego")
    cmds = r.list(r.key(d, "commands", ""), "commands")
    if len(cmds) != S:
        r.fail("commands", f"expected {S} per-step commands (num_steps), got {len(cmds)}")
    scene = Scene(
        meta=meta,
        map=scene_map,
        agents=agents,
        ego_index=r.int(r.key(ed, "index", "ego"), "ego.index"),
        route_lanes=r.ints(r.key(ed, "route_lanes", "ego"), "ego.route_lanes"),
        route=r.points(r.key(ed, "route", "ego"), "ego.route"),
        commands=np.array([int(r.enum(c, Command, f"commands[{k}]"))
                           for k, c in enumerate(cmds)], dtype=np.int8),
    )
    validate_scene(scene)
    return scene


def loads(text: str | bytes, source: str | Path = "<string>") -> Scene:
    """Parses scene JSON text; errors name ``source``."""
    try:
        d = json.loads(text, parse_constant=_reject_constant)
    except SceneFormatError as err:
        raise err.with_source(source) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SceneFormatError(f"not valid JSON ({err})", source=source) from None
    except RecursionError:
        raise SceneFormatError("JSON nested too deeply", source=source) from None
    try:
        return scene_from_dict(d)
    except SceneFormatError as err:
        raise err.with_source(source) from None


def _reject_constant(name: str):
    raise SceneFormatError(f"non-finite number {name} is not allowed", field="<json>")


def load_scene(path: str | Path) -> Scene:
    """Reads a scene written by :func:`save_scene` (``.json`` or ``.json.gz``)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise SceneFormatError("file not found", source=path) from None
    except IsADirectoryError:
        raise SceneFormatError("is a directory, expected a scene file", source=path) from None
    except OSError as err:
        raise SceneFormatError(f"cannot read ({err.strerror})", source=path) from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as err:
            raise SceneFormatError(f"corrupt or truncated gzip data ({err})", source=path) from None
    return loads(raw, source=path)


def scene_files(path: str | Path) -> list[Path]:
    """Scene files at ``path``: the file itself, or ``*.json`` / ``*.json.gz`` in a folder."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir()
                       if p.is_file() and (p.name.endswith(".json") or p.name.endswith(".json.gz"))
                       and not p.name.startswith("."))
        return [p for p in files if p.name != "summary.json"]
    if not path.exists():
        raise SceneFormatError("no such file or directory", source=path)
    return [path]
