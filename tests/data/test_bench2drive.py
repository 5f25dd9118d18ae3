"""Bench2Drive loader on fixture clips written in the documented annotation format."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from maple.data.bench2drive import ability_of, load_bench2drive
from maple.errors import SceneFormatError
from maple.scene import io
from maple.scene.types import Ability, AgentType, Command, LightState, validate_scene
from tests.data.b2d_fixture import EGO_SPEED, WALKER_SPEED, write_clip


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    return write_clip(tmp_path_factory.mktemp("b2d"))


@pytest.fixture(scope="module")
def scene(clip):
    return load_bench2drive(clip)


def _agent(scene, aid: str) -> int:
    return scene.agents.ids.index(aid)


def test_meta_and_validity(scene):
    validate_scene(scene)
    assert scene.num_steps == 20
    assert scene.meta.source == "bench2drive"
    assert scene.meta.scenario_type == "ParkingCutIn" and scene.meta.town == "Town12"
    assert scene.meta.ability == Ability.EMERGENCY_BRAKE
    assert scene.agents.ids[scene.ego_index] == "100" and scene.ego_index == 0
    assert sorted(scene.agents.ids) == ["100", "101", "102", "201", "301"]
    text = io.dumps(scene)
    assert io.dumps(io.loads(text)) == text


def test_y_flip_and_yaw(scene):
    ego = scene.ego_states
    t = np.arange(20) * 0.1
    # CARLA +y (yaw 90 deg, compass pi) is our -y (yaw -pi/2)
    assert np.allclose(ego[:, 0], 0.0) and np.allclose(ego[:, 1], -EGO_SPEED * t)
    assert np.allclose(ego[:, 2], -np.pi / 2) and np.allclose(ego[:, 3], EGO_SPEED)
    assert scene.agents.length[0] == pytest.approx(4.9)
    assert scene.agents.width[0] == pytest.approx(2.1)
    a = _agent(scene, "101")
    st = scene.agents.states[a]
    assert np.allclose(st[:15, 1], -(10.0 + 4.0 * t[:15]))
    assert np.allclose(st[:15, 2], -np.pi / 2)
    d = np.diff(st[:15, :2], axis=0)
    assert np.allclose(np.arctan2(d[:, 1], d[:, 0]), st[:14, 2])
    truck = _agent(scene, "102")
    assert scene.agents.types[truck] == AgentType.TRUCK
    assert scene.agents.length[truck] == pytest.approx(10.0)
    assert np.allclose(scene.agents.states[truck, 5:, 1], -30.0)
    assert np.allclose(scene.agents.states[truck, 5:, 2], 0.0)


def test_valid_flags(scene):
    v = scene.agents.valid
    assert v[_agent(scene, "101")].tolist() == [True] * 15 + [False] * 5
    assert v[_agent(scene, "102")].tolist() == [False] * 5 + [True] * 15
    assert v[_agent(scene, "301")].all() and v[0].all()
    # values at invalid steps are finite copies of the nearest valid step
    a = _agent(scene, "101")
    st = scene.agents.states[a]
    assert np.allclose(st[15:, :3], st[14, :3]) and np.all(st[15:, 3:] == 0)


def test_static_vehicle_uses_center_and_extent(scene):
    a = _agent(scene, "201")
    st = scene.agents.states[a]
    assert np.allclose(st[:, :2], [-3.5, -20.0])  # center, not the junk location
    assert scene.agents.length[a] == pytest.approx(4.6)
    assert scene.agents.width[a] == pytest.approx(2.0)
    assert np.all(st[:, 3] == 0) and scene.agents.types[a] == AgentType.CAR


def test_walker_speed_from_positions(scene):
    a = _agent(scene, "301")
    st = scene.agents.states[a]
    assert scene.agents.types[a] == AgentType.PEDESTRIAN
    assert np.allclose(st[:, 3], WALKER_SPEED)  # annotated speed is 0
    assert np.allclose(st[:, 4], 0.0, atol=1e-9)
    assert np.allclose(st[:, 1], -25.0) and np.allclose(st[:, 2], 0.0)


def test_lights_signs_commands(scene):
    (tl,) = scene.map.traffic_lights
    assert tl.id == 401 and np.allclose(tl.position, [2.0, -40.0])
    assert np.allclose(tl.stop_point, [1.75, -35.0])
    assert tl.states.tolist() == [LightState.RED] * 10 + [LightState.GREEN] * 5 + \
        [LightState.UNKNOWN] * 5
    assert [(s.id, s.position.tolist()) for s in scene.map.stop_signs] == [(501, [-2.0, -45.0])]
    assert scene.commands.tolist() == [Command.LANEFOLLOW] * 10 + [Command.LEFT] * 5 + \
        [Command.LANEFOLLOW] + [Command.STRAIGHT] * 4


def test_no_invented_map(scene):
    assert scene.map.lanes == [] and scene.route_lanes == []
    assert scene.map.drivable_areas == [] and scene.map.crosswalks == []
    ego = scene.ego_states
    assert np.allclose(scene.route[0], ego[0, :2]) and np.allclose(scene.route[-1], ego[-1, :2])


def test_nan_theta_falls_back_to_ego_box(tmp_path):
    s = load_bench2drive(write_clip(tmp_path, num_frames=3, nan_theta_first=True))
    assert np.allclose(s.ego_states[:, 2], -np.pi / 2)


def test_unnamed_clip(tmp_path):
    s = load_bench2drive(write_clip(tmp_path, num_frames=2, name="my_clip"))
    assert s.meta.scenario_type == "Unlabeled" and s.meta.ability == Ability.NONE
    assert ability_of("T_Junction") == Ability.TRAFFIC_SIGNS


# --------------------------------------------------------------------------------------------
# Bad input


def _frame_path(clip: Path, k: int) -> Path:
    return clip / "anno" / f"{k:05d}.json.gz"


def _rewrite(clip: Path, k: int, fn) -> Path:
    p = _frame_path(clip, k)
    d = json.loads(gzip.decompress(p.read_bytes()))
    fn(d)
    p.write_bytes(gzip.compress(json.dumps(d).encode()))
    return p


def _expect(clip: Path, source_name: str, field: str | None) -> SceneFormatError:
    with pytest.raises(SceneFormatError) as info:
        load_bench2drive(clip)
    err = info.value
    assert err.source is not None and Path(err.source).name == source_name, str(err)
    if field is not None:
        assert err.field is not None and field in err.field, str(err)
    return err


def test_truncated_gzip(tmp_path):
    clip = write_clip(tmp_path, num_frames=4)
    p = _frame_path(clip, 2)
    p.write_bytes(p.read_bytes()[:40])
    err = _expect(clip, p.name, None)
    assert "gzip" in str(err)


def test_not_gzip(tmp_path):
    clip = write_clip(tmp_path, num_frames=3)
    p = _frame_path(clip, 1)
    p.write_bytes(b"{not gzip")
    _expect(clip, p.name, None)


def test_corrupt_json_inside_gzip(tmp_path):
    clip = write_clip(tmp_path, num_frames=3)
    p = _frame_path(clip, 1)
    p.write_bytes(gzip.compress(b'{"x": 1, "y": '))
    err = _expect(clip, p.name, None)
    assert "JSON" in str(err)


def test_missing_frame(tmp_path):
    clip = write_clip(tmp_path, num_frames=5)
    _frame_path(clip, 3).unlink()
    err = _expect(clip, "anno", None)
    assert "00003" in str(err)


def test_no_anno_folder(tmp_path):
    (tmp_path / "empty_clip").mkdir()
    _expect(tmp_path / "empty_clip", "empty_clip", None)
    (tmp_path / "empty_clip" / "anno").mkdir()
    _expect(tmp_path / "empty_clip", "anno", None)


def _first_box(cls: str):
    def pick(d):
        return next(b for b in d["bounding_boxes"] if b["class"] == cls)
    return pick


CASES = {
    "x": lambda d: d.pop("x"),
    "speed": lambda d: d.update(speed=float("nan")),
    "command_near": lambda d: d.update(command_near=9),
    "bounding_boxes": lambda d: d.update(bounding_boxes=[]),
    "bounding_boxes[0].class": lambda d: d["bounding_boxes"].reverse(),
    "extent": lambda d: _first_box("vehicle")(d).pop("extent"),
    "location": lambda d: _first_box("walker")(d).update(location=["a", 0, 0]),
    "rotation": lambda d: _first_box("vehicle")(d).update(rotation=None),
    "state": lambda d: _first_box("traffic_light")(d).update(state=7),
    "center": lambda d: [b.pop("center") for b in d["bounding_boxes"]
                         if b.get("state") == "static"],
}


@pytest.mark.parametrize("field", sorted(CASES))
def test_bad_fields(tmp_path, field):
    clip = write_clip(tmp_path, num_frames=3)
    p = _rewrite(clip, 0 if field != "command_near" else 2, CASES[field])
    _expect(clip, p.name, field)
