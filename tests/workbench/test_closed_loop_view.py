"""The Closed loop tab's data without a browser: a session's setups driven in closed loop, the
drive as a SampleView frame by frame, the latest replan's imagined vs simulated paths and its
divergence numbers (the evaluation's functions)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from maple.eval.imagine import Imagined, align, replan_divergence
from maple.eval.sim import SimResult
from maple.scene.generator import generate_scene
from tests.model.conftest import TINY_DATA, tiny_model
from workbench import views
from workbench.closed_loop_view import (
    drive_setups,
    drive_view,
    overlay,
    table_markdown,
    time_label,
)
from workbench.session import LoadedModel, Session, Setup

STEPS = 35  # the closed loop starts at step 15 (1.5 s of logged history)


@pytest.fixture(scope="module")
def scene():
    return generate_scene("HighwayCutIn", 3)


@pytest.fixture(scope="module")
def drives(scene):
    torch.manual_seed(0)
    models = {"tiny": LoadedModel("tiny", tiny_model().eval(), TINY_DATA, False, "test")}
    ses = Session(models, scene)
    setups = [*ses.setups, Setup("expert", source="expert")]
    return drive_setups(scene, setups, models, steps=STEPS)


def test_setups_drive_in_closed_loop_and_are_scored(drives):
    assert list(drives) == ["default", "selector", "expert"]
    d, s, e = drives.values()
    # the reactive choice does not change the closed loop: one drive for both model setups
    assert s.result is d.result and s.name == "selector"
    assert [im.step for im in d.imagined] == [15, 20, 25, 30] and e.imagined == []
    assert d.steps == STEPS and len(d.result.t) == STEPS + 1
    for x in (d, e):
        assert 0.0 <= x.route_completion <= 100.0 and x.driving_score <= x.route_completion
    assert not np.allclose(d.result.x, e.result.x)  # the expert drives its own way


def test_drive_view_frame_k_is_the_simulator_step_k(scene, drives):
    d = drives["default"]
    v = drive_view(scene, d.result, d.imagined)
    r = d.result
    assert v.num_frames == STEPS + 1 and v.group_size == 1 and v.dt == pytest.approx(0.1)
    idx = [scene.agents.ids.index(a) for a in v.agent_ids]
    assert idx[0] == scene.ego_index and v.roles[0] == 0
    reactive = {a for im in d.imagined for a, role in zip(im.agent_ids, im.roles, strict=True)
                if role == 1}
    nc = v.num_controlled
    assert set(v.agent_ids[1:nc]) == reactive and (v.roles[1:nc] == 1).all()
    assert (v.roles[nc:] == 2).all()
    for k in (0, 7, STEPS):
        boxes = views.agent_boxes(v, k)
        j = [idx[s] for s in boxes["slots"]]
        np.testing.assert_allclose(boxes["centers"][:, :2], r.agent_states[j, k, :2],
                                   atol=1e-4)
        np.testing.assert_allclose(boxes["yaws"], r.agent_states[j, k, 2], atol=1e-5)
        assert r.agent_valid[j, k].all()
        assert r.agent_valid[[i for i in idx if i not in j], k].sum() == 0
    # padded to a longer drive: the last step held
    long = drive_view(scene, d.result, d.imagined, frames=STEPS + 6)
    np.testing.assert_array_equal(long.positions[0, -1], v.positions[0, -1])


def test_overlay_draws_the_latest_replan_beside_what_happened(scene, drives):
    d = drives["default"]
    r = d.result
    assert d.latest(14) is None  # the logged history: nothing planned yet
    for step, want in ((15, 15), (19, 15), (20, 20), (28, 25), (STEPS, 30)):
        im = d.latest(step)
        assert im is not None and im.step == want
        got = overlay(d, step)
        assert set(got) == {"imagined", "simulated"}
        segs, cols = got["imagined"]
        ctl = [a for a in range(len(im.agent_ids)) if im.agent_ids[a] and im.roles[a] <= 1]
        want_pts = np.concatenate([im.states[im.valid[:, a], a, :2][:-1] for a in ctl])
        np.testing.assert_allclose(segs[:len(want_pts), 0, :2], want_pts, atol=1e-4)
        ticks = segs[len(want_pts):].mean(1)[:, :2]  # a tick across each rollout frame 1..
        frames = np.concatenate([im.states[im.valid[:, a], a, :2][1:] for a in ctl])
        assert np.hypot(*(ticks[:, None] - frames[None]).transpose(2, 0, 1)).min(1).max() \
            < 1e-3
        assert segs.dtype == np.float32 and cols.dtype == np.uint8
        assert cols.shape == segs.shape
        sim, _ = got["simulated"]
        e = scene.ego_index
        end = min(im.step + im.stride * (im.num_frames - 1), r.agent_states.shape[1] - 1)
        ego_sim = r.agent_states[e, im.step:end + 1, :2]
        np.testing.assert_allclose(sim[:len(ego_sim) - 1, 0, :2], ego_sim[:-1], atol=1e-4)
    e = drives["expert"]
    assert all(len(s) == 0 for s, _ in overlay(e, 10).values())  # nothing imagined


def test_numbers_are_the_evaluations_divergence(scene, drives):
    d = drives["default"]
    r = d.result
    im = d.latest(27)
    n = d.numbers(im)
    rd = replan_divergence(im, align(im, r.agent_states, r.agent_valid, scene.agents.ids))
    assert n.step == 25 and n.time == pytest.approx(2.5)
    assert n.ade_ego == rd.ade[0] and n.fde_ego == rd.fde[0]
    react = rd.ade[(im.roles == 1) & np.isfinite(rd.ade)]
    assert n.ade_reactive == pytest.approx(react.mean())
    assert (n.ttc_imagined, n.ttc_actual) == (rd.ttc_imagined, rd.ttc_actual)
    assert d.numbers(im) is n  # cached per replan
    text = table_markdown(drives, 27)
    assert f"{n.ade_ego:.2f} m" in text and "`expert`" in text
    assert time_label(d, 27, 35) == "closed loop · t = 2.7 s / 3.5 s · latest replan 2.5 s"
    assert time_label(d, 10, 35).endswith("no replan imagined")


def _hand_result(scene, T):
    st = scene.agents.states[:, :T].copy()
    ok = scene.agents.valid[:, :T].copy()
    e = st[scene.ego_index]
    z = np.zeros(T)
    return SimResult(scene.meta.scene_id, "", "none", 100.0, 10.0, "max_steps", [], 0.0,
                     10.0, 60.0, np.arange(T) * 0.1, e[:, 0], e[:, 1], e[:, 2], e[:, 3],
                     e[:, 4], z, z, st, ok)


def test_a_known_divergence(scene):
    """An imagination 1 m to the left of the simulated ego from frame 1 on: ADE = FDE = 1."""
    T = 30
    r = _hand_result(scene, T)
    e = scene.ego_index
    frames = 5
    steps = 5 * np.arange(frames)
    states = r.agent_states[e, steps][:, None].copy()  # (R, 1, 5)
    left = np.stack([-np.sin(states[:, 0, 2]), np.cos(states[:, 0, 2])], -1)
    states[1:, 0, :2] += left[1:]
    im = Imagined(step=0, time=0.0, dt=0.5, agent_ids=[scene.agents.ids[e]],
                  roles=np.array([0]), states=states, valid=np.ones((frames, 1), bool),
                  size=np.array([[scene.agents.length[e], scene.agents.width[e]]]),
                  ttc=np.full((frames, 1), math.inf), collision=np.zeros((frames, 1), bool),
                  planner=np.array([0]), planner_names=["ego"])
    from workbench.closed_loop_view import ClosedLoopDrive

    d = ClosedLoopDrive("hand", scene, r, [im], {"driving_score": 0.0,
                                                 "route_completion": 10.0}, "hand")
    n = d.numbers(d.latest(7))
    assert n.ade_ego == pytest.approx(1.0) and n.fde_ego == pytest.approx(1.0)
    assert math.isnan(n.ade_reactive)
    segs, _ = overlay(d, 7)["imagined"]
    assert len(segs) == 2 * (frames - 1)  # the path, then a tick at each frame 1..
    sim, _ = overlay(d, 7)["simulated"]
    assert len(sim) == 4 * 5  # 2 s at 0.1 s
    gap = np.hypot(*(segs[frames - 2, 1, :2] - sim[-1, 1, :2]))
    assert gap == pytest.approx(1.0, abs=1e-4)
    late = dataclasses.replace(im, step=10, time=1.0)
    d2 = dataclasses.replace(d, imagined=[im, late], _numbers={})
    assert d2.latest(9) is im and d2.latest(10) is late
