"""Finite but absurd scene values and oversized files are refused at load (maple.limits), with
the file, the field and the limit named, before memory is spent on them."""

from __future__ import annotations

import gzip
import json
import time
import tracemalloc

import numpy as np
import pytest

from maple.errors import SceneFormatError
from maple.limits import override_limits
from maple.scene import io
from maple.scene.bounds import check_scene_bounds
from tests.helpers import tiny_scene


@pytest.fixture
def doc() -> dict:
    return json.loads(io.dumps(tiny_scene(num_steps=11, num_agents=3)))


def _load(tmp_path, doc: dict, name: str = "s.json"):
    p = tmp_path / name
    data = json.dumps(doc).encode()
    p.write_bytes(gzip.compress(data) if name.endswith(".gz") else data)
    return p, io.load_scene(p)


def _refused(tmp_path, doc: dict, field: str, env: str, name: str = "s.json") -> str:
    with pytest.raises(SceneFormatError) as e:
        _load(tmp_path, doc, name)
    msg = str(e.value)
    assert msg.startswith(str(tmp_path / name) + ": " + field + ": "), msg
    assert env in msg, msg
    return msg


@pytest.mark.parametrize("key,value,field,env", [
    ("x", 1e300, "agents[1].x[4]", "MAPLE_MAX_ABS_POSITION_M"),
    ("y", -2e6, "agents[1].y[4]", "MAPLE_MAX_ABS_POSITION_M"),
    ("yaw", 1e300, "agents[1].yaw[4]", "MAPLE_MAX_ABS_YAW_RAD"),
    ("speed", 1e300, "agents[1].speed[4]", "MAPLE_MAX_SPEED_MPS"),
    ("speed", -101.0, "agents[1].speed[4]", "MAPLE_MAX_SPEED_MPS"),
    ("accel", 5e3, "agents[1].accel[4]", "MAPLE_MAX_ACCEL_MPS2"),
])
def test_agent_state_beyond_its_limit(tmp_path, doc, key, value, field, env) -> None:
    doc["agents"][1][key][4] = value
    msg = _refused(tmp_path, doc, field, env)
    assert f"{value:.6g}" in msg


def test_values_at_the_limit_load(tmp_path, doc) -> None:
    doc["agents"][1]["x"][4] = 1e6
    doc["agents"][1]["speed"][4] = -100.0
    doc["agents"][1]["length"] = 30.0
    _, scene = _load(tmp_path, doc)
    assert scene.agents.states[1, 4, 0] == 1e6


def test_invalid_steps_are_bounded_too(tmp_path, doc) -> None:
    doc["agents"][2]["valid"][3] = 0
    doc["agents"][2]["x"][3] = 1e15  # the x1e15 ego of the issue, at a padding step
    _refused(tmp_path, doc, "agents[2].x[3]", "MAPLE_MAX_ABS_POSITION_M")


@pytest.mark.parametrize("key", ["length", "width"])
def test_agent_size(tmp_path, doc, key) -> None:
    doc["agents"][0][key] = 1e15
    _refused(tmp_path, doc, f"agents[0].{key}", "MAPLE_MAX_SIZE_M")


def test_huge_lane_points(tmp_path, doc) -> None:
    doc["map"]["lanes"][1]["centerline"][2][1] = 1e200
    msg = _refused(tmp_path, doc, "map.lanes[1].centerline[2]", "MAPLE_MAX_ABS_POSITION_M")
    assert "|y|" in msg


@pytest.mark.parametrize("path,field", [
    (("map", "traffic_lights", 0, "position"), "map.traffic_lights[0].position"),
    (("map", "stop_signs", 0, "position"), "map.stop_signs[0].position"),
])
def test_map_positions(tmp_path, doc, path, field) -> None:
    obj = doc
    for k in path:
        obj = obj[k]
    obj[0] = -3e7
    _refused(tmp_path, doc, field, "MAPLE_MAX_ABS_POSITION_M")


def test_route_point(tmp_path, doc) -> None:
    doc["ego"]["route"][0][0] = 5e6
    _refused(tmp_path, doc, "ego.route[0]", "MAPLE_MAX_ABS_POSITION_M")


def test_lane_speed_limit(tmp_path, doc) -> None:
    doc["map"]["lanes"][0]["speed_limit"] = 1e300
    _refused(tmp_path, doc, "map.lanes[0].speed_limit", "MAPLE_MAX_SPEED_MPS")


@pytest.mark.parametrize("dt", [1e-300, 0.001, 5.0])
def test_dt_out_of_range(tmp_path, doc, dt) -> None:
    doc["meta"]["dt"] = dt
    msg = _refused(tmp_path, doc, "meta.dt", "MAPLE_MIN_DT_S")
    assert "0.01 .. 1 s" in msg


@pytest.mark.parametrize("steps", [0, 100_001, 10**15])
def test_num_steps_out_of_range(tmp_path, doc, steps) -> None:
    doc["num_steps"] = steps
    with pytest.raises(SceneFormatError, match="num_steps"):
        _load(tmp_path, doc)


