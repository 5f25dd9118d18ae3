"""Bench2Drive clip annotations -> :class:`~maple.scene.types.Scene`.

Input: a clip folder holding ``anno/00000.json.gz``, ``anno/00001.json.gz``, ... (one gzip JSON
per frame at 10 Hz; plain ``.json`` frames are read too). Frame numbers must be consecutive.

Frames (CARLA, left-handed, converted to our right-handed frame by flipping y and the sign of
every yaw; positions in metres, rotations ``[pitch, roll, yaw]`` in degrees):

- ego: ``x``, ``y``, ``speed`` and ``theta``, the IMU compass in radians (0 = north = CARLA -y,
  clockwise), so our yaw is ``pi/2 - theta``. Where ``theta`` is NaN or null (the compass gives
  NaN on some first frames) the ego box's ``rotation`` yaw is used. Size from the ego box
  (``bounding_boxes[0]``, class ``ego_vehicle``) ``extent`` (half sizes).
- ``command_near``: CARLA ``RoadOption`` (1 LEFT .. 6 CHANGELANERIGHT); -1 (VOID) becomes
  LANEFOLLOW.
- vehicles (class ``vehicle``): ``state == "dynamic"``: position ``location``, yaw from
  ``rotation``, speed ``speed`` (CARLA's signed forward speed), length / width from ``extent``.
  ``state == "static"`` (parked props): position ``center`` (``location`` / ``rotation`` of a
  prop mesh are not its box) and size from ``extent``, taken as length = the longer side (a
  level box's axes may be swapped); yaw from ``rotation``; speed 0. Type from ``base_type`` /
  ``type_id`` (mesh path for props): bicycles and motorbikes -> cyclist, trucks, buses and
  anything longer than 7 m -> truck, the rest -> car.
- walkers (class ``walker``): position ``location``, yaw ``rotation``; their ``speed`` is always
  0 in the annotations, so speed is derived from positions (finite differences across
  consecutive valid frames, signed by the heading).
- traffic lights (class ``traffic_light``) -> :class:`TrafficLight`: position ``location``,
  stop point ``trigger_volume_location`` (else ``location``), per-frame ``state`` (0 red,
  1 yellow, 2 green, 3 off / 4 unknown -> UNKNOWN), UNKNOWN in frames where the light is not
  annotated. ``affects_ego`` has no field in the scene and is not kept.
- traffic signs (class ``traffic_sign``) whose ``type_id`` names a stop sign (``traffic.stop``)
  -> :class:`StopSign` at ``location``. Other signs are dropped.

Agents appear and disappear between frames: a step is valid where the agent is annotated.
Acceleration is the central difference of speed across valid consecutive steps (0 at edges).

What is *not* available: the annotations carry no map. No lane graph is invented: the scene has
no lanes, boundaries, crosswalks or drivable areas, lights and stop signs have no lane ids, and
``route_lanes`` is empty. The route polyline is the ego's driven path (thinned).
The clip folder name ``<Scenario>_<Town>_Route<N>_Weather<M>`` gives the scenario type, town
and ability group (Bench2Drive's ``tools/ability_benchmark.py``; the first group listing it).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maple.data import route as rt
from maple.errors import SceneFormatError
from maple.scene.fields import FieldReader, read_json
from maple.scene.types import (
    DT,
    Ability,
    AgentTracks,
    AgentType,
    Command,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopSign,
    TrafficLight,
    validate_scene,
)

TRUCK_LENGTH = 7.0  # m
CYCLE_WORDS = ("bicycle", "bike", "motorcycle", "crossbike", "century", "omafiets", "ninja",
               "vespa", "yamaha", "harley", "low_rider")
TRUCK_WORDS = ("truck", "bus", "firetruck", "sprinter", "carlacola", "european_hgv")
LIGHT_STATES = {0: LightState.RED, 1: LightState.YELLOW, 2: LightState.GREEN,
                3: LightState.UNKNOWN, 4: LightState.UNKNOWN}
LIGHT_NAMES = {"red": 0, "yellow": 1, "green": 2, "off": 3, "unknown": 4}
VOID_COMMAND = -1

# Bench2Drive ability groups, in the order used to pick one group for a scenario.
ABILITY_SCENARIOS: dict[Ability, tuple[str, ...]] = {
    Ability.OVERTAKING: (
        "Accident", "AccidentTwoWays", "ConstructionObstacle", "ConstructionObstacleTwoWays",
        "HazardAtSideLaneTwoWays", "HazardAtSideLane", "ParkedObstacleTwoWays",
        "ParkedObstacle", "VehicleOpenDoorTwoWays"),
    Ability.MERGING: (
        "CrossingBicycleFlow", "EnterActorFlow", "HighwayExit", "InterurbanActorFlow",
        "HighwayCutIn", "InterurbanAdvancedActorFlow", "MergerIntoSlowTrafficV2",
        "MergerIntoSlowTraffic", "MergeIntoSlowTraffic", "NonSignalizedJunctionLeftTurn",
        "NonSignalizedJunctionRightTurn", "NonSignalizedJunctionLeftTurnEnterFlow",
        "ParkingExit", "SequentialLaneChange", "SignalizedJunctionLeftTurn",
        "SignalizedJunctionRightTurn", "SignalizedJunctionLeftTurnEnterFlow"),
    Ability.EMERGENCY_BRAKE: (
        "BlockedIntersection", "DynamicObjectCrossing", "HardBreakRoute",
        "OppositeVehicleTakingPriority", "OppositeVehicleRunningRedLight", "ParkingCutIn",
        "PedestrianCrossing", "ParkingCrossingPedestrian", "StaticCutIn",
        "VehicleTurningRoute", "VehicleTurningRoutePedestrian", "ControlLoss"),
    Ability.GIVE_WAY: ("InvadingTurn", "YieldToEmergencyVehicle"),
    Ability.TRAFFIC_SIGNS: (
        "T_Junction", "VanillaNonSignalizedTurn", "VanillaSignalizedTurnEncounterGreenLight",
        "VanillaSignalizedTurnEncounterRedLight", "VanillaNonSignalizedTurnEncounterStopsign"),
}
CLIP_NAME = re.compile(r"^(?P<scenario>[A-Za-z_]+?)_(?P<town>Town\w+?)_Route\d+_Weather\d+$")


def ability_of(scenario: str) -> Ability:
    """The Bench2Drive ability group of a scenario name (NONE when unknown)."""
    for ability, names in ABILITY_SCENARIOS.items():
        if scenario in names:
            return ability
    return Ability.NONE


def anno_files(clip: str | Path) -> list[Path]:
    """The clip's frame files in order; :class:`SceneFormatError` if absent or not consecutive."""
    clip = Path(clip)
    anno = clip / "anno"
    if not anno.is_dir():
        raise SceneFormatError("not a Bench2Drive clip: no anno/ folder", source=clip)
    frames: dict[int, Path] = {}
    for p in anno.iterdir():
        stem = p.name.removesuffix(".gz").removesuffix(".json")
        if p.is_file() and p.name.endswith((".json.gz", ".json")) and stem.isdigit():
            if int(stem) in frames:
                raise SceneFormatError(f"frame {int(stem)} is present twice", source=p)
            frames[int(stem)] = p
    if not frames:
        raise SceneFormatError("no NNNNN.json.gz frames in anno/", source=anno)
    first, last = min(frames), max(frames)
    for k in range(first, last + 1):
        if k not in frames:
            raise SceneFormatError(f"frame {k:05d} is missing (frames {first}..{last})",
                                   source=anno)
    return [frames[k] for k in range(first, last + 1)]


