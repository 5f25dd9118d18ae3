"""Argoverse 2 loader: facts of the real sample, kinematics, route, and corrupted inputs."""

from __future__ import annotations

import collections
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from maple.data.av2 import load_av2, load_av2_map
from maple.errors import SceneFormatError
from maple.scene import io
from maple.scene.types import AgentType, Command, LaneType, validate_scene

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
SID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
PARQUET = REAL / "av2" / f"scenario_{SID}.parquet"
MAP = REAL / "av2" / f"log_map_archive_{SID}.json"

pytestmark = pytest.mark.skipif(
    not PARQUET.is_file() or not MAP.is_file(),
    reason=f"real AV2 sample not found under {REAL} (../shared/data/real of the repository)",
)


@pytest.fixture(scope="module")
def scene():
    return load_av2(PARQUET)


def test_real_sample_facts(scene):
    validate_scene(scene)
    assert scene.num_steps == 110
    assert scene.meta.source == "av2" and scene.meta.scene_id == SID
    assert scene.meta.town == "austin" and "austin" in scene.meta.description
    assert scene.meta.scenario_type == "Unlabeled"
    assert scene.agents.ids[scene.ego_index] == "AV"
    # 58 tracks, 2 of them background (dropped)
    assert scene.agents.num_agents == 56
    counts = collections.Counter(scene.agents.types.tolist())
    # README: 32 vehicles, 8 static objects, 12 pedestrians, 4 riderless bicycles
    assert counts == {int(AgentType.CAR): 32, int(AgentType.STATIC): 8,
                      int(AgentType.PEDESTRIAN): 12, int(AgentType.CYCLIST): 4}
    lanes = scene.map.lanes
    assert len(lanes) == 71
    assert sum(ln.lane_type == LaneType.VEHICLE for ln in lanes) == 34
    assert sum(ln.lane_type == LaneType.BIKE for ln in lanes) == 37
    assert sum(ln.is_intersection for ln in lanes) == 32
    assert len(scene.map.crosswalks) == 6
    assert len(scene.map.drivable_areas) == 2
    assert scene.map.traffic_lights == [] and scene.map.stop_signs == []


def test_round_trip(scene):
    text = io.dumps(scene)
    again = io.loads(text)
    assert io.dumps(again) == text


def test_valid_flags_match_rows(scene):
    t = pq.read_table(PARQUET, columns=["track_id", "timestep"]).to_pydict()
    rows = collections.Counter(t["track_id"])
    for a, tid in enumerate(scene.agents.ids):
        assert scene.agents.valid[a].sum() == rows[tid]
    # acceleration and speed are zero where an agent is not observed
    inv = ~scene.agents.valid
    assert np.all(scene.agents.states[..., 3][inv] == 0)
    assert np.all(scene.agents.states[..., 4][inv] == 0)


def test_ego_moves_plausibly(scene):
    ego = scene.ego_states
    assert scene.agents.valid[scene.ego_index].all()
    assert np.all(np.abs(ego[:, 3]) < 40.0)
    assert np.all(np.abs(ego[:, 4]) < 15.0)
    d = np.diff(ego[:, :2], axis=0)
    moving = np.hypot(*d.T) > 0.2
    assert moving.sum() > 50
    heading = np.arctan2(d[moving, 1], d[moving, 0])
    err = np.angle(np.exp(1j * (heading - ego[:-1, 2][moving])))
    assert np.abs(err).max() < 0.2
    # speed agrees with displacement
    disp_speed = np.hypot(*d.T) / 0.1
    assert np.abs(disp_speed - ego[:-1, 3]).mean() < 0.5


def test_route_follows_lanes(scene):
    assert scene.route_lanes, "the ego's lanes should be found"
    lane = {ln.id: ln for ln in scene.map.lanes}
    for a, b in zip(scene.route_lanes, scene.route_lanes[1:], strict=False):
        assert b in lane[a].successors or b in (lane[a].left_neighbor, lane[a].right_neighbor)
    assert all(lane[i].lane_type != LaneType.BIKE for i in scene.route_lanes)
    ego = scene.ego_states
    assert np.allclose(scene.route[0], ego[0, :2]) and np.allclose(scene.route[-1], ego[-1, :2])
    gaps = np.hypot(*np.diff(scene.route, axis=0).T)
    assert np.all(gaps[:-1] >= 1.0 - 1e-9)
    assert set(scene.commands.tolist()) <= {int(c) for c in Command}
    # the log starts inside an intersection lane that goes straight
    first = lane[scene.route_lanes[0]]
    assert first.is_intersection and scene.commands[0] == Command.STRAIGHT
    assert scene.commands[-1] == Command.LANEFOLLOW


