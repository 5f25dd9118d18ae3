"""The workbench session without a browser: setups, batched rollouts, the expert trace, edits
and their reruns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from maple.data.dataset import collate
from maple.data.samples import make_sample, valid_windows
from maple.errors import MapleInputError
from maple.rollout import rollout
from tests.model.conftest import TINY_DATA, tiny_model
from workbench.edits import SetSize, SetSpeed
from workbench.session import (
    LoadedModel,
    Session,
    Setup,
    expert_trace,
    member,
    reactive_planner,
    run_setups,
)
from workbench.views import comparison_table


@pytest.fixture(scope="module")
def models():
    return {"tiny": LoadedModel("tiny", tiny_model().eval(), TINY_DATA, False, "test")}


@pytest.fixture(scope="module")
def scene(wb_scenes):
    return wb_scenes[0]


def _reactive_id(scene, models) -> str:
    tr = run_setups(scene, valid_windows(scene, TINY_DATA)[0], [Setup("a", model="tiny")],
                    models)["a"]
    return tr.agent_ids[0][1]


def test_batched_setups_match_separate_rollouts(scene, models):
    t = valid_windows(scene, TINY_DATA)[0]
    setups = [Setup("default", model="tiny"), Setup("p2", model="tiny", reactive="planner=2"),
              Setup("log", source="expert")]
    traces = run_setups(scene, t, setups, models)
    assert list(traces) == ["default", "p2", "log"]
    batch = collate([make_sample(scene, t, TINY_DATA)])
    m = models["tiny"].model
    with torch.no_grad():
        ref = rollout(m, batch)
        ref2 = rollout(m, batch, planner_override=torch.full((1, batch.num_reactive), 2))
    for got, want in ((traces["default"], ref), (traces["p2"], ref2)):
        assert got.group_size == 1
        torch.testing.assert_close(got.states, want.states, atol=1e-4, rtol=1e-4)
        assert torch.equal(got.planner, want.planner)
        torch.testing.assert_close(got.rewards.total, want.rewards.total, atol=1e-3, rtol=1e-3)
    live = traces["p2"].planner[0, 1:][batch.agent_mask[0, 1: batch.num_reactive + 1]]
    assert (live == 2).all()


def test_mixed_flags_in_one_batch(scene, models):
    """Selector and scorer setups share one batched rollout and still match their own."""
    t = valid_windows(scene, TINY_DATA)[0]
    setups = [Setup("sel", model="tiny", reactive="selector"),
              Setup("sc", model="tiny", ego="scorer", reactive="planner=3"),
              Setup("plain", model="tiny")]
    traces = run_setups(scene, t, setups, models)
    batch = collate([make_sample(scene, t, TINY_DATA)])
    m = models["tiny"].model
    with torch.no_grad():
        want = {"sel": rollout(m, batch, select_planners=True),
                "sc": rollout(m, batch, ego_mode="scorer",
                              planner_override=torch.full((1, batch.num_reactive), 3)),
                "plain": rollout(m, batch)}
    for name, w in want.items():
        torch.testing.assert_close(traces[name].states, w.states, atol=1e-4, rtol=1e-4)
        assert torch.equal(traces[name].planner, w.planner)
        assert torch.equal(traces[name].ego_mode, w.ego_mode)


def test_expert_trace_is_the_log(scene):
    t = valid_windows(scene, TINY_DATA)[0]
    batch = collate([make_sample(scene, t, TINY_DATA)])
    tr = expert_trace(batch).validate()
    ok = tr.valid
    assert torch.equal(tr.states[ok], batch.rollout[ok])
    assert (tr.planner == -1).all()
    # the generator's expert log is collision-free, so is its trace
    assert not bool(tr.collision.any())
    assert tr.rewards is not None and torch.isfinite(tr.rewards.total).all()


def test_member_splits_a_group(scene, models):
    t = valid_windows(scene, TINY_DATA)[0]
    batch = collate([make_sample(scene, t, TINY_DATA)])
    with torch.no_grad():
        tr = rollout(models["tiny"].model, batch, group_size=2,
                     planner_override=torch.tensor([[1, 1, 1], [3, 3, 3]]))
    one = member(tr, 1).validate()
    assert torch.equal(one.states, tr.states[1:2])
    assert float(one.rewards.total[0]) == float(tr.rewards.total[1])


@pytest.mark.parametrize("setup, field", [
    (Setup("x", model="nope"), "setups[x].model"),
    (Setup("x", model="tiny", ego="left"), "setups[x].ego"),
    (Setup("x", model="tiny", reactive="planner=9"), "setups[x].reactive"),
    (Setup("x", model="tiny", reactive="bogus"), "setups[x].reactive"),
    (Setup("x", source="oracle"), "setups[x].source"),
    (Setup(" ", model="tiny"), "setups[ ].name"),
])
def test_bad_setups(models, setup, field):
    with pytest.raises(MapleInputError) as err:
        setup.check(models)
    assert err.value.field == field


def test_reactive_planner_ids():
    assert reactive_planner("default", 4) is None
    assert reactive_planner("planner=4", 4) == 4
    with pytest.raises(MapleInputError):
        reactive_planner("planner=0", 4)


def test_session_edit_rerun_undo(scene, models):
    s = Session(models, scene, [Setup("a", model="tiny"), Setup("b", model="tiny",
                                                                reactive="planner=1")])
    before = s.run()
    assert s.run() is before  # cached while nothing changes
    aid = _reactive_id(scene, models)
    s.apply(SetSize(aid, 7.5, 2.6))
    after = s.run()
    assert after is not before
    j = after["a"].agent_ids[0].index(aid)
    torch.testing.assert_close(after["a"].size[0, j], torch.tensor([7.5, 2.6]))
    assert not torch.equal(before["a"].size[0, j], after["a"].size[0, j])
    # the model sees the new box: its rollout changes
    assert not torch.allclose(after["a"].states, before["a"].states)
    rows = comparison_table(after)
    assert [r["setup"] for r in rows] == ["a", "b"]
    s.undo()
    again = s.run()
    torch.testing.assert_close(again["a"].states, before["a"].states)


def test_session_invalid_edit_changes_nothing(scene, models):
    s = Session(models, scene)
    aid = _reactive_id(scene, models)
    v = s.version
    with pytest.raises(MapleInputError) as err:
        s.apply(SetSize(aid, -1.0, 2.0))
    assert err.value.field == f"agents[{aid}].length"
    assert s.version == v and not s.history.edits
    with pytest.raises(MapleInputError):
        s.apply(SetSpeed(aid, speed=math.nan))
    assert not s.history.edits


def test_session_setups_validation(scene, models):
    s = Session(models, scene)
    with pytest.raises(MapleInputError, match="1..4"):
        s.set_setups([Setup(f"s{i}", model="tiny") for i in range(5)])
    with pytest.raises(MapleInputError, match="differ"):
        s.set_setups([Setup("a", model="tiny"), Setup("a", model="tiny")])
    s.set_setups([Setup("a", model="tiny"), Setup("e", source="expert"),
                  Setup("c", model="tiny", ego="scorer")])
    traces = s.run()
    assert list(traces) == ["a", "e", "c"]
    assert np.isfinite([float(t.rewards.total[0]) for t in traces.values()]).all()


def test_window_start(scene, models):
    s = Session(models, scene)
    wins = s.windows()
    s.set_t(wins[-1])
    assert s.t == wins[-1]
    with pytest.raises(MapleInputError, match="window start"):
        s.set_t(10_000)


def test_parse_setup_builds_the_pages_setups_from_tokens():
    from maple.errors import MapleInputError
    from workbench.session import Setup, parse_setup, rollout_kwargs

    s = parse_setup("planner=2, scorer,log", "m", 8)
    assert s == Setup("planner=2, scorer,log", model="m", ego="scorer", reactive="planner=2",
                      background="log")
    assert rollout_kwargs(s, 8) == {"policy": "greedy", "ego_mode": "scorer",
                                    "select_planners": False, "background": "log", "planner": 2}
    sel = parse_setup("selector,sample", "m", 8)
    assert (sel.reactive, sel.policy) == ("selector", "sample")
    assert rollout_kwargs(sel, 8)["select_planners"] is True
    assert parse_setup("default", "m", 8) == Setup("default", model="m")
    with pytest.raises(MapleInputError, match="planner must be 1..8"):
        parse_setup("planner=9", "m", 8)
    with pytest.raises(MapleInputError, match="unknown token 'fast'"):
        parse_setup("default,fast", "m", 8)
    with pytest.raises(MapleInputError, match="policy"):
        Setup("x", model="m", policy="beam").check({"m": None})


def test_setup_labels_are_parse_setup_tokens():
    from workbench.session import Setup, parse_setup, setup_label

    s = Setup("", model="m", ego="scorer", reactive="planner=2", background="log")
    assert setup_label(s) == "planner=2, scorer, log"
    assert setup_label(s, with_model=True) == "m: planner=2, scorer, log"
    assert setup_label(Setup("", source="expert")) == "expert"
    for x in (s, Setup("", model="m", reactive="selector", policy="sample"), Setup("", model="m")):
        back = parse_setup(setup_label(x), "m", 8)
        assert (back.ego, back.reactive, back.background, back.policy) == (
            x.ego, x.reactive, x.background, x.policy)