def test_planner_outside_the_pool(tmp_path, doc) -> None:
    doc["agents"][1]["planner"] = 500
    msg = _refused(tmp_path, doc, "agents[1].planner", "MAPLE_MAX_PLANNERS")
    assert "500" in msg and "0 .. 63" in msg
    doc["agents"][1]["planner"] = 63
    assert _load(tmp_path, doc)[1].agents.planner[1] == 63


def test_raising_a_limit_lets_the_scene_load(tmp_path, doc) -> None:
    doc["agents"][1]["speed"][4] = 150.0
    with pytest.raises(SceneFormatError):
        _load(tmp_path, doc)
    with override_limits(max_speed_mps=200):
        assert _load(tmp_path, doc)[1].agents.states[1, 4, 3] == 150.0


def test_validate_applies_the_bounds_to_built_scenes() -> None:
    scene = tiny_scene()
    scene.agents.states[0, 5, 3] = 1e9
    with pytest.raises(SceneFormatError, match=r"agents\[0\]\.speed\[5\]"):
        scene.validate()
    scene.agents.states[0, 5, 3] = 10.0
    check_scene_bounds(scene)  # no error


# -- memory: counts and sizes are checked before anything large is built ----------------------


def test_agent_count_is_checked_before_arrays_are_built(tmp_path, doc, monkeypatch) -> None:
    """100k agents (the issue's 4.4 GB `info`): refused on the list's length, before the
    (A, S, 5) state array exists."""
    doc["agents"] = [doc["agents"][1]] * 100_000
    doc["num_steps"] = 11
    calls = []
    real_zeros = np.zeros
    monkeypatch.setattr(np, "zeros", lambda *a, **k: calls.append(a) or real_zeros(*a, **k))
    with pytest.raises(SceneFormatError) as e:
        io.scene_from_dict(doc)
    assert "agents: 100,000 is more than the limit of 5,000" in str(e.value)
    assert "--max-agents" in str(e.value)
    assert not any(a and a[0] == (100_000, 11, 5) for a in calls)


def test_agents_times_steps_is_bounded(doc) -> None:
    doc["num_steps"] = 100_000
    doc["agents"] = [doc["agents"][0]] * 60
    with pytest.raises(SceneFormatError, match="agents x num_steps: 6,000,000"):
        io.scene_from_dict(doc)


def test_gzip_bomb_stops_at_the_limit_cheaply(tmp_path) -> None:
    """A small gzip file that decompresses to 200 MiB: refused after reading at most the limit
    (1 MiB here), in little time and memory."""
    p = tmp_path / "bomb.json.gz"
    with gzip.open(p, "wb", compresslevel=9) as f:
        f.write(b"[")
        zeros = b"0," * (1 << 20)
        for _ in range(100):
            f.write(zeros)
        f.write(b"0]")
    assert p.stat().st_size < 1 << 20
    with override_limits(max_decompressed_mb=1):
        tracemalloc.start()
        t0 = time.perf_counter()
        with pytest.raises(SceneFormatError) as e:
            io.load_scene(p)
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert str(p) in str(e.value) and "limit of 1 MiB" in str(e.value)
    assert "--max-decompressed-mb" in str(e.value)
    assert peak < 8 * 2**20, peak
    assert seconds < 5


def test_plain_file_above_the_limit_is_not_read_whole(tmp_path, doc) -> None:
    p = tmp_path / "big.json"
    p.write_text(json.dumps(doc) + " " * (3 * 2**20))
    with override_limits(max_decompressed_mb=1):
        tracemalloc.start()
        with pytest.raises(SceneFormatError, match="file holds more than the limit of 1 MiB"):
            io.load_scene(p)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 3 * 2**20, peak
    io.load_scene(p)  # within the default limit


def test_truncated_gzip_is_a_format_error(tmp_path, doc) -> None:
    p = tmp_path / "s.json.gz"
    data = gzip.compress(json.dumps(doc).encode())
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(SceneFormatError, match="corrupt or truncated gzip"):
        io.load_scene(p)


def test_a_huge_limit_does_not_preallocate(tmp_path, doc) -> None:
    """--max-decompressed-mb 1e12 once made the reader allocate a buffer of the limit's size
    (MemoryError, found by tests/fuzz): the file's own size is read."""
    p, _ = _load(tmp_path, doc)
    with override_limits(max_decompressed_mb=1e12):
        tracemalloc.start()
        io.load_scene(p)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 32 * 2**20, peak


def test_a_device_is_read_no_further_than_the_limit() -> None:
    with override_limits(max_decompressed_mb=2):
        t0 = time.perf_counter()
        with pytest.raises(SceneFormatError, match="/dev/zero: file holds more than"):
            io.load_scene("/dev/zero")
        assert time.perf_counter() - t0 < 5