def read_frame(path: Path) -> dict:
    """One parsed frame (gzip JSON, or plain JSON); :class:`SceneFormatError` on bad data.

    NaN is allowed here (CARLA writes it for ``theta``); the fields that need finite numbers
    are checked when read.
    """
    return FieldReader(path).obj(read_json(path, allow_nan=True), "<root>")


@dataclass
class _Track:
    kind: str  # "ego" | "vehicle" | "walker"
    type: AgentType
    length: float
    width: float
    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    valid: np.ndarray


@dataclass
class _Light:
    position: np.ndarray
    stop_point: np.ndarray
    states: np.ndarray


@dataclass
class _Clip:
    tracks: dict[str, _Track] = field(default_factory=dict)
    lights: dict[int, _Light] = field(default_factory=dict)
    signs: dict[int, np.ndarray] = field(default_factory=dict)
    commands: list[int] = field(default_factory=list)


def _flip(p: np.ndarray) -> np.ndarray:
    return np.array([p[0], -p[1]])


def _yaw(rotation_deg: np.ndarray) -> float:
    return float(rt.wrap_angle(-np.deg2rad(rotation_deg[2])))


def _vehicle_type(box: dict, length: float) -> AgentType:
    text = f"{box.get('base_type', '')} {box.get('type_id', '')}".lower()
    if any(w in text for w in CYCLE_WORDS):
        return AgentType.CYCLIST
    if any(w in text for w in TRUCK_WORDS) or length > TRUCK_LENGTH:
        return AgentType.TRUCK
    return AgentType.CAR


