"""Writes small Bench2Drive clips in the documented annotation format (no real clip needed).

The clip, in CARLA's left-handed world (y points "south"; yaw in degrees, clockwise seen from
above), at 10 Hz:

- ego (id "100"): from (0, 0) along CARLA +y at 5 m/s, yaw 90 deg, compass theta = pi;
- vehicle "101" (dynamic): beside the ego at x = 3.5, from y = 10 along +y at 4 m/s, annotated
  in frames 0 .. 14 only;
- vehicle "102" (dynamic truck, 10 m long): from frame 5 on, along +x at 6 m/s at y = 30;
- vehicle "201" (static prop): ``center`` (-3.5, 20), half sizes (1.0, 2.3, 0.8) (axes swapped,
  as level boxes may be), yaw 90 deg; its ``location`` / ``rotation`` are junk on purpose;
- walker "301": along +x at 1.2 m/s at y = 25, yaw 0, annotated ``speed`` 0;
- traffic light "401": red in frames 0 .. 9, green 10 .. 14, not annotated afterwards;
- traffic signs "501" (``traffic.stop``) and "502" (``traffic.speed_limit.30``);
- command_near 4 (LANEFOLLOW) in frames 0 .. 9, 1 (LEFT) 10 .. 14, -1 (VOID) in 15, 3 after.
"""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

EGO_SPEED = 5.0
WALKER_SPEED = 1.2
CLIP_NAME = "ParkingCutIn_Town12_Route1_Weather3"


def _vehicle(vid: str, loc, yaw_deg: float, speed: float, extent, state: str = "dynamic",
             center=None, base_type: str = "car", type_id: str = "vehicle.lincoln.mkz_2020"
             ) -> dict:
    return {
        "class": "vehicle", "state": state, "id": vid,
        "location": list(loc), "rotation": [0.0, 0.0, yaw_deg],
        "center": list(center if center is not None else (loc[0], loc[1], loc[2] + 0.7)),
        "extent": list(extent), "speed": speed, "brake": 0.0, "base_type": base_type,
        "type_id": type_id, "road_id": 7, "lane_id": -1, "section_id": 0, "distance": 10.0,
        "num_points": 100, "light_state": "NONE",
    }


def frame(k: int, nan_theta: bool = False) -> dict:
    """Annotation of frame ``k`` of the fixture clip."""
    t = 0.1 * k
    ego_y = EGO_SPEED * t
    boxes: list[dict] = [{
        "class": "ego_vehicle", "id": "100", "type_id": "vehicle.lincoln.mkz_2020",
        "base_type": "car", "location": [0.0, ego_y, 0.0], "rotation": [0.0, 0.0, 90.0],
        "center": [0.0, ego_y, 0.7], "extent": [2.45, 1.05, 0.75], "speed": EGO_SPEED,
        "brake": 0.0, "road_id": 7, "lane_id": -1, "section_id": 0,
    }]
    if k <= 14:
        boxes.append(_vehicle("101", (3.5, 10.0 + 4.0 * t, 0.0), 90.0, 4.0, (2.3, 1.0, 0.8)))
    if k >= 5:
        boxes.append(_vehicle("102", (-20.0 + 6.0 * t, 30.0, 0.0), 0.0, 6.0, (5.0, 1.3, 1.8),
                              base_type="truck", type_id="vehicle.carlamotors.european_hgv"))
    boxes.append(_vehicle("201", (100.0, 100.0, 0.0), 90.0, 0.0, (1.0, 2.3, 0.8),
                          state="static", center=(-3.5, 20.0, 0.7), base_type="",
                          type_id="/Game/Carla/Static/Car/4Wheeled/ParkedVehicles/Prop.Prop"))
    boxes.append({
        "class": "walker", "id": "301", "location": [5.0 + WALKER_SPEED * t, 25.0, 0.9],
        "rotation": [0.0, 0.0, 0.0], "center": [5.0 + WALKER_SPEED * t, 25.0, 0.9],
        "extent": [0.3, 0.3, 0.9], "speed": 0.0, "type_id": "walker.pedestrian.0001",
        "gender": "male", "age": "adult", "road_id": 7, "lane_id": 2, "distance": 20.0,
    })
    if k <= 14:
        boxes.append({
            "class": "traffic_light", "id": "401", "location": [2.0, 40.0, 5.0],
            "rotation": [0.0, 0.0, 270.0], "center": [2.0, 40.0, 5.0],
            "extent": [0.3, 0.3, 1.0], "state": 0 if k <= 9 else 2,
            "affects_ego": True, "trigger_volume_location": [1.75, 35.0, 0.0],
            "trigger_volume_rotation": [0.0, 0.0, 270.0],
            "trigger_volume_extent": [2.0, 1.5, 1.0], "type_id": "traffic.traffic_light",
            "distance": 40.0, "road_id": 7, "lane_id": -1, "section_id": 0,
        })
    for sid, type_id, loc in (("501", "traffic.stop", [-2.0, 45.0, 1.0]),
                              ("502", "traffic.speed_limit.30", [-2.0, 15.0, 1.0])):
        boxes.append({
            "class": "traffic_sign", "id": sid, "type_id": type_id, "location": loc,
            "rotation": [0.0, 0.0, 270.0], "center": loc, "extent": [0.2, 0.4, 0.5],
            "affects_ego": False, "distance": 30.0, "road_id": 7, "lane_id": -1,
        })
    cmd = 4 if k <= 9 else 1 if k <= 14 else -1 if k == 15 else 3
    theta = float("nan") if nan_theta else math.pi
    return {
        "x": 0.0, "y": ego_y, "theta": theta, "speed": EGO_SPEED,
        "throttle": 0.5, "steer": 0.0, "brake": 0.0, "acceleration": [0.0, 0.0, 9.8],
        "angular_velocity": [0.0, 0.0, 0.0],
        "command_near": cmd, "command_far": 4,
        "x_command_near": 0.0, "y_command_near": ego_y + 20.0,
        "x_command_far": 0.0, "y_command_far": ego_y + 60.0,
        "x_target": 0.0, "y_target": ego_y + 10.0,
        "bounding_boxes": boxes,
    }


def write_clip(root: Path, num_frames: int = 20, name: str = CLIP_NAME,
               nan_theta_first: bool = False) -> Path:
    """Writes the fixture clip ``root/name/anno/NNNNN.json.gz`` and returns the clip folder."""
    clip = Path(root) / name
    anno = clip / "anno"
    anno.mkdir(parents=True, exist_ok=True)
    for k in range(num_frames):
        d = frame(k, nan_theta=nan_theta_first and k == 0)
        (anno / f"{k:05d}.json.gz").write_bytes(gzip.compress(json.dumps(d).encode()))
    return clip
