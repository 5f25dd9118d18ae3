"""WOMD (GPUDrive JSON) loader: facts of the real sample, masking, inferred map, bad input."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from maple.data.womd import CONNECT_DISTANCE, STOP_SIGN_RADIUS, load_womd
from maple.errors import SceneFormatError
from maple.scene import io
from maple.scene.types import AgentType, LightState, validate_scene

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
SAMPLE = REAL / "womd" / "tfrecord-00000-of-01000_325.json"

pytestmark = pytest.mark.skipif(
    not SAMPLE.is_file(),
    reason=f"real WOMD sample not found under {REAL} (../shared/data/real of the repository)",
)


@pytest.fixture(scope="module")
def raw() -> dict:
    return json.loads(SAMPLE.read_text())


@pytest.fixture(scope="module")
def scene():
    return load_womd(SAMPLE)


def test_real_sample_facts(scene, raw):
    validate_scene(scene)
    assert scene.num_steps == 91
    assert scene.meta.source == "womd" and scene.meta.scene_id == raw["scenario_id"]
    assert scene.agents.num_agents == 62 == len(raw["objects"])
    sdc = raw["metadata"]["sdc_track_index"]
    assert scene.ego_index == sdc == 61
    assert scene.agents.ids[scene.ego_index] == str(raw["objects"][sdc]["id"])
    long = sum(o["type"] == "vehicle" and o["length"] > 7.0 for o in raw["objects"])
    assert long == 6
    assert int((scene.agents.types == AgentType.TRUCK).sum()) == long
    assert int((scene.agents.types == AgentType.PEDESTRIAN).sum()) == 8
    assert len(scene.map.lanes) == 61
    assert len(scene.map.road_edges) == 17
    assert len(scene.map.crosswalks) == 4
    assert len(scene.map.stop_signs) == 6
    assert scene.map.drivable_areas == []  # WOMD has none; none is invented
    assert scene.map.traffic_lights == []  # tl_states is empty in this file


def test_round_trip(scene):
    text = io.dumps(scene)
    assert io.dumps(io.loads(text)) == text


def test_invalid_steps_are_masked(scene, raw):
    st, valid = scene.agents.states, scene.agents.valid
    for a, o in enumerate(raw["objects"]):
        assert valid[a].tolist() == [bool(v) for v in o["valid"]]
    assert (~valid).any(), "the sample has invalid steps"
    assert not np.any(st == -10000.0)
    assert np.all(np.abs(st[..., :2]) < 9000.0)
    # invalid steps hold the nearest valid position, speed and accel zero
    assert np.all(st[..., 3][~valid] == 0) and np.all(st[..., 4][~valid] == 0)
    for a in range(scene.agents.num_agents):
        idx = np.flatnonzero(valid[a])
        for s in np.flatnonzero(~valid[a]):
            near = idx[np.argmin(np.abs(idx - s))]
            assert np.allclose(st[a, s, :2], st[a, near, :2])


def test_ego_moves_plausibly(scene):
    ego = scene.ego_states
    assert scene.agents.valid[scene.ego_index].all()
    assert np.all(np.abs(ego[:, 3]) < 40.0) and np.all(np.abs(ego[:, 4]) < 15.0)
    d = np.diff(ego[:, :2], axis=0)
    moving = np.hypot(*d.T) > 0.2
    assert moving.sum() > 10
    heading = np.arctan2(d[moving, 1], d[moving, 0])
    assert np.abs(np.angle(np.exp(1j * (heading - ego[:-1, 2][moving])))).max() < 0.2
    assert scene.route_lanes and set(scene.route_lanes) <= {ln.id for ln in scene.map.lanes}
    assert np.allclose(scene.route[0], ego[0, :2])


def test_all_agents_speeds_plausible(scene):
    v = scene.agents.valid
    assert np.all(np.abs(scene.agents.states[..., 3][v]) < 40.0)


def test_inferred_connectivity(scene):
    lane = {ln.id: ln for ln in scene.map.lanes}
    links = 0
    for ln in scene.map.lanes:
        for j in ln.successors:
            links += 1
            assert np.hypot(*(ln.centerline[-1] - lane[j].centerline[0])) <= CONNECT_DISTANCE
            assert ln.id in lane[j].predecessors
    assert links > 30


def test_stop_signs_attached_to_lane_ends(scene):
    lane = {ln.id: ln for ln in scene.map.lanes}
    attached = 0
    for ss in scene.map.stop_signs:
        for j in ss.lane_ids:
            attached += 1
            assert np.hypot(*(lane[j].centerline[-1] - ss.position)) <= STOP_SIGN_RADIUS
    assert attached >= 6


def _write(tmp_path: Path, d: dict | str, name: str = "scene.json") -> Path:
    p = tmp_path / name
    p.write_text(d if isinstance(d, str) else json.dumps(d))
    return p


def test_traffic_lights_from_tl_states(tmp_path, raw):
    d = copy.deepcopy(raw)
    lane_id = next(r["id"] for r in d["roads"] if r["type"] == "lane")
    d["tl_states"] = {str(lane_id): {"state": ["stop", "caution", "go", "arrow_go"],
                                     "x": [1.0] * 4, "y": [2.0] * 4, "z": [0.0] * 4,
                                     "time_index": [0, 1, 2, 5]}}
    s = load_womd(_write(tmp_path, d))
    (tl,) = s.map.traffic_lights
    assert tl.lane_ids == [lane_id] and np.allclose(tl.stop_point, [1.0, 2.0])
    assert tl.states[:6].tolist() == [LightState.RED, LightState.YELLOW, LightState.GREEN,
                                      LightState.UNKNOWN, LightState.UNKNOWN, LightState.GREEN]
    assert tl.states.shape == (91,)
    d["tl_states"][str(lane_id)]["state"][0] = "purple"
    with pytest.raises(SceneFormatError, match="tl_states"):
        load_womd(_write(tmp_path, d))


def test_missing_tl_states_is_fine(tmp_path, raw):
    d = copy.deepcopy(raw)
    del d["tl_states"]
    assert load_womd(_write(tmp_path, d)).map.traffic_lights == []


# --------------------------------------------------------------------------------------------
# Bad input


def _expect(path: Path, field: str | None) -> SceneFormatError:
    with pytest.raises(SceneFormatError) as info:
        load_womd(path)
    err = info.value
    assert err.source is not None and Path(err.source).name == path.name
    if field is not None:
        assert err.field is not None and field in err.field, str(err)
    return err


def test_truncated_file(tmp_path):
    data = SAMPLE.read_bytes()
    _expect(_write(tmp_path, data[: len(data) // 2].decode(errors="ignore")), None)


def test_empty_file(tmp_path):
    _expect(_write(tmp_path, ""), None)


def test_missing_file(tmp_path):
    _expect(tmp_path / "absent.json", None)


def _mutated(raw: dict, fn) -> dict:
    d = copy.deepcopy(raw)
    fn(d)
    return d


CASES = {
    "objects": lambda d: d.pop("objects"),
    "metadata": lambda d: d.pop("metadata"),
    "metadata.sdc_track_index": lambda d: d["metadata"].update(sdc_track_index=99),
    "objects[3].heading": lambda d: d["objects"][3].pop("heading"),
    "objects[3].position": lambda d: d["objects"][3]["position"].pop(),
    "objects[5].length": lambda d: d["objects"][5].update(length="long"),
    "objects[0].position[0].x": lambda d: d["objects"][0]["position"][0].update(x=None),
    "objects[61].valid": lambda d: d["objects"][61].update(valid=[False] * 91),
    "roads[0].geometry": lambda d: d["roads"][0].update(geometry="none"),
    "roads": lambda d: d.pop("roads"),
    "<root>": lambda d: d.clear() or d.update(x=1) or None,
}


@pytest.mark.parametrize("field", sorted(CASES))
def test_bad_fields(tmp_path, raw, field):
    d = _mutated(raw, CASES[field])
    expect = "objects" if field == "<root>" else field
    _expect(_write(tmp_path, d), expect)


def test_valid_step_with_placeholder(tmp_path, raw):
    def fn(d):
        d["objects"][0]["position"][4] = {"x": -10000.0, "y": -10000.0, "z": -10000.0}
    _expect(_write(tmp_path, _mutated(raw, fn)), "objects[0].position[4]")


@pytest.mark.parametrize("field,value", [
    ("position", {"x": -10000.0, "y": 5.0, "z": 0.0}),
    ("position", {"x": 3.0, "y": -10000.0, "z": 0.0}),
    ("heading", -10000.0),
    ("velocity", {"x": -10000.0, "y": -10000.0}),
    ("velocity", {"x": 1.0, "y": -10000.0}),
])
def test_placeholder_in_any_field_of_a_valid_step(tmp_path, raw, field, value):
    """A -10000 anywhere in a valid step is refused, naming the field (it imported as a speed
    of -14,142 m/s, or a heading wrapped silently)."""
    k = next(k for k, v in enumerate(raw["objects"][3]["valid"]) if v)

    def fn(d):
        d["objects"][3][field][k] = value
    _expect(_write(tmp_path, _mutated(raw, fn)), f"objects[3].{field}[{k}]")


def test_unknown_types_are_named_in_the_notes(tmp_path, raw):
    def fn(d):
        d["objects"][0]["type"] = "spaceship"
        d["objects"][1]["type"] = "spaceship"
    sc = load_womd(_write(tmp_path, _mutated(raw, fn)))
    ids = [str(raw["objects"][i]["id"]) for i in (0, 1)]
    assert sc.agents.num_agents == 60 and not set(ids) & set(sc.agents.ids)
    note = next(n for n in sc.meta.notes if "spaceship" in n)
    assert "2 objects of unknown type 'spaceship'" in note and all(i in note for i in ids)
    assert io.loads(io.dumps(sc)).meta.notes == sc.meta.notes  # kept in the scene file


def test_glitches_are_kept_and_flagged(tmp_path, raw):
    """A velocity spike (a real WOMD glitch: logged speed -20 m/s) and a 10^5 m jump at valid
    steps are imported as they are and counted as implausible motion by `scenes info`."""
    from maple.scene.plausibility import implausible_motion
    from maple.scene.summary import format_summary, scene_summary

    assert {f.agent_id for f in implausible_motion(load_womd(SAMPLE))} <= {"114"}
    obj = next(i for i, o in enumerate(raw["objects"])
               if o["type"] == "vehicle" and sum(o["valid"]) > 40 and str(o["id"]) != "114")
    steps = [k for k, v in enumerate(raw["objects"][obj]["valid"]) if v]
    k_vel, k_pos = steps[10], steps[30]

    def fn(d):
        o = d["objects"][obj]
        h = o["heading"][k_vel]
        o["velocity"][k_vel] = {"x": -20.2 * np.cos(h), "y": -20.2 * np.sin(h)}
        o["position"][k_pos] = {"x": 1e5, "y": o["position"][k_pos]["y"], "z": 0.0}
    sc = load_womd(_write(tmp_path, _mutated(raw, fn)))
    oid = str(raw["objects"][obj]["id"])
    flags = [f for f in implausible_motion(sc) if f.agent_id == oid]
    assert {(f.kind, f.step) for f in flags} >= {("speed", k_vel), ("jump", k_pos),
                                               ("jump", steps[31])}
    text = format_summary(scene_summary(sc))
    assert "implausible motion" in text and f"agent {oid}" in text


def test_position_beyond_the_limit_is_refused_with_the_field(tmp_path, raw):
    """A position of 10^7 m is beyond |x| <= 1e6 m (maple.limits): refused, naming the file,
    the agent and step, and the variable that raises the limit."""
    def fn(d):
        d["objects"][0]["position"][0]["x"] = 1e7
    path = _write(tmp_path, _mutated(raw, fn))
    with pytest.raises(SceneFormatError) as e:
        load_womd(path)
    msg = str(e.value)
    assert str(path) in msg and ".x[" in msg and "MAPLE_MAX_ABS_POSITION_M" in msg


def test_nan_token(tmp_path):
    text = SAMPLE.read_text()
    i = text.index('"heading": [') + len('"heading": [')
    j = text.index(",", i)
    err = _expect(_write(tmp_path, text[:i] + "NaN" + text[j:]), None)
    assert "NaN" in str(err)


def test_not_an_object(tmp_path):
    _expect(_write(tmp_path, "[]"), "<root>")


def test_empty_objects(tmp_path, raw):
    d = _mutated(raw, lambda d: d.update(objects=[]))
    _expect(_write(tmp_path, d), "objects")


def test_object_count_is_checked_before_tracks_are_built(tmp_path, raw):
    """More objects than ``max_agents``: refused on the list's length, naming the file."""
    from maple.limits import override_limits

    path = _write(tmp_path, raw)
    with override_limits(max_agents=len(raw["objects"]) - 1):
        with pytest.raises(SceneFormatError) as e:
            load_womd(path)
    assert str(e.value).startswith(f"{path}: objects: {len(raw['objects'])} is more than")
    assert "MAPLE_MAX_AGENTS" in str(e.value)
    load_womd(path)  # within the default limits