def test_map_references_exist(scene):
    known = {ln.id for ln in scene.map.lanes}
    for ln in scene.map.lanes:
        assert set(ln.successors) <= known and set(ln.predecessors) <= known
    raw = json.loads(MAP.read_text())
    dropped = sum(1 for ld in raw["lane_segments"].values()
                  for j in ld["successors"] if j not in known)
    kept = sum(len(ln.successors) for ln in scene.map.lanes)
    total = sum(len(ld["successors"]) for ld in raw["lane_segments"].values())
    assert kept + dropped == total


# --------------------------------------------------------------------------------------------
# Bad input: every failure is a SceneFormatError naming the file and the column / field.


def _scenario_copy(tmp_path: Path, table: pa.Table | None = None, with_map: bool = True) -> Path:
    p = tmp_path / f"scenario_{SID}.parquet"
    if table is None:
        shutil.copyfile(PARQUET, p)
    else:
        pq.write_table(table, p)
    if with_map:
        shutil.copyfile(MAP, tmp_path / MAP.name)
    return p


def _expect(path: Path, field: str | None, fn=load_av2) -> SceneFormatError:
    with pytest.raises(SceneFormatError) as info:
        fn(path)
    err = info.value
    assert err.source is not None and Path(err.source).name == path.name
    if field is not None:
        assert err.field is not None and field in err.field, str(err)
    return err