def load_bench2drive(clip: str | Path) -> Scene:
    """Loads one Bench2Drive clip folder as a validated :class:`Scene`.

    Raises :class:`SceneFormatError` naming the frame file and the field on bad input.
    """
    clip = Path(clip)
    files = anno_files(clip)
    S = len(files)
    c = _Clip()
    ego_id = None
    for s, path in enumerate(files):
        ego_id = _read_into(c, read_frame(path), FieldReader(path), s, S, ego_id)
    agents, ego_index = _agents(c, ego_id)
    ego = agents.states[ego_index]
    route = rt.thin_polyline(ego[agents.valid[ego_index], 0:2])
    lights = [TrafficLight(id=k, position=v.position, stop_point=v.stop_point, lane_ids=[],
                           states=v.states) for k, v in c.lights.items()]
    signs = [StopSign(id=k, position=p) for k, p in c.signs.items()]
    m = CLIP_NAME.match(clip.name)
    scenario = m.group("scenario") if m else "Unlabeled"
    town = m.group("town") if m else ""
    desc = f"Bench2Drive {scenario} clip" + (f" in {town}" if town else "") if m else \
        f"Bench2Drive clip {clip.name}"
    scene = Scene(
        meta=SceneMeta(scene_id=clip.name, source="bench2drive", scenario_type=scenario,
                       ability=ability_of(scenario), description=desc, dt=DT, town=town),
        map=SceneMap(traffic_lights=lights, stop_signs=signs),
        agents=agents,
        ego_index=ego_index,
        route_lanes=[],
        route=route,
        commands=np.array(c.commands, dtype=np.int8),
    )
    try:
        validate_scene(scene)
    except SceneFormatError as err:
        raise err.with_source(clip) from None
    return scene


def _vec(r: FieldReader, v: Any, f: str) -> np.ndarray:
    """The first three numbers of a CARLA vector (location, rotation, extent)."""
    return r.nums(v, f, 3, at_least=True)


def _new_track(kind: str, atype: AgentType, length: float, width: float, S: int) -> _Track:
    return _Track(kind=kind, type=atype, length=length, width=width, xy=np.zeros((S, 2)),
                  yaw=np.zeros(S), speed=np.zeros(S), valid=np.zeros(S, bool))


def _size(r: FieldReader, box: dict, f: str, longer_is_length: bool) -> tuple[float, float]:
    ext = _vec(r, r.key(box, "extent", f), f + ".extent")
    if ext[0] <= 0 or ext[1] <= 0:
        raise r.fail(f + ".extent", f"half sizes must be positive, got {ext.tolist()}")
    if longer_is_length:
        return 2.0 * float(max(ext[0], ext[1])), 2.0 * float(min(ext[0], ext[1]))
    return 2.0 * float(ext[0]), 2.0 * float(ext[1])


