"""Argoverse 2 sensor-dataset logs -> :class:`~maple.scene.types.Scene`.

Input: one log folder holding

- ``annotations_with_ego.feather``: 3D cuboid tracks, one row per track and annotated timestamp
  (``timestamp_ns``, ``track_uuid``, ``category``, ``length_m``, ``width_m``, the rotation
  ``qw, qx, qy, qz`` and translation ``tx_m, ty_m, tz_m``); poses are in the **ego frame of the
  same timestamp**; the ego's own box is the ``EGO_VEHICLE`` track;
- ``city_SE3_egovehicle.feather``: the ego's pose in the city frame (same columns less the box)
  on the sensor clock, a superset of the annotation stamps;
- ``map/log_map_archive_*.json``: the vector map. Its lane segments carry left / right lane
  boundaries and no centerline: the centerline is derived
  (:func:`maple.geometry.planar.centerline_between`).

Agents
    A box's city pose is the ego's city pose at the annotation's timestamp (exact stamp; a
    stamp without an ego pose is an error) composed with the box's pose: position
    ``R_ego t_box + t_ego``, yaw of ``R_ego R_box`` (full 3D rotations, then projected on the
    ground plane). Annotated timestamps become steps at 10 Hz (``round((t - t_0) / 0.1 s)``: a
    dropped frame leaves an invalid step, not a shifted track). Box sizes are the track's
    median length and width (real sizes, not per-type defaults). Velocities are finite
    differences of the city positions (central inside a track, forward at its first step,
    backward at its last); speed is signed by the alignment with the box heading; static
    categories (bollards, cones, signs...) are given speed 0 (their boxes jitter by centimetres).

    ======================================================  ============
    category                                                AgentType
    ======================================================  ============
    REGULAR_VEHICLE, EGO_VEHICLE                            car
    LARGE_VEHICLE, BUS, SCHOOL_BUS, ARTICULATED_BUS,        truck
    BOX_TRUCK, TRUCK, TRUCK_CAB, VEHICULAR_TRAILER,
    RAILED_VEHICLE
    PEDESTRIAN, OFFICIAL_SIGNALER, STROLLER, WHEELCHAIR,    pedestrian
    DOG, ANIMAL
    BICYCLIST, MOTORCYCLIST, WHEELED_RIDER, BICYCLE,        cyclist
    MOTORCYCLE, WHEELED_DEVICE
    BOLLARD, CONSTRUCTION_CONE, CONSTRUCTION_BARREL, SIGN,  static
    STOP_SIGN, MOBILE_PEDESTRIAN_CROSSING_SIGN,
    MESSAGE_BOARD_TRAILER, TRAFFIC_LIGHT_TRAILER
    anything else                                           dropped (named in ``meta.notes``)
    ======================================================  ============

Map
    As :func:`maple.data.av2.load_av2_map` (lanes with boundaries, connectivity and neighbours,
    crosswalks, drivable areas), centerlines derived. No traffic light states, stop signs or
    speed limits (the format has none).

Route
    :func:`maple.data.route.ego_route` on the ego's path. Scenario type "Unlabeled", ability
    NONE, town = the city code of the map file name (``..._PIT_city_71109.json`` -> PIT).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from maple.data import route as rt
from maple.data.av2 import load_av2_map
from maple.errors import SceneFormatError
from maple.scene.types import DT, Ability, AgentTracks, AgentType, Scene, SceneMeta

ANNOTATIONS = "annotations_with_ego.feather"
EGO_POSES = "city_SE3_egovehicle.feather"
EGO_CATEGORY = "EGO_VEHICLE"
MAX_STEPS = 100_000
_C, _T, _P, _CY, _S = (AgentType.CAR, AgentType.TRUCK, AgentType.PEDESTRIAN, AgentType.CYCLIST,
                       AgentType.STATIC)
CATEGORIES: dict[str, AgentType] = {
    "REGULAR_VEHICLE": _C, "EGO_VEHICLE": _C,
    "LARGE_VEHICLE": _T, "BUS": _T, "SCHOOL_BUS": _T, "ARTICULATED_BUS": _T, "BOX_TRUCK": _T,
    "TRUCK": _T, "TRUCK_CAB": _T, "VEHICULAR_TRAILER": _T, "RAILED_VEHICLE": _T,
    "PEDESTRIAN": _P, "OFFICIAL_SIGNALER": _P, "STROLLER": _P, "WHEELCHAIR": _P, "DOG": _P,
    "ANIMAL": _P,
    "BICYCLIST": _CY, "MOTORCYCLIST": _CY, "WHEELED_RIDER": _CY, "BICYCLE": _CY,
    "MOTORCYCLE": _CY, "WHEELED_DEVICE": _CY,
    "BOLLARD": _S, "CONSTRUCTION_CONE": _S, "CONSTRUCTION_BARREL": _S, "SIGN": _S,
    "STOP_SIGN": _S, "MOBILE_PEDESTRIAN_CROSSING_SIGN": _S, "MESSAGE_BOARD_TRAILER": _S,
    "TRAFFIC_LIGHT_TRAILER": _S,
}
POSE_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
BOX_COLUMNS = (*POSE_COLUMNS, "track_uuid", "category", "length_m", "width_m")
STEP_NS = int(round(DT * 1e9))


def is_sensor_log(path: str | Path) -> bool:
    """Whether ``path`` is an AV2 sensor log folder (holds the annotation file)."""
    return (Path(path) / ANNOTATIONS).is_file()


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) unit quaternions ``[w, x, y, z]`` (normalised
    here: stored quaternions are unit up to rounding)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def _read(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise SceneFormatError("file not found", source=path)
    try:
        table = feather.read_table(path)
    except Exception as err:  # pyarrow raises many types for corrupt files
        raise SceneFormatError(f"not a readable feather file ({type(err).__name__}: {err})",
                               source=path) from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise SceneFormatError(f"missing column(s) {', '.join(missing)}", source=path,
                               field=missing[0])
    if table.num_rows == 0:
        raise SceneFormatError("no rows", source=path, field=columns[0])
    out = {}
    for name in columns:
        col = table.column(name)
        if col.null_count:
            raise SceneFormatError(f"{col.null_count} null value(s)", source=path, field=name)
        t = col.type
        if name in ("track_uuid", "category"):
            if not (pa.types.is_string(t) or pa.types.is_large_string(t)):
                raise SceneFormatError(f"unexpected column type {t}", source=path, field=name)
            out[name] = np.array(col.to_pylist(), dtype=object)
        elif name == "timestamp_ns":
            if not pa.types.is_integer(t):
                raise SceneFormatError(f"unexpected column type {t}", source=path, field=name)
            out[name] = col.to_numpy().astype(np.int64)
        else:
            if not (pa.types.is_floating(t) or pa.types.is_integer(t)):
                raise SceneFormatError(f"unexpected column type {t}", source=path, field=name)
            arr = col.to_numpy().astype(np.float64)
            bad = ~np.isfinite(arr)
            if bad.any():
                raise SceneFormatError(f"non-finite value in row {int(np.argmax(bad))}",
                                       source=path, field=name)
            out[name] = arr
    q = np.stack([out[k] for k in ("qw", "qx", "qy", "qz")], 1)
    norm = np.linalg.norm(q, axis=1)
    if (np.abs(norm - 1.0) > 1e-3).any():
        k = int(np.argmax(np.abs(norm - 1.0)))
        raise SceneFormatError(f"rotation quaternion of row {k} is not a unit quaternion "
                               f"(norm {norm[k]:.4f})", source=path, field="qw")
    return out


def find_map_file(log: Path) -> Path:
    found = sorted((log / "map").glob("log_map_archive_*.json")) if (log / "map").is_dir() \
        else []
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise SceneFormatError(f"{what} map/log_map_archive_*.json in the log folder (expected "
                               "one)", source=log, field="map")
    return found[0]


def load_av2_sensor(log: str | Path) -> Scene:
    """Loads one AV2 sensor log folder as a validated :class:`Scene`; :class:`SceneFormatError`
    naming the file and the column / field on bad input."""
    log = Path(log)
    if not log.is_dir():
        raise SceneFormatError("not a folder (an AV2 sensor log is a folder holding "
                               f"{ANNOTATIONS})", source=log)
    ann_path, pose_path = log / ANNOTATIONS, log / EGO_POSES
    ann = _read(ann_path, BOX_COLUMNS)
    poses = _read(pose_path, POSE_COLUMNS)
    map_file = find_map_file(log)
    scene_map = load_av2_map(map_file, derive_centerlines=True)

    # the ego pose of each annotation row (exact stamp)
    order = np.argsort(poses["timestamp_ns"], kind="stable")
    pose_ts = poses["timestamp_ns"][order]
    ts = ann["timestamp_ns"]
    at = np.searchsorted(pose_ts, ts).clip(0, len(pose_ts) - 1)
    miss = pose_ts[at] != ts
    if miss.any():
        raise SceneFormatError(f"no ego pose at annotation timestamp {int(ts[np.argmax(miss)])}"
                               f" ({int(miss.sum())} rows)", source=pose_path,
                               field="timestamp_ns")
    at = order[at]
    R_ego = quat_to_matrix(np.stack([poses[k][at] for k in ("qw", "qx", "qy", "qz")], 1))
    t_ego = np.stack([poses[k][at] for k in ("tx_m", "ty_m", "tz_m")], 1)
    R_box = quat_to_matrix(np.stack([ann[k] for k in ("qw", "qx", "qy", "qz")], 1))
    t_box = np.stack([ann[k] for k in ("tx_m", "ty_m", "tz_m")], 1)
    city = np.einsum("nij,nj->ni", R_ego, t_box) + t_ego
    R_city = R_ego @ R_box
    yaw = np.arctan2(R_city[:, 1, 0], R_city[:, 0, 0])

    t0 = int(ts.min())
    step = np.rint((ts - t0) / STEP_NS).astype(np.int64)
    S = int(step.max()) + 1
    if S > MAX_STEPS:
        raise SceneFormatError(f"annotations span {S} steps at 10 Hz (more than {MAX_STEPS})",
                               source=ann_path, field="timestamp_ns")

    uuids, cats = ann["track_uuid"], ann["category"]
    first: dict[str, int] = {}
    for i, u in enumerate(uuids):
        first.setdefault(u, i)
    ego_tracks = sorted({u for u, c in zip(uuids, cats, strict=True) if c == EGO_CATEGORY})
    if len(ego_tracks) != 1:
        raise SceneFormatError(f"expected one {EGO_CATEGORY} track, found {len(ego_tracks)}",
                               source=ann_path, field="category")
    ids, types, length, width, rows, valids = [], [], [], [], [], []
    dropped: dict[str, list[str]] = {}
    track_of = np.array([first[u] for u in uuids])
    for u in sorted(first, key=first.get):  # order of first appearance
        cat = str(cats[first[u]])
        atype = CATEGORIES.get(cat.upper())
        if atype is None:
            dropped.setdefault(cat, []).append(u)
            continue
        sel = np.flatnonzero(track_of == first[u])
        st_steps = step[sel]
        if len(np.unique(st_steps)) != len(st_steps):
            raise SceneFormatError(f"track {u} has two boxes at one timestamp", source=ann_path,
                                   field="timestamp_ns")
        v = np.zeros(S, bool)
        v[st_steps] = True
        x, y, h = np.zeros(S), np.zeros(S), np.zeros(S)
        x[st_steps], y[st_steps], h[st_steps] = city[sel, 0], city[sel, 1], yaw[sel]
        xy = np.stack([x, y], 1)
        vel = rt.velocity_from_positions(xy, v, DT)
        speed = np.where(v, rt.signed_speed(vel[:, 0], vel[:, 1], h), 0.0)
        if atype == AgentType.STATIC:
            speed[:] = 0.0
        states = np.zeros((S, 5))
        states[:, 0] = rt.fill_invalid(x, v)
        states[:, 1] = rt.fill_invalid(y, v)
        states[:, 2] = rt.fill_invalid(h, v)
        states[:, 3] = speed
        states[:, 4] = rt.accel_from_speed(speed, v, DT)
        ids.append(u)
        types.append(int(atype))
        length.append(float(np.median(ann["length_m"][sel])))
        width.append(float(np.median(ann["width_m"][sel])))
        rows.append(states)
        valids.append(v)
    for k, (ln, wd) in enumerate(zip(length, width, strict=True)):
        if not (ln > 0 and wd > 0):
            raise SceneFormatError(f"track {ids[k]} has a box size {ln} x {wd} m",
                                   source=ann_path, field="length_m")
    agents = AgentTracks.build(ids, types, length, width, np.stack(rows), np.stack(valids))
    parts = map_file.stem.split("____")
    town = parts[1].split("_")[0] if len(parts) > 1 else ""
    meta = SceneMeta(scene_id=log.name, source="av2-sensor", scenario_type="Unlabeled",
                     ability=Ability.NONE,
                     description=f"Argoverse 2 sensor log in {town}" if town
                     else "Argoverse 2 sensor log", dt=DT, town=town,
                     notes=rt.dropped_notes(dropped))
    return rt.logged_scene(meta, scene_map, agents, ids.index(ego_tracks[0]), log)
