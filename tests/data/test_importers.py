"""``import_scenes``: path discovery per format and clear errors; and the shared route /
kinematics helpers of :mod:`maple.data.route` that every importer uses."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from maple.data import route as rt
from maple.data.importers import FORMATS, find_sources, import_scenes
from maple.errors import MapleInputError, SceneFormatError
from maple.scene import io
from maple.scene.types import Command, Lane
from tests.data.b2d_fixture import write_clip
from tests.helpers import straight_lane

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
SID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
AV2_PARQUET = REAL / "av2" / f"scenario_{SID}.parquet"
AV2_MAP = REAL / "av2" / f"log_map_archive_{SID}.json"
WOMD = REAL / "womd" / "tfrecord-00000-of-01000_325.json"

needs_real = pytest.mark.skipif(
    not (AV2_PARQUET.is_file() and AV2_MAP.is_file() and WOMD.is_file()),
    reason=f"real samples not found under {REAL} (../shared/data/real of the repository)",
)


def test_formats():
    assert FORMATS == ("av2", "womd", "bench2drive", "av2-sensor", "commonroad")


def test_unknown_format(tmp_path):
    with pytest.raises(MapleInputError, match="unknown format 'nuplan'"):
        import_scenes("nuplan", tmp_path)


@pytest.mark.parametrize("fmt", FORMATS)
def test_missing_path(tmp_path, fmt):
    with pytest.raises(MapleInputError, match="no such file"):
        import_scenes(fmt, tmp_path / "absent")


@pytest.mark.parametrize("fmt", FORMATS)
def test_path_matching_nothing(tmp_path, fmt):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(MapleInputError, match="found for format") as info:
        import_scenes(fmt, tmp_path)
    assert not isinstance(info.value, SceneFormatError)
    with pytest.raises(MapleInputError):
        import_scenes(fmt, tmp_path / "notes.txt")


@needs_real
def test_av2_file_folder_and_split(tmp_path):
    (s,) = import_scenes("av2", AV2_PARQUET)
    assert s.meta.source == "av2"
    scen = tmp_path / "split" / SID
    scen.mkdir(parents=True)
    shutil.copyfile(AV2_PARQUET, scen / AV2_PARQUET.name)
    shutil.copyfile(AV2_MAP, scen / AV2_MAP.name)
    assert find_sources("av2", scen) == [scen / AV2_PARQUET.name]
    (a,) = import_scenes("av2", scen)
    (b,) = import_scenes("av2", tmp_path / "split")
    assert io.dumps(a) == io.dumps(b) == io.dumps(s)


@needs_real
def test_av2_missing_map_in_folder(tmp_path):
    shutil.copyfile(AV2_PARQUET, tmp_path / AV2_PARQUET.name)
    with pytest.raises(SceneFormatError, match="missing map file"):
        import_scenes("av2", tmp_path)


@needs_real
def test_womd_file_and_folder(tmp_path):
    (s,) = import_scenes("womd", WOMD)
    assert s.num_steps == 91
    shutil.copyfile(WOMD, tmp_path / "a.json")
    shutil.copyfile(WOMD, tmp_path / "b.json")
    (tmp_path / "valid_files.json").write_text('{"a.json": []}')
    scenes = import_scenes("womd", tmp_path)
    assert len(scenes) == 2


@needs_real
def test_womd_bad_file_in_folder(tmp_path):
    shutil.copyfile(WOMD, tmp_path / "a.json")
    (tmp_path / "b.json").write_text("{")
    with pytest.raises(SceneFormatError) as info:
        import_scenes("womd", tmp_path)
    assert Path(info.value.source).name == "b.json"


def test_bench2drive_clip_and_folder(tmp_path):
    c1 = write_clip(tmp_path, num_frames=3, name="Accident_Town03_Route1_Weather0")
    write_clip(tmp_path, num_frames=4, name="HighwayExit_Town06_Route2_Weather1")
    (tmp_path / "not_a_clip").mkdir()
    (s,) = import_scenes("bench2drive", c1)
    assert s.meta.scenario_type == "Accident"
    scenes = import_scenes("bench2drive", tmp_path)
    assert [x.meta.scenario_type for x in scenes] == ["Accident", "HighwayExit"]
    assert [x.num_steps for x in scenes] == [3, 4]


# --------------------------------------------------------------------------------------------
# The shared route / kinematics helpers every importer uses (maple.data.route).

def test_kinematics_helpers():
    assert np.all(np.abs(rt.wrap_angle(np.linspace(-10, 10, 101))) <= np.pi)
    assert float(rt.wrap_angle(-np.pi)) == np.pi
    assert rt.signed_speed(-3.0, 4.0, 0.0) == -5.0
    valid = np.array([1, 1, 1, 0, 1, 1, 1, 1], bool)
    speed = np.arange(8, dtype=float)
    acc = rt.accel_from_speed(speed, valid, 0.1)
    assert acc.tolist() == pytest.approx([0, 10, 0, 0, 0, 10, 10, 0])
    xy = np.stack([np.arange(8.0), np.zeros(8)], axis=1)
    vel = rt.velocity_from_positions(xy, valid, 0.1)
    assert vel[:, 0].tolist() == pytest.approx([10, 10, 10, 0, 10, 10, 10, 10])
    filled = rt.fill_invalid(np.array([0.0, 1.0, 99.0, 99.0, 99.0, 5.0]),
                             np.array([0, 1, 0, 0, 0, 1], bool))
    assert filled.tolist() == [1.0, 1.0, 1.0, 1.0, 5.0, 5.0]
    route = rt.thin_polyline(np.stack([np.linspace(0, 10, 101), np.zeros(101)], axis=1), 2.0)
    assert route[:, 0].tolist() == pytest.approx([0, 2, 4, 6, 8, 10])


def _drive(path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.gradient(path, axis=0)
    return path, np.arctan2(d[:, 1], d[:, 0]), np.ones(len(path), bool)


@pytest.mark.parametrize("with_neighbors", [True, False])
def test_lane_change_left(with_neighbors):
    kw0 = {"left_neighbor": 1} if with_neighbors else {}
    kw1 = {"right_neighbor": 0} if with_neighbors else {}
    lanes = [straight_lane(0, 0.0, **kw0), straight_lane(1, 3.5, **kw1)]
    x = np.linspace(0.0, 80.0, 81)
    y = np.interp(x, [0, 30, 45, 80], [0, 0, 3.5, 3.5])
    er = rt.ego_route(*_drive(np.stack([x, y], axis=1)), lanes)
    assert er.route_lanes == [0, 1]
    cmds = er.commands.tolist()
    assert Command.CHANGELANELEFT in cmds and Command.CHANGELANERIGHT not in cmds
    assert cmds[0] == Command.LANEFOLLOW and cmds[-1] == Command.LANEFOLLOW


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_turn_through_intersection(side):
    # approach east to (0, 0), quarter circle of radius 10 through an intersection, then
    # north (left, side = 1) or south (right, side = -1)
    a = np.linspace(0, np.pi / 2, 20)
    arc = np.stack([10 * np.sin(a), side * 10 * (1 - np.cos(a))], axis=1)
    lanes = [
        Lane(id=1, centerline=np.stack([np.linspace(-60, 0, 31), np.zeros(31)], axis=1),
             successors=[2]),
        Lane(id=2, centerline=arc, predecessors=[1], successors=[3], is_intersection=True),
        Lane(id=3, centerline=np.stack([np.full(31, 10.0), side * np.linspace(10, 70, 31)],
                                       axis=1), predecessors=[2]),
    ]
    path = np.concatenate([lanes[0].centerline[::2][:-1], arc[:-1], lanes[2].centerline[::2]])
    er = rt.ego_route(*_drive(path), lanes)
    assert er.route_lanes == [1, 2, 3]
    want = Command.LEFT if side > 0 else Command.RIGHT
    cmds = er.commands.tolist()
    assert cmds[0] == Command.LANEFOLLOW and cmds[-1] == Command.LANEFOLLOW
    first_turn = cmds.index(want)
    assert er.lane_steps[first_turn] == 1, "the turn is announced before the junction"


@needs_real
@pytest.mark.parametrize("rel,fmt", [
    ("womd/tfrecord-00000-of-01000_325.json", "womd"),
    (f"av2/scenario_{SID}.parquet", "av2"),
    (f"av2/log_map_archive_{SID}.json", "av2"),
    ("av2_sensor/3bffdcff-c3a7-38b6-a0f2-64196d130958", "av2-sensor"),
    ("commonroad/USA_Peach-4_8_T-1.xml", "commonroad"),
])
def test_scenes_info_on_a_raw_file_names_the_import_command(rel, fmt):
    """`scenes info` / `render` on a raw real-data file say what it looks like and how to
    import it (not "schema: missing key")."""
    import subprocess
    import sys

    path = REAL / rel
    if not path.exists():
        pytest.skip(f"{path} not found")
    maple = str(Path(sys.executable).parent / "maple")
    for cmd in (["info", str(path)], ["render", str(path), "-o", "/nonexistent-dir/x.png"]):
        r = subprocess.run([maple, "scenes", *cmd], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
        assert f"--format {fmt}" in r.stderr and "missing key" not in r.stderr
