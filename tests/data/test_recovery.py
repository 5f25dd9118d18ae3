"""Recovery windows (maple.data.recovery): the ego's state changed at a window start, the
generator's expert driving on from there."""

from __future__ import annotations

import numpy as np
import pytest

from maple.data.config import SampleConfig
from maple.data.dataset import SceneWindowDataset
from maple.data.recovery import RecoveryConfig, recovery_windows, safe_windows
from maple.data.route import input_route
from maple.geometry.planar import project
from maple.scene.batch import EgoPerturbation
from maple.scene.generator import generate_scene_report, perturbed_scenes
from maple.scene.io import dumps

CFG = SampleConfig()


@pytest.fixture(scope="module")
def highway():
    sc, rep = generate_scene_report("HighwayCutIn", 5)
    return sc, rep["attempts"] - 1


def _lateral(scene, xy):
    route = input_route(scene, CFG)
    return project(xy, route)[1]


def test_a_zero_perturbation_gives_the_log_byte_for_byte(highway):
    sc, att = highway
    same = perturbed_scenes([("HighwayCutIn", 5, att, EgoPerturbation(40))])[0]
    assert dumps(same) == dumps(sc)


def test_the_expert_steers_back_to_its_lane(highway):
    sc, att = highway
    t = 40
    out = perturbed_scenes([("HighwayCutIn", 5, att,
                             EgoPerturbation(t, lateral=1.0, heading=0.1, return_s=3.0))])[0]
    e0, e1 = sc.agents.states[0], out.agents.states[0]
    np.testing.assert_array_equal(e1[:t], e0[:t])  # the same drive up to the perturbation
    off0 = _lateral(sc, e0[t, :2])
    assert _lateral(out, e1[t, :2]) - off0 == pytest.approx(1.0, abs=0.05)
    assert e1[t, 2] - e0[t, 2] == pytest.approx(0.1, abs=0.02)
    back = t + 40  # 4 s later: back on the offset the log had
    assert abs(_lateral(out, e1[back, :2]) - _lateral(sc, e0[back, :2])) < 0.2


def test_from_rest_it_moves_off(highway):
    sc, att = highway
    t = 40
    out = perturbed_scenes([("HighwayCutIn", 5, att, EgoPerturbation(t, speed=0.0))])[0]
    v = out.agents.states[0, :, 3]
    assert v[t] == 0.0 and v[t + 30] > 2.0 and (np.diff(v[t:t + 30]) >= -1e-3).all()
    # the window at t starts at rest and its targets move off along the route
    ds = SceneWindowDataset([sc], CFG, extra=[(out, [t])])
    s = ds[len(ds) - 1]
    assert ds.num_extra == 1 and s.t == t and s.rollout[0, 0, 3] == 0.0
    fut = s.future[0, 0, :, :2]  # ego frame at t
    assert fut[-1, 0] > 2.0 and np.abs(fut[:, 1]).max() < 0.5


def test_recovery_windows_are_seeded_and_safe():
    from maple.scene.generator import generate_scenes

    pairs = list(generate_scenes(None, 4, 3, with_report=True))
    scenes = [sc for sc, _ in pairs]
    att = [r["attempts"] - 1 for _, r in pairs]
    cfg = RecoveryConfig(per_scene=2, windows=2)
    a = recovery_windows(scenes, att, cfg, CFG, seed=1, window_step=3, duration_s=15.0)
    b = recovery_windows(scenes, att, cfg, CFG, seed=1, window_step=3, duration_s=15.0)
    assert [w for _, w in a] == [w for _, w in b]
    assert all(dumps(x) == dumps(y) for (x, _), (y, _) in zip(a, b, strict=True))
    assert 0 < len(a) <= 8
    for sc, wins in a:
        assert safe_windows(sc, wins, CFG) == wins
        assert all(w2 - w1 == 3 for w1, w2 in zip(wins, wins[1:], strict=False))
    assert recovery_windows(scenes, att, RecoveryConfig(), CFG, seed=1, window_step=3,
                            duration_s=15.0) == []
