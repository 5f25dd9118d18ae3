"""Imagination vs reality (``maple eval --imagine``): the policy's latent rollout at each
replan aligned with the simulation, and the divergence figures."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from maple.errors import MapleInputError
from maple.eval.imagine import Imagined, align, divergence, summarize
from maple.eval.policies import MaplePolicy
from maple.eval.runner import PolicySpec
from maple.eval.sim import run_route
from maple.scene.generator import generate_scene
from tests.model.conftest import TINY_DATA, tiny_model

BIN = Path(sys.executable).parent


def straight_sim(S: int = 40) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Three agents on parallel lanes at 10 m/s along +x (0.1 s steps), 4 m apart in y."""
    t = np.arange(S) * 0.1
    states = np.zeros((3, S, 5))
    for j, y in enumerate((0.0, 4.0, 8.0)):
        states[j, :, 0] = 10.0 * t + 5.0 * j
        states[j, :, 1] = y
        states[j, :, 3] = 10.0
    return states, np.ones((3, S), bool), ["ego", "a", "b"]


def imagined_at(states: np.ndarray, ids: list[str], step: int, R: int = 5,
                slots: tuple[str, ...] = ("ego", "a", "b")) -> Imagined:
    """A record that imagines exactly what the simulation does (frames 0.5 s apart)."""
    A = len(slots)
    idx = [ids.index(s) for s in slots]
    k = np.minimum(step + 5 * np.arange(R), states.shape[1] - 1)
    st = states[idx][:, k].transpose(1, 0, 2).copy()  # (R, A, 5)
    return Imagined(step=step, time=step * 0.1, dt=0.5, agent_ids=list(slots),
                    roles=np.array([0, 1, 2][:A]), states=st, valid=np.ones((R, A), bool),
                    size=np.tile([4.5, 2.0], (A, 1)), ttc=np.full((R, A), math.inf),
                    collision=np.zeros((R, A), bool), planner=np.array([0, 1]),
                    planner_names=["ego", "planner_1"])


def test_alignment_frames_are_the_simulator_steps_of_the_same_seconds():
    states, valid, ids = straight_sim()
    im = imagined_at(states, ids, step=10)
    al = align(im, states, valid, ids)
    np.testing.assert_array_equal(al.sim_steps, [10, 15, 20, 25, 30])
    np.testing.assert_allclose(al.states, im.states)
    assert al.valid.all()
    # a replan near the end: the frames past the route's last step are not compared
    late = imagined_at(states, ids, step=30)
    al = align(late, states, valid, ids)
    np.testing.assert_array_equal(al.valid[:, 0], [True, True, False, False, False])


def test_a_known_divergence_gives_its_ade_and_fde():
    states, valid, ids = straight_sim()
    im = imagined_at(states, ids, step=0)
    im.states[1:, 0, 0] += 1.0  # the ego imagined 1 m ahead at every frame d >= 1
    im.states[1:, 1, 1] += 0.5 * np.arange(1, 5)  # agent a drifting 0.5 m per frame
    d = divergence([im], states, valid, ids)
    assert d.replans == 1
    assert d.ade_ego == pytest.approx(1.0) and d.fde_ego == pytest.approx(1.0)
    assert d.ade_reactive == pytest.approx(1.25) and d.fde_reactive == pytest.approx(2.0)
    by_id = {a.agent_id: a for a in d.agents}
    assert by_id["b"].ade == pytest.approx(0.0) and by_id["b"].role == "background"
    assert [a.agent_id for a in d.agents][0] == "ego"
    # nothing close in the simulation: no collision, TTC clipped at the horizon both ways
    assert d.collisions_imagined_only == 0 and d.collisions_actual_only == 0
    assert d.ttc_actual_min == pytest.approx(3.0)


def test_an_imagined_collision_that_did_not_happen_is_counted():
    states, valid, ids = straight_sim()
    im = imagined_at(states, ids, step=0)
    im.collision[2, 0] = True  # the model saw the ego hit something at frame 2
    im.ttc[1:, 0] = [1.0, 0.0, 0.5, 2.0]
    d = divergence([im, imagined_at(states, ids, step=5)], states, valid, ids)
    assert d.collisions_imagined_only == 1 and d.collisions_actual_only == 0
    assert d.ttc_imagined_min == 0.0 and d.ttc_actual_min == pytest.approx(3.0)
    # the other way round: the agent a on the ego's lane in the simulation, not imagined
    crash = states.copy()
    crash[1, :, 1] = 0.0
    crash[1, :, 0] = crash[0, :, 0] + 1.0
    d2 = divergence([imagined_at(states, ids, step=0)], crash, valid, ids)
    assert d2.collisions_actual_only == 1 and d2.collisions_imagined_only == 0
    assert d2.ttc_actual_min == 0.0
    s = summarize([d, d2])
    assert s["imagine/collisions_imagined_only"] == 1.0
    assert s["imagine/collisions_actual_only"] == 1.0


@pytest.fixture(scope="module")
def scene():
    return generate_scene("HighwayCutIn", 3)


def test_imagining_does_not_change_the_drive_and_starts_where_the_simulation_is(scene):
    torch.manual_seed(0)
    model = tiny_model().eval()
    plain = run_route(scene, MaplePolicy(model, TINY_DATA), max_steps=30)
    pol = MaplePolicy(model, TINY_DATA, imagine=True)
    seen = run_route(scene, pol, max_steps=30)
    np.testing.assert_array_equal(plain.x, seen.x)  # the plan followed is the same
    np.testing.assert_array_equal(plain.y, seen.y)
    assert [im.step for im in pol.imagined] == [15, 20, 25, 30, 35, 40]  # from start_step
    for im in pol.imagined:
        assert im.num_frames == TINY_DATA.horizon + 1 and im.stride == 5
        j = [scene.agents.ids.index(a) for a in im.agent_ids if a]
        # frame 0 is the perceived state: the simulator's state at the replan step
        np.testing.assert_allclose(im.states[0, :len(j), :2],
                                   seen.agent_states[j, im.step, :2], atol=1e-4)
    d = divergence(pol.imagined, seen.agent_states, seen.agent_valid, scene.agents.ids)
    assert d.replans == 6 and math.isfinite(d.ade_ego) and d.agents[0].agent_id == "ego"
    pol.reset(scene)
    assert pol.imagined == []


def test_imagine_needs_the_maple_policy():
    with pytest.raises(MapleInputError, match="--policy maple") as e:
        PolicySpec("cv", imagine=True).check()
    assert e.value.field == "--imagine"


@pytest.mark.slow
def test_maple_eval_imagine_writes_the_figures(tmp_path):
    from maple.configio import config_to_dict
    from maple.model import MapleModel
    from maple.train.checkpoint import save_checkpoint
    from tests.train.test_trainer import tiny_config

    cfg = tiny_config(tmp_path)
    ckpt = save_checkpoint(tmp_path / "run" / "model", MapleModel(cfg.model, cfg.sample)
                           .state_dict(), None, {"config": config_to_dict(cfg)})
    out = tmp_path / "eval"
    r = subprocess.run([str(BIN / "maple"), "eval", "--suite", "smoke", "--limit", "1",
                        "--checkpoint", str(ckpt), "--imagine", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ADE ego (m)" in r.stdout and "Coll. missed" in r.stdout
    doc = json.loads((out / "results.json").read_text())
    im = doc["per_route"][0]["imagination"]
    assert im["replans"] > 0 and im["agents"][0]["id"] and im["ade_ego"] >= 0
    assert "imagine/ade_ego" in doc["summary"]
    assert doc["policy"]["imagine"] is True
