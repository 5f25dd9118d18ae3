"""Fuzzed scene files: a valid scene's JSON mutated (wrong types, missing keys, huge / NaN / inf
numbers, wrong shapes, grown lists, truncated or corrupt gzip) is either loaded as a scene that
passes validation and the limits, or refused with one SceneFormatError naming the file. Nothing
else escapes, neither from the loader nor from what `maple scenes info` does with the scene."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maple.errors import MapleInputError, SceneFormatError
from maple.limits import current
from maple.scene import io
from tests.helpers import tiny_scene

BASE = json.loads(io.dumps(tiny_scene(num_steps=6, num_agents=3)))
FUZZ = settings(max_examples=250, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

NASTY_NUMBERS = [1e300, -1e300, 1e-300, 5e-324, 1e15, -1e15, 1e6 + 1, 0, -1, 2**63, -(2**63),
                 10**30, float("nan"), float("inf"), float("-inf"), 0.5, 101.0, 31.0]
scalars = (st.none() | st.booleans() | st.sampled_from(NASTY_NUMBERS)
           | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=6) | st.sampled_from(["car", "ego", "red", "lanefollow", "auto"]))
json_values = st.recursive(scalars, lambda c: st.lists(c, max_size=4)
                           | st.dictionaries(st.text(max_size=5), c, max_size=3), max_leaves=6)


@st.composite
def mutated_docs(draw) -> Any:
    doc = json.loads(json.dumps(BASE))
    for _ in range(draw(st.integers(1, 3))):
        # a random walk from the root: every top-level section is as likely as the map points
        parent = doc
        while True:
            keys = list(parent) if isinstance(parent, dict) else list(range(len(parent)))
            k = draw(st.sampled_from(keys))
            v = parent[k]
            if isinstance(v, dict | list) and v and draw(st.integers(0, 3)) > 0:
                parent = v
                continue
            break
        op = draw(st.sampled_from(["replace", "delete", "wrap", "stringify", "scale", "grow",
                                   "shrink", "swap_type"]))
        if op == "replace":
            parent[k] = draw(json_values)
        elif op == "delete":
            del parent[k]
        elif op == "wrap":
            parent[k] = [v]
        elif op == "stringify":
            parent[k] = json.dumps(v)
        elif op == "scale" and isinstance(v, int | float) and not isinstance(v, bool):
            parent[k] = v * draw(st.sampled_from([1e15, 1e300, -1e6, 1e-300, 0]))
        elif op == "scale" and isinstance(v, list) and v and all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            f = draw(st.sampled_from([1e15, 1e300, -1e9]))
            parent[k] = [x * f for x in v]
        elif op == "grow" and isinstance(v, list):
            parent[k] = v * draw(st.integers(2, 40))
        elif op == "shrink" and isinstance(v, list):
            parent[k] = v[: draw(st.integers(0, max(0, len(v) - 1)))]
        elif op == "swap_type":
            parent[k] = {} if isinstance(v, list) else [] if isinstance(v, dict) else str(v)
    return doc


def _write(tmp: Path, doc: Any, how: str, cut: float) -> Path:
    text = json.dumps(doc, allow_nan=True).encode()
    if how == "json":
        p = tmp / "scene.json"
        p.write_bytes(text)
    elif how == "json-cut":
        p = tmp / "scene.json"
        p.write_bytes(text[: int(len(text) * cut)])
    else:
        p = tmp / "scene.json.gz"
        data = gzip.compress(text, mtime=0)
        if how == "gz-cut":
            data = data[: int(len(data) * cut)]
        elif how == "gz-flip":
            i = int((len(data) - 1) * cut)
            data = data[:i] + bytes([data[i] ^ 0x55]) + data[i + 1:]
        p.write_bytes(data)
    return p


def _check_accepted(scene) -> None:
    """A scene the loader accepts is valid and within every limit."""
    scene.validate()
    lim = current()
    ag = scene.agents
    assert 1 <= ag.num_steps <= lim.max_steps and ag.num_agents <= lim.max_agents
    assert lim.min_dt_s <= scene.meta.dt <= lim.max_dt_s
    assert np.all(np.abs(ag.states[..., :2]) <= lim.max_abs_position_m)
    assert np.all(np.abs(ag.states[..., 2]) <= lim.max_abs_yaw_rad)
    assert np.all(np.abs(ag.states[..., 3]) <= lim.max_speed_mps)
    assert np.all(np.abs(ag.states[..., 4]) <= lim.max_accel_mps2)
    for lane in scene.map.lanes:
        assert np.all(np.abs(lane.centerline) <= lim.max_abs_position_m)
    assert np.all(ag.length <= lim.max_size_m) and np.all(ag.planner < lim.max_planners)


@FUZZ
@given(doc=mutated_docs(), how=st.sampled_from(["json", "json-cut", "gz", "gz-cut", "gz-flip"]),
       cut=st.floats(0.0, 1.0))
def test_mutated_scene_files_load_or_raise_scene_format_error(tmp_path, doc, how, cut) -> None:
    from maple.cli import _roles
    from maple.scene.summary import format_summary, scene_summary

    p = _write(tmp_path, doc, how, cut)
    try:
        scene = io.load_scene(p)
    except SceneFormatError as err:
        assert str(err).startswith(str(p) + ": "), str(err)
        assert "\n" not in str(err)
        return
    _check_accepted(scene)
    # what `maple scenes info` does with it: only the project's error may escape
    try:
        format_summary(scene_summary(scene, _roles(scene)))
    except MapleInputError:
        pass


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=300), st.booleans())
def test_random_bytes_are_a_scene_format_error(data, gz) -> None:
    try:
        io.loads(gzip.compress(data) if gz else data, source="<fuzz>")
    except SceneFormatError as err:
        assert "<fuzz>" in str(err)


@settings(max_examples=40, deadline=None)
@given(json_values)
def test_arbitrary_json_documents(value) -> None:
    try:
        io.scene_from_dict(value)
    except SceneFormatError:
        pass
    else:
        pytest.fail(f"accepted {value!r}")


@settings(max_examples=150, deadline=None)
@given(agent=st.integers(0, 2), key=st.sampled_from(["x", "y", "yaw", "speed", "accel", "length",
                                                     "width", "planner", "valid", "type"]),
       step=st.integers(0, 5), value=scalars)
def test_one_nasty_agent_value(agent, key, step, value) -> None:
    """One value of one agent replaced: loaded within the limits, or refused naming that
    agent's field."""
    doc = json.loads(json.dumps(BASE))
    ad = doc["agents"][agent]
    if isinstance(ad[key], list):
        ad[key][step] = value
    else:
        ad[key] = value
    try:
        scene = io.loads(json.dumps(doc, allow_nan=True), source="f.json")
    except SceneFormatError as err:
        assert str(err).startswith("f.json: "), str(err)
        assert f"agents[{agent}]" in str(err) or "<json>" in str(err) or "agents." in str(err)
        return
    _check_accepted(scene)
