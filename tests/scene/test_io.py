"""Scene JSON: round trip (property-tested) and a fuzzed loader that only ever raises
SceneFormatError, with messages naming the file and the field."""

from __future__ import annotations

import copy
import gzip
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maple.errors import SceneFormatError
from maple.scene import io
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
)
from tests.helpers import tiny_scene

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


def _pts(draw, n_min: int, n_max: int) -> np.ndarray:
    n = draw(st.integers(n_min, n_max))
    return np.array([[draw(finite), draw(finite)] for _ in range(n)], dtype=np.float64).reshape(
        n, 2
    )


@st.composite
def scenes(draw) -> Scene:
    S = draw(st.integers(1, 6))
    n_lanes = draw(st.integers(0, 3))
    ids = draw(st.lists(st.integers(-1000, 1000), min_size=n_lanes, max_size=n_lanes,
                        unique=True))
    lanes = []
    for lid in ids:
        lanes.append(Lane(
            id=lid,
            centerline=_pts(draw, 2, 4),
            left_boundary=_pts(draw, 0, 3),
            right_boundary=_pts(draw, 0, 3),
            lane_type=draw(st.sampled_from(list(LaneType))),
            successors=draw(st.lists(st.sampled_from(ids), max_size=2)) if ids else [],
            predecessors=draw(st.lists(st.sampled_from(ids), max_size=2)) if ids else [],
            left_neighbor=draw(st.none() | st.sampled_from(ids)) if ids else None,
            right_neighbor=None,
            is_intersection=draw(st.booleans()),
            speed_limit=draw(st.floats(0.1, 50.0)),
        ))
    lane_ref = st.lists(st.sampled_from(ids), max_size=2) if ids else st.just([])
    lights = [
        TrafficLight(
            id=i, position=_pts(draw, 1, 1)[0], stop_point=_pts(draw, 1, 1)[0],
            lane_ids=draw(lane_ref),
            states=np.array(draw(st.lists(st.sampled_from([int(v) for v in LightState]),
                                          min_size=S, max_size=S)), np.int8),
        )
        for i in range(draw(st.integers(0, 2)))
    ]
    m = SceneMap(
        lanes=lanes,
        road_edges=[_pts(draw, 2, 3) for _ in range(draw(st.integers(0, 2)))],
        drivable_areas=[_pts(draw, 3, 5) for _ in range(draw(st.integers(0, 2)))],
        crosswalks=[_pts(draw, 3, 4) for _ in range(draw(st.integers(0, 1)))],
        stop_lines=[StopLine(id=0, points=_pts(draw, 2, 2), lane_ids=draw(lane_ref))]
        if draw(st.booleans()) else [],
        traffic_lights=lights,
        stop_signs=[StopSign(id=3, position=_pts(draw, 1, 1)[0], lane_ids=draw(lane_ref))]
        if draw(st.booleans()) else [],
    )
    A = draw(st.integers(1, 4))
    # each state column within its bound (maple.limits): x, y, yaw, speed, accel
    col = [finite, finite, st.floats(-1000, 1000), st.floats(-100, 100), st.floats(-100, 100)]
    states = np.array([[[draw(c) for c in col] for _ in range(S)] for _ in range(A)])
    agents = AgentTracks.build(
        ids=draw(st.lists(st.text(min_size=1, max_size=5), min_size=A, max_size=A, unique=True)),
        types=draw(st.lists(st.sampled_from([int(v) for v in AgentType]), min_size=A,
                            max_size=A)),
        length=draw(st.lists(st.floats(0.1, 20.0), min_size=A, max_size=A)),
        width=draw(st.lists(st.floats(0.1, 5.0), min_size=A, max_size=A)),
        states=states.reshape(A, S, 5),
        valid=np.array(draw(st.lists(st.booleans(), min_size=A * S, max_size=A * S))).reshape(
            A, S),
        behavior=draw(st.lists(st.sampled_from([int(v) for v in Behavior]), min_size=A,
                               max_size=A)),
        role=draw(st.lists(st.sampled_from([int(v) for v in Role]), min_size=A, max_size=A)),
        planner=draw(st.lists(st.integers(-1, 20), min_size=A, max_size=A)),
    )
    return Scene(
        meta=SceneMeta(
            scene_id=draw(st.text(max_size=8)),
            source=draw(st.sampled_from(["generator", "av2", "womd", "bench2drive"])),
            scenario_type=draw(st.text(max_size=10)),
            ability=draw(st.sampled_from(list(Ability))),
            description=draw(st.text(max_size=30)),
            seed=draw(st.none() | st.integers(0, 2**31)),
            dt=draw(st.floats(0.01, 1.0)),
            town=draw(st.text(max_size=5)),
        ),
        map=m,
        agents=agents,
        ego_index=draw(st.integers(0, A - 1)),
        route_lanes=draw(lane_ref),
        route=_pts(draw, 0, 4),
        commands=np.array(draw(st.lists(st.sampled_from([int(c) for c in Command]), min_size=S,
                                        max_size=S)), np.int8),
    )


