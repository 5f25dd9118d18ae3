"""AV2 sensor-log importer against an independent parse of the raw files (quaternions rotated
by Hamilton products here, the importer uses matrices), and its bad-input errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from maple.data.av2_sensor import ANNOTATIONS, EGO_POSES, load_av2_sensor
from maple.data.importers import find_sources, import_scenes
from maple.errors import SceneFormatError
from maple.scene import io
from maple.scene.types import AgentType, validate_scene

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
LOG = REAL / "av2_sensor" / "3bffdcff-c3a7-38b6-a0f2-64196d130958"

pytestmark = pytest.mark.skipif(
    not (LOG / ANNOTATIONS).is_file(),
    reason=f"real AV2 sensor log not found under {REAL} (../shared/data/real of the repository)",
)


def _qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rotate(q, v):
    q = np.asarray(q) / np.linalg.norm(q)
    return _qmul(_qmul(q, np.r_[0.0, v]), q * np.array([1, -1, -1, -1]))[1:]


@pytest.fixture(scope="module")
def raw():
    ann = feather.read_table(LOG / ANNOTATIONS).to_pylist()
    poses = {r["timestamp_ns"]: r for r in feather.read_table(LOG / EGO_POSES).to_pylist()}
    return ann, poses


@pytest.fixture(scope="module")
def scene():
    return load_av2_sensor(LOG)


def test_facts_match_an_independent_parse(scene, raw):
    ann, poses = raw
    validate_scene(scene)
    ag = scene.agents
    stamps = sorted({r["timestamp_ns"] for r in ann})
    assert scene.num_steps == len(stamps) == 156 and scene.meta.source == "av2-sensor"
    tracks = {r["track_uuid"]: r["category"] for r in ann}
    assert ag.num_agents == len(tracks) == 116  # every category of this log is mapped
    ego = next(u for u, c in tracks.items() if c == "EGO_VEHICLE")
    assert ag.ids[scene.ego_index] == ego
    idx = {a: i for i, a in enumerate(ag.ids)}
    kinds = {"REGULAR_VEHICLE": AgentType.CAR, "EGO_VEHICLE": AgentType.CAR,
             "LARGE_VEHICLE": AgentType.TRUCK, "TRUCK": AgentType.TRUCK,
             "BOX_TRUCK": AgentType.TRUCK, "TRUCK_CAB": AgentType.TRUCK,
             "PEDESTRIAN": AgentType.PEDESTRIAN, "BOLLARD": AgentType.STATIC,
             "SIGN": AgentType.STATIC, "CONSTRUCTION_CONE": AgentType.STATIC}
    for u, c in tracks.items():
        assert ag.types[idx[u]] == kinds[c], c
    rng = np.random.default_rng(0)
    for r in rng.choice(ann, 300, replace=False):
        p = poses[r["timestamp_ns"]]
        qe = [p["qw"], p["qx"], p["qy"], p["qz"]]
        pos = _rotate(qe, [r["tx_m"], r["ty_m"], r["tz_m"]]) + [p["tx_m"], p["ty_m"], p["tz_m"]]
        fwd = _rotate(_qmul(qe, [r["qw"], r["qx"], r["qy"], r["qz"]]), [1.0, 0.0, 0.0])
        a, k = idx[r["track_uuid"]], stamps.index(r["timestamp_ns"])
        assert ag.valid[a, k]
        np.testing.assert_allclose(ag.states[a, k, :2], pos[:2], atol=1e-6)
        dyaw = np.angle(np.exp(1j * (ag.states[a, k, 2] - np.arctan2(fwd[1], fwd[0]))))
        assert abs(dyaw) < 1e-6
    for u in rng.choice(sorted(tracks), 20, replace=False):  # real sizes: the track's median
        rows = [r for r in ann if r["track_uuid"] == u]
        assert ag.length[idx[u]] == pytest.approx(np.median([r["length_m"] for r in rows]))
        assert ag.width[idx[u]] == pytest.approx(np.median([r["width_m"] for r in rows]))


def test_velocities_are_forward_differences_at_a_track_start(scene):
    ag, e = scene.agents, scene.ego_index
    xy = ag.states[e, :, :2]
    first = np.hypot(*(xy[1] - xy[0])) / 0.1
    assert ag.states[e, 0, 3] == pytest.approx(first, rel=1e-6)  # not half of it
    mid = np.hypot(*(xy[41] - xy[39])) / 0.2
    assert ag.states[e, 40, 3] == pytest.approx(mid, rel=1e-6)
    static = ag.types == AgentType.STATIC
    assert static.any() and (ag.states[static, :, 3] == 0).all()
    late = [a for a in range(ag.num_agents) if not ag.valid[a, 0] and ag.valid[a].sum() > 3
            and ag.types[a] == AgentType.CAR]
    for a in late[:5]:
        k = int(np.argmax(ag.valid[a]))
        step = np.hypot(*(ag.states[a, k + 1, :2] - ag.states[a, k, :2])) / 0.1
        assert abs(ag.states[a, k, 3]) == pytest.approx(step, rel=1e-6)


def test_map_centerlines_are_derived_from_the_boundaries(scene):
    d = json.loads(next((LOG / "map").glob("log_map_archive_*.json")).read_text())
    m = scene.map
    assert len(m.lanes) == len(d["lane_segments"]) == 211
    assert len(m.crosswalks) == len(d["pedestrian_crossings"])
    assert len(m.drivable_areas) == len(d["drivable_areas"])
    for ln in m.lanes[:50]:
        seg = d["lane_segments"][str(ln.id)]
        left = np.array([[p["x"], p["y"]] for p in seg["left_lane_boundary"]])
        right = np.array([[p["x"], p["y"]] for p in seg["right_lane_boundary"]])
        np.testing.assert_allclose(ln.centerline[0], (left[0] + right[0]) / 2, atol=1e-6)
        np.testing.assert_allclose(ln.centerline[-1], (left[-1] + right[-1]) / 2, atol=1e-6)
        assert sorted(ln.successors) == sorted(j for j in seg["successors"]
                                               if str(j) in d["lane_segments"])
    # the ego drives on its lanes: its route is close to its path
    ego = scene.agents.states[scene.ego_index, :, :2]
    dist = np.min(np.hypot(*(ego[:, None] - scene.route[None]).transpose(2, 0, 1)), axis=1)
    assert np.median(dist) < 1.0


def test_import_cli_and_round_trip(tmp_path, scene):
    assert find_sources("av2-sensor", LOG.parent) == [LOG]
    assert find_sources("av2-sensor", LOG / ANNOTATIONS) == [LOG]
    assert io.dumps(io.loads(io.dumps(scene))) == io.dumps(scene)
    r = subprocess.run([str(Path(sys.executable).parent / "maple"), "scenes", "import",
                        "--format", "av2-sensor", str(LOG.parent), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    files = io.scene_files(tmp_path)
    assert [f.name for f in files] == [f"{LOG.name}.json.gz"]
    assert io.dumps(io.load_scene(files[0])) == io.dumps(scene)


def _copy_log(tmp_path: Path) -> Path:
    out = tmp_path / LOG.name
    shutil.copytree(LOG, out)
    return out


def test_bad_input(tmp_path):
    log = _copy_log(tmp_path)
    t = feather.read_table(log / ANNOTATIONS)
    feather.write_feather(t.drop_columns(["qw"]), log / ANNOTATIONS)
    with pytest.raises(SceneFormatError, match="missing column") as e:
        load_av2_sensor(log)
    assert e.value.field == "qw" and Path(e.value.source).name == ANNOTATIONS
    # a stamp without an ego pose
    p = feather.read_table(LOG / EGO_POSES)
    keep = np.array(p.column("timestamp_ns").to_numpy()) != t.column("timestamp_ns")[0].as_py()
    feather.write_feather(t, log / ANNOTATIONS)
    feather.write_feather(p.filter(pa.array(keep)), log / EGO_POSES)
    with pytest.raises(SceneFormatError, match="no ego pose"):
        load_av2_sensor(log)
    shutil.copyfile(LOG / EGO_POSES, log / EGO_POSES)
    (log / ANNOTATIONS).write_bytes((LOG / ANNOTATIONS).read_bytes()[:5000])  # truncated
    with pytest.raises(SceneFormatError, match="not a readable feather"):
        load_av2_sensor(log)
    shutil.copyfile(LOG / ANNOTATIONS, log / ANNOTATIONS)
    shutil.rmtree(log / "map")
    with pytest.raises(SceneFormatError, match="log_map_archive"):
        import_scenes("av2-sensor", log)