def test_truncated_parquet(tmp_path):
    p = tmp_path / f"scenario_{SID}.parquet"
    p.write_bytes(PARQUET.read_bytes()[: PARQUET.stat().st_size // 2])
    shutil.copyfile(MAP, tmp_path / MAP.name)
    _expect(p, None)


def test_empty_parquet_file(tmp_path):
    p = tmp_path / f"scenario_{SID}.parquet"
    p.write_bytes(b"")
    shutil.copyfile(MAP, tmp_path / MAP.name)
    _expect(p, None)


@pytest.mark.parametrize("column", ["heading", "track_id", "position_x", "timestep"])
def test_missing_column(tmp_path, column):
    t = pq.read_table(PARQUET)
    p = _scenario_copy(tmp_path, t.drop_columns([column]))
    _expect(p, column)


def test_nan_position(tmp_path):
    t = pq.read_table(PARQUET)
    x = t.column("position_x").to_numpy().copy()
    x[7] = np.nan
    t = t.set_column(t.column_names.index("position_x"), "position_x", pa.array(x))
    _expect(_scenario_copy(tmp_path, t), "position_x")


def test_wrong_column_type(tmp_path):
    t = pq.read_table(PARQUET)
    h = pa.array([str(v) for v in t.column("heading").to_pylist()])
    t = t.set_column(t.column_names.index("heading"), "heading", h)
    _expect(_scenario_copy(tmp_path, t), "heading")


def test_null_values(tmp_path):
    t = pq.read_table(PARQUET)
    v = t.column("velocity_x").to_pylist()
    v[3] = None
    t = t.set_column(t.column_names.index("velocity_x"), "velocity_x", pa.array(v))
    _expect(_scenario_copy(tmp_path, t), "velocity_x")


def test_no_ego_track(tmp_path):
    t = pq.read_table(PARQUET)
    ids = ["XX" if v == "AV" else v for v in t.column("track_id").to_pylist()]
    t = t.set_column(t.column_names.index("track_id"), "track_id", pa.array(ids))
    err = _expect(_scenario_copy(tmp_path, t), "track_id")
    assert "ego" in str(err)


def test_no_rows(tmp_path):
    t = pq.read_table(PARQUET).slice(0, 0)
    _expect(_scenario_copy(tmp_path, t), None)


def test_duplicate_rows(tmp_path):
    t = pq.read_table(PARQUET)
    t = pa.concat_tables([t, t.slice(0, 1)])
    _expect(_scenario_copy(tmp_path, t), "timestep")


def test_missing_map_file(tmp_path):
    p = _scenario_copy(tmp_path, with_map=False)
    err = _expect(p, "map")
    assert "map" in str(err)


def test_explicit_missing_map(tmp_path):
    p = _scenario_copy(tmp_path, with_map=False)
    with pytest.raises(SceneFormatError, match="missing map file"):
        load_av2(p, tmp_path / "nope.json")


def _map_copy(tmp_path: Path, text: str) -> Path:
    p = tmp_path / MAP.name
    p.write_text(text)
    return p


def test_truncated_map(tmp_path):
    raw = MAP.read_text()
    _expect(_map_copy(tmp_path, raw[: len(raw) // 3]), None, load_av2_map)


@pytest.mark.parametrize("section", ["lane_segments", "pedestrian_crossings", "drivable_areas"])
def test_map_missing_section(tmp_path, section):
    d = json.loads(MAP.read_text())
    del d[section]
    _expect(_map_copy(tmp_path, json.dumps(d)), section, load_av2_map)


def test_map_bad_lane_fields(tmp_path):
    d = json.loads(MAP.read_text())
    key = next(iter(d["lane_segments"]))
    d["lane_segments"][key]["centerline"][0]["x"] = "east"
    _expect(_map_copy(tmp_path, json.dumps(d)), f"lane_segments[{key}].centerline[0].x",
            load_av2_map)
    d = json.loads(MAP.read_text())
    del d["lane_segments"][key]["successors"]
    _expect(_map_copy(tmp_path, json.dumps(d)), "successors", load_av2_map)
    d = json.loads(MAP.read_text())
    d["lane_segments"][key]["centerline"] = d["lane_segments"][key]["centerline"][:1]
    _expect(_map_copy(tmp_path, json.dumps(d)), "centerline", load_av2_map)


def test_map_nan_token(tmp_path):
    raw = MAP.read_text().replace('"x": -438.53', '"x": NaN', 1)
    assert "NaN" in raw
    _expect(_map_copy(tmp_path, raw), None, load_av2_map)


def test_map_not_an_object(tmp_path):
    _expect(_map_copy(tmp_path, "[1, 2, 3]"), "<root>", load_av2_map)


def test_corrupted_positions_are_flagged(tmp_path):
    """A corrupted position (as 200 flipped bytes gave: a 1,465 m jump) imports, and is flagged
    as implausible motion where it happens; the clean sample has no flag; a dropped type is
    named in the notes."""
    from maple.scene.plausibility import implausible_motion

    clean = load_av2(PARQUET, MAP)
    assert implausible_motion(clean) == []
    assert any("'background'" in n for n in clean.meta.notes)
    t = pq.read_table(PARQUET)
    x = t.column("position_x").to_numpy().copy()
    tid = t.column("track_id").to_pylist()
    ts = t.column("timestep").to_numpy()
    row = next(i for i in range(len(x)) if tid[i] != "AV" and 10 < ts[i] < 90
               and t.column("object_type")[i].as_py() == "vehicle")
    x[row] += 1465.0
    t = t.set_column(t.column_names.index("position_x"), "position_x", pa.array(x))
    sc = load_av2(_scenario_copy(tmp_path, t))
    flags = implausible_motion(sc)
    assert {(f.agent_id, f.kind, f.step) for f in flags} == {
        (tid[row], "jump", int(ts[row])), (tid[row], "jump", int(ts[row]) + 1)}
    assert all(f.value > 1000 for f in flags)


def test_track_count_is_checked_before_arrays_are_built():
    """More tracks than ``max_agents`` (the real sample has 56 kept): refused naming the file,
    before the (A, S, 5) state array is built."""
    from maple.limits import override_limits

    with override_limits(max_agents=55):
        with pytest.raises(SceneFormatError) as e:
            load_av2(PARQUET)
    assert str(PARQUET) in str(e.value) and "track_id: 56 is more than the limit of 55" in str(
        e.value)