def assert_scenes_equal(a: Scene, b: Scene) -> None:
    assert io.dumps(a) == io.dumps(b)
    np.testing.assert_array_equal(a.agents.states, b.agents.states)
    np.testing.assert_array_equal(a.agents.valid, b.agents.valid)
    assert a.agents.ids == b.agents.ids
    assert a.meta == b.meta
    for la, lb in zip(a.map.lanes, b.map.lanes, strict=True):
        np.testing.assert_array_equal(la.centerline, lb.centerline)
        assert la.successors == lb.successors and la.lane_type == lb.lane_type


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_round_trip_property(scene: Scene) -> None:
    scene.validate()
    back = io.loads(io.dumps(scene))
    assert_scenes_equal(scene, back)


@pytest.mark.parametrize("name", ["scene.json", "scene.json.gz"])
def test_save_load_file(tmp_path, name) -> None:
    scene = tiny_scene()
    path = io.save_scene(scene, tmp_path / name)
    assert_scenes_equal(scene, io.load_scene(path))
    # no temporary files left behind
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_gzip_is_deterministic(tmp_path) -> None:
    a = io.save_scene(tiny_scene(), tmp_path / "a.json.gz").read_bytes()
    b = io.save_scene(tiny_scene(), tmp_path / "b.json.gz").read_bytes()
    assert a == b


def test_save_invalid_scene_writes_nothing(tmp_path) -> None:
    scene = tiny_scene()
    scene.agents.states[0, 3, 0] = np.nan
    with pytest.raises(SceneFormatError, match=r"agents\.states"):
        io.save_scene(scene, tmp_path / "bad.json")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------
# Targeted malformed inputs: one clear error naming the file and the field.


def _doc() -> dict:
    return io.scene_to_dict(tiny_scene(num_steps=5, num_agents=2))


def _write(tmp_path, doc_or_text) -> str:
    p = tmp_path / "scene.json"
    text = doc_or_text if isinstance(doc_or_text, str) else json.dumps(doc_or_text)
    p.write_text(text)
    return p


CASES = [
    ("wrong version", lambda d: d.update(version=99), "version"),
    ("wrong schema", lambda d: d.update(schema="other"), "schema"),
    ("missing agents", lambda d: d.pop("agents"), "agents"),
    ("mismatched x length", lambda d: d["agents"][1]["x"].pop(), r"agents\[1\]\.x"),
    ("mismatched valid", lambda d: d["agents"][0]["valid"].append(1), r"agents\[0\]\.valid"),
    ("unknown agent type", lambda d: d["agents"][1].update(type="tank"), r"agents\[1\]\.type"),
    ("unknown light", lambda d: d["map"]["traffic_lights"][0]["states"].__setitem__(2, "blue"),
     r"traffic_lights\[0\]\.states\[2\]"),
    ("unknown command", lambda d: d["commands"].__setitem__(0, "fly"), r"commands\[0\]"),
    ("unknown ability", lambda d: d["meta"].update(ability="flying"), "meta.ability"),
    ("string number", lambda d: d["agents"][0]["y"].__setitem__(1, "3"), r"agents\[0\]\.y\[1\]"),
    ("negative size", lambda d: d["agents"][0].update(width=-1.0), r"agents\[0\]"),
    ("bad lane ref", lambda d: d["map"]["lanes"][0]["successors"].append(77),
     r"lanes\[0\]\.successors"),
    ("ego out of range", lambda d: d["ego"].update(index=5), "ego.index"),
    ("short centerline", lambda d: d["map"]["lanes"][1].update(centerline=[[0, 0]]),
     r"lanes\[1\]\.centerline"),
    ("not an object", lambda d: d.update(meta=[1, 2]), "meta"),
    ("bad point", lambda d: d["map"]["crosswalks"][0].__setitem__(0, [1.0]),
     r"crosswalks\[0\]\[0\]"),
    ("commands length", lambda d: d["commands"].pop(), "commands"),
    ("duplicate agent ids", lambda d: d["agents"][1].update(id="ego"), "agents.ids"),
]


