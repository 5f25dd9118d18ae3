"""DAgger windows (maple.eval.dagger): a policy's drifted closed-loop states, relabelled by the
generator's expert."""

from __future__ import annotations

import numpy as np
import pytest

from maple.data.config import SampleConfig
from maple.data.recovery import read_windows, write_windows
from maple.errors import MapleInputError
from maple.eval.dagger import DaggerConfig, branch_points, offsets
from maple.scene.generator import generate_scene_report

CFG = SampleConfig()


@pytest.fixture(scope="module")
def scene():
    sc, rep = generate_scene_report("HighwayCutIn", 5)
    return sc, rep["attempts"] - 1


def test_offsets_in_the_logged_egos_frame():
    log = np.array([[0.0, 0.0, np.pi / 2, 10.0, 0.0]])  # heading north
    drive = np.array([[1.0, -2.0, np.pi / 2 + 0.1, 4.0, 0.0]])  # 2 m behind, 1 m to the right
    np.testing.assert_allclose(offsets(log, drive)[0], [-2.0, -1.0, 0.1, 4.0], atol=1e-9)


def test_branch_points_where_the_drive_drifted_most(scene):
    sc, _ = scene
    log = sc.agents.states[sc.ego_index]
    drive = log.copy()
    h = np.stack([-np.sin(log[:, 2]), np.cos(log[:, 2])], -1)  # the log's left
    drive[30:, :2] += 1.5 * h[30:]  # 1.5 m to the left from step 30 on
    drive[45:, 3] = 0.0  # and stopped from step 45 on (position held)
    drive[45:, :2] = drive[45, :2]
    pts = branch_points(sc, drive, 15, 5, CFG, DaggerConfig(branches=2))
    # the largest drifts are the latest replans that still start a window (7 s before the
    # end of the 15 s scene: 4 s of rollout and 3 s of supervision)
    from maple.data.samples import valid_windows

    last = valid_windows(sc, CFG)[-1]
    assert last == 80 and [p.step for p in pts] == [last - 5, last]
    for p in pts:
        assert p.speed == 0.0 and p.lateral > 0.0 and p.along < 0.0
    none = branch_points(sc, log.copy(), 15, 5, CFG, DaggerConfig())
    assert none == []  # the log itself: nothing drifted


def test_branched_windows_start_where_the_policy_was(scene):
    from maple.scene.generator import perturbed_scenes

    sc, att = scene
    log = sc.agents.states[sc.ego_index]
    drive = log.copy()
    drive[40:, 3] = 3.0  # much slower than the log
    p = branch_points(sc, drive, 15, 5, CFG, DaggerConfig(branches=1))[0]
    out = perturbed_scenes([("HighwayCutIn", 5, att, p)])[0]
    e = out.agents.states[out.ego_index, p.step]
    np.testing.assert_allclose(e[:2], drive[p.step, :2], atol=0.3)
    assert e[3] == pytest.approx(3.0, abs=1e-3)


def test_windows_folder_round_trip(tmp_path, scene):
    sc, _ = scene
    path = write_windows(tmp_path / "w", [(sc, [30, 33])], {"checkpoint": "x"})
    back = read_windows(tmp_path / "w")
    assert path.name == "windows.json" and len(back) == 1 and back[0][1] == [30, 33]
    assert back[0][0].meta.scene_id == sc.meta.scene_id
    with pytest.raises(MapleInputError, match="no windows.json"):
        read_windows(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "windows.json").write_text('{"windows": {"a.json.gz": "x"}}')
    with pytest.raises(MapleInputError, match="list of steps"):
        read_windows(tmp_path / "bad")