def _read_into(c: _Clip, d: dict, r: FieldReader, s: int, S: int, ego_id: str | None) -> str:
    boxes = r.key(d, "bounding_boxes")
    if not isinstance(boxes, list) or not boxes or not isinstance(boxes[0], dict):
        raise r.fail("bounding_boxes", "expected a list whose element 0 is the ego box")
    eb = boxes[0]
    if eb.get("class") != "ego_vehicle":
        raise r.fail("bounding_boxes[0].class",
                     f"element 0 must be the ego ('ego_vehicle'), got {eb.get('class')!r}")
    eid = r.ident(r.key(eb, "id", "bounding_boxes[0]"), "bounding_boxes[0].id")
    if ego_id is not None and eid != ego_id:
        raise r.fail("bounding_boxes[0].id", f"ego id changed from {ego_id} to {eid}")
    # ego
    if eid not in c.tracks:
        ln, wd = _size(r, eb, "bounding_boxes[0]", False)
        c.tracks[eid] = _new_track("ego", AgentType.CAR, ln, wd, S)
    t = c.tracks[eid]
    t.xy[s] = _flip(np.array([r.num(r.key(d, "x"), "x"), r.num(r.key(d, "y"), "y")]))
    theta = r.key(d, "theta")
    if theta is None or (isinstance(theta, float) and math.isnan(theta)):
        rot = _vec(r, r.key(eb, "rotation", "bounding_boxes[0]"), "bounding_boxes[0].rotation")
        t.yaw[s] = _yaw(rot)
    else:
        t.yaw[s] = float(rt.wrap_angle(np.pi / 2 - r.num(theta, "theta")))
    t.speed[s] = r.num(r.key(d, "speed"), "speed")
    t.valid[s] = True
    cmd = r.key(d, "command_near")
    if isinstance(cmd, bool) or not isinstance(cmd, int) or \
            (cmd != VOID_COMMAND and cmd not in {int(x) for x in Command}):
        raise r.fail("command_near", f"expected a RoadOption value (-1, 1..6), got {cmd!r}")
    c.commands.append(int(Command.LANEFOLLOW) if cmd == VOID_COMMAND else cmd)

    for i, box in enumerate(boxes[1:], start=1):
        f = f"bounding_boxes[{i}]"
        if not isinstance(box, dict):
            raise r.fail(f, f"expected an object, got {type(box).__name__}")
        cls = r.key(box, "class", f)
        if cls in ("vehicle", "walker"):
            _read_agent(c, box, r, f, s, S, eid, cls)
        elif cls == "traffic_light":
            lid = r.int_id(r.key(box, "id", f), f + ".id")
            state = r.key(box, "state", f)
            if isinstance(state, str) and state.lower() in LIGHT_NAMES:
                state = LIGHT_NAMES[state.lower()]
            if isinstance(state, bool) or not isinstance(state, int) or \
                    state not in LIGHT_STATES:
                raise r.fail(f + ".state", f"expected 0 red, 1 yellow, 2 green (3 off, 4 "
                             f"unknown), got {state!r}")
            if lid not in c.lights:
                pos = _flip(_vec(r, r.key(box, "location", f), f + ".location"))
                tv = box.get("trigger_volume_location")
                stop = pos if tv is None else _flip(_vec(r, tv, f + ".trigger_volume_location"))
                c.lights[lid] = _Light(pos, stop, np.full(S, int(LightState.UNKNOWN), np.int8))
            c.lights[lid].states[s] = int(LIGHT_STATES[state])
        elif cls == "traffic_sign":
            type_id = str(box.get("type_id", "")).lower()
            if "stop" in type_id:
                sid = r.int_id(r.key(box, "id", f), f + ".id")
                if sid not in c.signs:
                    c.signs[sid] = _flip(_vec(r, r.key(box, "location", f), f + ".location"))
        elif cls == "ego_vehicle":
            raise r.fail(f + ".class", "a second ego_vehicle box")
        # other classes (if any) carry nothing the scene can hold
    return eid


def _read_agent(c: _Clip, box: dict, r: FieldReader, f: str, s: int, S: int, ego_id: str,
                cls: str) -> None:
    aid = r.ident(r.key(box, "id", f), f + ".id")
    if aid == ego_id:
        return  # the ego, listed again
    static = cls == "vehicle" and r.key(box, "state", f) == "static"
    if cls == "vehicle" and not static and box.get("state") != "dynamic":
        raise r.fail(f + ".state", f"expected 'dynamic' or 'static', got {box.get('state')!r}")
    if aid not in c.tracks:
        ln, wd = _size(r, box, f, static)
        atype = _vehicle_type(box, ln) if cls == "vehicle" else AgentType.PEDESTRIAN
        c.tracks[aid] = _new_track(cls, atype, ln, wd, S)
    t = c.tracks[aid]
    if t.kind != cls:
        raise r.fail(f + ".class", f"actor {aid} changed class from {t.kind} to {cls}")
    if t.valid[s]:
        raise r.fail(f + ".id", f"actor {aid} appears twice in one frame")
    where = "center" if static else "location"
    t.xy[s] = _flip(_vec(r, r.key(box, where, f), f"{f}.{where}"))
    t.yaw[s] = _yaw(_vec(r, r.key(box, "rotation", f), f + ".rotation"))
    if cls == "vehicle" and not static:
        t.speed[s] = r.num(r.key(box, "speed", f), f + ".speed")
    t.valid[s] = True


def _agents(c: _Clip, ego_id: str | None) -> tuple[AgentTracks, int]:
    ids, types, length, width, states, valids = [], [], [], [], [], []
    for aid, t in c.tracks.items():
        if t.kind == "walker":
            vel = rt.velocity_from_positions(t.xy, t.valid, DT)
            speed = np.where(t.valid, rt.signed_speed(vel[:, 0], vel[:, 1], t.yaw), 0.0)
        else:
            speed = np.where(t.valid, t.speed, 0.0)
        st = np.zeros((len(t.valid), 5))
        st[:, 0] = rt.fill_invalid(t.xy[:, 0], t.valid)
        st[:, 1] = rt.fill_invalid(t.xy[:, 1], t.valid)
        st[:, 2] = rt.fill_invalid(t.yaw, t.valid)
        st[:, 3] = speed
        st[:, 4] = rt.accel_from_speed(speed, t.valid, DT)
        ids.append(aid)
        types.append(int(t.type))
        length.append(t.length)
        width.append(t.width)
        states.append(st)
        valids.append(t.valid)
    agents = AgentTracks.build(ids, types, length, width, np.stack(states), np.stack(valids))
    return agents, ids.index(ego_id)