@pytest.mark.parametrize("label,mutate,field", CASES, ids=[c[0] for c in CASES])
def test_malformed_field_named(tmp_path, label, mutate, field) -> None:
    d = _doc()
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(SceneFormatError) as info:
        io.load_scene(p)
    msg = str(info.value)
    assert msg.startswith(str(p)), msg
    assert info.value.field is not None
    import re

    assert re.search(field, msg), msg


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinity_rejected(tmp_path, token) -> None:
    text = json.dumps(_doc(), separators=(",", ":")).replace('"y":[0.0', f'"y":[{token}', 1)
    assert token in text
    with pytest.raises(SceneFormatError, match="non-finite"):
        io.load_scene(_write(tmp_path, text))


def test_huge_number_rejected(tmp_path) -> None:
    text = json.dumps(_doc(), separators=(",", ":")).replace('"length":4.5', '"length":1e999', 1)
    with pytest.raises(SceneFormatError, match=r"agents\[0\]\.length"):
        io.load_scene(_write(tmp_path, text))


def test_truncated_file(tmp_path) -> None:
    text = json.dumps(_doc())
    p = _write(tmp_path, text[: len(text) // 2])
    with pytest.raises(SceneFormatError, match="not valid JSON"):
        io.load_scene(p)


def test_truncated_gzip(tmp_path) -> None:
    good = io.save_scene(tiny_scene(), tmp_path / "s.json.gz").read_bytes()
    p = tmp_path / "t.json.gz"
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(SceneFormatError, match="gzip"):
        io.load_scene(p)


def test_missing_file_and_directory(tmp_path) -> None:
    with pytest.raises(SceneFormatError, match="not found"):
        io.load_scene(tmp_path / "nope.json")
    with pytest.raises(SceneFormatError, match="directory"):
        io.load_scene(tmp_path)


# --------------------------------------------------------------------------------------------
# Fuzzing: nothing but SceneFormatError may escape the loader.

BASE_TEXT = json.dumps(_doc())
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=4),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner,
                                                                max_size=3),
    max_leaves=6,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            yield from _paths(v, prefix + (i,))


ALL_PATHS = [p for p in _paths(json.loads(BASE_TEXT)) if p]


def _load_only_format_errors(data: bytes) -> None:
    try:
        io.loads(data, source="fuzz.json")
    except SceneFormatError as err:
        assert str(err).startswith("fuzz.json")


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ALL_PATHS), json_values, st.booleans())
def test_fuzz_structural(path, value, delete) -> None:
    doc = json.loads(BASE_TEXT)
    node = doc
    for k in path[:-1]:
        node = node[k]
    if delete:
        if isinstance(node, dict):
            node.pop(path[-1])
        else:
            node.pop(path[-1])
    else:
        node[path[-1]] = copy.deepcopy(value)
    _load_only_format_errors(json.dumps(doc).encode())


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_bytes(data) -> None:
    raw = bytearray(BASE_TEXT.encode())
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(raw) - 1))
        op = data.draw(st.sampled_from(["flip", "delete", "insert", "truncate"]))
        if op == "flip":
            raw[i] = data.draw(st.integers(0, 255))
        elif op == "delete":
            del raw[i]
        elif op == "insert":
            raw.insert(i, data.draw(st.integers(0, 255)))
        else:
            del raw[i:]
        if not raw:
            break
    _load_only_format_errors(bytes(raw))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=64))
def test_fuzz_gzip_files(tmp_path_factory, blob) -> None:
    p = tmp_path_factory.mktemp("fz") / "f.json.gz"
    p.write_bytes(b"\x1f\x8b" + blob)
    try:
        io.load_scene(p)
    except SceneFormatError:
        pass


def test_gzip_with_bad_json(tmp_path) -> None:
    p = tmp_path / "x.json.gz"
    p.write_bytes(gzip.compress(b"{not json"))
    with pytest.raises(SceneFormatError, match="not valid JSON"):
        io.load_scene(p)
