"""The Compare tab's diagnostics (workbench/diagnostics.py) without a browser: hand-computed
values on the tiny trace of tests/workbench/conftest.py (sample 0: G = 2 members, R = 5
frames, dt = 0.5 s, Nc = 4 controlled slots: ego, veh7, veh2, veh15)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from workbench.diagnostics import (
    STEP_OVER,
    agent_rows,
    agent_table_html,
    controlled_ids,
    delta_text,
    diagnostic_series,
    displacement_speed,
    driven_distance,
    fill_gaps,
    route_progress,
    step_term,
    with_cursor,
)
from workbench.rerun.schema import STEP_TERMS
from workbench.sample_view import SampleView, sample_view
from workbench.views import comparison_table, table_markdown


@pytest.fixture(scope="module")
def view(wb_trace) -> SampleView:
    return sample_view(wb_trace, 0)


def _copy(v: SampleView, **kw) -> SampleView:
    """A deep enough copy of ``v`` (its arrays copied) with ``kw`` replaced."""
    arrays = {f.name: getattr(v, f.name).copy() for f in dataclasses.fields(v)
              if isinstance(getattr(v, f.name), np.ndarray)}
    arrays["step_rewards"] = {k: a.copy() for k, a in v.step_rewards.items()}
    arrays["agent_ids"] = list(v.agent_ids)
    return dataclasses.replace(v, **{**arrays, **kw})


def _ego_path(v: SampleView) -> SampleView:
    """The ego (member 0) at x = 0, 1, 1, 4, 4 and y = 0, 0, 0, 4, 4 over the 5 frames."""
    w = _copy(v)
    w.positions[0, :, 0] = [[0, 0], [1, 0], [1, 0], [4, 4], [4, 4]]
    return w


def test_fixture_shape(view):
    assert view.num_frames == 5 and view.dt == 0.5 and view.num_controlled == 4
    assert view.agent_ids[:4] == ["ego", "veh7", "veh2", "veh15"]


def test_displacement_speed_by_hand(view):
    w = _ego_path(view)
    # steps of 1 m, 0 m, 5 m (3-4-5), 0 m in 0.5 s; frame 0 takes frame 1's speed
    np.testing.assert_allclose(displacement_speed(w)[:, 0], [2.0, 2.0, 0.0, 10.0, 0.0])
    w.valid[0, 2, 0] = False  # frame 2 invalid: the steps into and out of it have no speed
    s = displacement_speed(w)[:, 0]
    np.testing.assert_allclose(s[[0, 1, 4]], [2.0, 2.0, 0.0])
    assert np.isnan(s[2]) and np.isnan(s[3])
    assert np.isnan(displacement_speed(w)[:, ~w.mask]).all()  # slots not in use
    assert displacement_speed(view, member=1).shape == (5, len(view.agent_ids))


def test_driven_distance_by_hand(view):
    w = _ego_path(view)
    np.testing.assert_allclose(driven_distance(w), [0.0, 1.0, 1.0, 6.0, 6.0])
    w.valid[0, 2, 0] = False
    np.testing.assert_allclose(driven_distance(w), [0.0, 1.0, 1.0, 1.0, 1.0])


def test_route_progress_by_hand(view):
    w = _copy(view)
    w.step_rewards["rc"][0, 0] = [0.1, 0.2, 0.0, -0.05]
    w.step_valid[0, 0] = True
    np.testing.assert_allclose(route_progress(w, rc_norm=10.0), [0.0, 1.0, 3.0, 3.0, 2.5])
    np.testing.assert_allclose(route_progress(w, rc_norm=2.0), [0.0, 0.2, 0.6, 0.6, 0.5])
    w.step_valid[0, 0, 1] = False  # an invalid step adds nothing
    np.testing.assert_allclose(route_progress(w), [0.0, 1.0, 1.0, 1.0, 0.5])
    assert route_progress(_copy(view, step_rewards={}, step_valid=None)) is None
    # its last value is the comparison table's ego progress
    p = route_progress(view)
    assert p[-1] == pytest.approx(comparison_table({"a": view})[0]["progress"])
    assert p[-1] == pytest.approx(10.0 * view.step_rewards["rc"][0, 0].sum())


def test_step_term_by_hand(view):
    w = _copy(view)
    w.step_rewards["vehicle_step"][0] = [[1, 2, 3, 4], [10, 20, 30, 40],
                                         [100, 200, 300, 400], [0.5, 0.5, 0.5, 0.5]]
    w.step_valid[0] = True
    w.step_valid[0, 0, 3] = False  # the ego's last step
    w.step_valid[0, 2, 0] = False
    np.testing.assert_allclose(step_term(w, "vehicle_step"), [11.5, 222.5, 333.5, 440.5])
    ego = step_term(w, "vehicle_step", over="ego")
    np.testing.assert_allclose(ego[:3], [1, 2, 3])
    assert np.isnan(ego[3])
    assert step_term(_copy(view, step_rewards={}, step_valid=None), "rc").shape == (0,)
    with pytest.raises(ValueError, match="over"):
        step_term(w, "rc", over="everyone")
    # the sum over controlled agents is the comparison series' reward_step
    from workbench.views import comparison_series

    np.testing.assert_allclose(step_term(view, "vehicle_step"),
                               comparison_series({"a": view})["reward_step"]["a"])


def test_diagnostic_series(view):
    w = _ego_path(view)
    d = diagnostic_series({"one": view, "two": w}, rc_norm=10.0)
    np.testing.assert_allclose(d["speed"]["two"], [2.0, 2.0, 0.0, 10.0, 0.0])
    assert d["route"] == {"one": True, "two": True}
    np.testing.assert_allclose(d["progress"]["one"], route_progress(view))
    assert set(d["step"]) == {(t, o) for t in STEP_TERMS for o in STEP_OVER}
    assert all(a.shape == (4,) for s in d["step"].values() for a in s.values())
    # without rewards: the driven distance
    bare = _copy(w, step_rewards={}, step_valid=None)
    d = diagnostic_series({"bare": bare})
    assert d["route"] == {"bare": False}
    np.testing.assert_allclose(d["progress"]["bare"], [0.0, 1.0, 1.0, 6.0, 6.0])
    assert d["step"][("rc", "ego")]["bare"].shape == (0,)


def test_agent_rows_by_hand(view):
    w = _copy(view)
    w.planner[0, 1] = -1  # veh7 driven by no planner in setup b (its logged track)
    rows = agent_rows({"a": view, "b": w}, step=3)
    assert controlled_ids({"a": view}) == ["ego", "veh7", "veh2", "veh15"]
    assert [(r["agent"], r["setup"], r["index"]) for r in rows[:4]] == [
        ("ego", "a", 0), ("ego", "b", 1), ("veh7", "a", 0), ("veh7", "b", 1)]
    assert len(rows) == 8
    ego, veh7, veh7b = rows[0], rows[2], rows[3]
    assert ego["role"] == "ego" and ego["planner"] == "ego" and ego["valid"]
    p = view.positions[0, :, 0]
    assert ego["speed"] == pytest.approx(math.hypot(*(p[3] - p[2])) / 0.5)
    assert ego["ttc"] == pytest.approx(0.6, abs=1e-6) and not ego["collision"]
    for t in STEP_TERMS:  # step 3: index 2 of the step arrays
        assert ego[f"step/{t}"] == pytest.approx(view.step_rewards[t][0, 0, 2])
    assert veh7["role"] == "reactive" and veh7["planner"] == "planner_1"
    assert veh7["ttc"] == 0.0 and veh7["collision"]  # veh7 and veh2 collide at frame 3
    assert veh7["step/ttc_penalty"] == pytest.approx(0.95, abs=5e-3)
    assert veh7b["planner"] == "log"
    veh15 = agent_rows({"a": view}, step=2)[3]
    assert veh15["agent"] == "veh15" and math.isinf(veh15["ttc"])  # nothing ahead at frame 2
    # frame 0: no step reward yet; the speed is frame 1's
    r0 = agent_rows({"a": view}, step=0)[0]
    assert all(math.isnan(r0[f"step/{t}"]) for t in STEP_TERMS)
    assert r0["speed"] == pytest.approx(math.hypot(*(p[1] - p[0])) / 0.5)
    # a step past the end is the last frame
    assert agent_rows({"a": view}, step=99)[0]["speed"] == pytest.approx(
        math.hypot(*(p[4] - p[3])) / 0.5)


def test_agent_rows_background_absent_and_invalid(view):
    nc2 = _copy(view, planner=view.planner[:, :2].copy(),
                step_rewards={k: a[:, :2].copy() for k, a in view.step_rewards.items()},
                step_valid=view.step_valid[:, :2].copy())
    nc2.roles[2:] = 2  # veh2 and veh15 are background agents in that setup
    gone = _copy(view)
    gone.mask[3] = False  # veh15 not in this setup
    gone.valid[0, 2, 2] = False  # veh2 not valid at frame 2
    rows = agent_rows({"a": view, "two": nc2, "gone": gone}, step=2)
    by = {(r["agent"], r["setup"]): r for r in rows}
    veh2 = by[("veh2", "two")]
    assert veh2["planner"] == "motion" and veh2["role"] == "background" and veh2["valid"]
    assert all(math.isnan(veh2[f"step/{t}"]) for t in STEP_TERMS)
    assert not by[("veh15", "gone")]["present"]
    inv = by[("veh2", "gone")]
    assert inv["present"] and not inv["valid"] and math.isnan(inv["speed"])


def test_agent_table_html(view):
    w = _copy(view)
    w.agent_ids[2] = "<b>x&y"
    rows = agent_rows({"a": w, "b": w}, step=3)
    text = agent_table_html(rows, 3, 0.5, ["rgb(1, 2, 3)", "rgb(4, 5, 6)"])
    assert "<b>Agents at rollout step 3</b>" in text and "+1.5 s" in text
    assert "&lt;b&gt;x&amp;y" in text and "<b>x&y" not in text
    assert text.count("<b>ego</b>") == 1 and text.count("<b>veh7</b>") == 1
    assert text.count(">hit<") == 4  # veh7 and veh2 (shown as <b>x&y), in both setups
    assert ">none<" not in text and ">0.60<" in text  # every TTC finite; the ego's 0.6 s
    at2 = agent_table_html(agent_rows({"a": w}, step=2), 2, 0.5)
    assert ">hit<" not in at2 and ">none<" in at2  # veh15: nothing ahead at frame 2
    assert "rgb(4, 5, 6)" in text and "planner_1" in text
    ego = rows[0]
    assert f">{ego['step/vehicle_step']:.2f}<" in text
    assert "title='speed (m/s)" in text
    t0 = agent_table_html(agent_rows({"a": view}, step=0), 0, 0.5)
    assert "no step reward yet" in t0 and ">–<" in t0


def test_delta_text():
    assert delta_text(1.72, 1.60) == "+0.12"
    assert delta_text(1.5, 2.0) == "-0.50"
    assert delta_text(3, 1) == "+2" and delta_text(1, 3) == "-2" and delta_text(2, 2) == "±0"
    assert delta_text(1.001, 1.0) == "±0"
    assert delta_text(np.float32(2.0), 1) == "+1.00"
    assert delta_text(True, False) == "" and delta_text("log", 2) == ""
    assert delta_text(math.inf, 1.0) == "" and delta_text(math.nan, 1.0) == ""
    assert delta_text(1.0, None) == ""


def test_table_markdown_deltas():
    rows = [{"setup": "a", "collisions": 1, "ego_collision": False, "min_ttc": 1.6,
             "progress": 40.0, "reward/total": 2.0, "planners_used": 2},
            {"setup": "b", "collisions": 3, "ego_collision": True, "min_ttc": math.inf,
             "progress": 42.5, "reward/total": 1.75, "planners_used": "log"}]
    lines = table_markdown(rows, deltas=True).splitlines()
    assert lines[2] == "| collisions (agents) | 1 | 3 (+2) |"
    assert lines[3] == "| ego collision | no | yes |"
    assert lines[4] == "| min TTC (s) | 1.60 | none |"
    assert lines[5] == "| ego progress (m) | 40.00 | 42.50 (+2.50) |"
    assert "| reward: total | 2.00 | 1.75 (-0.25) |" in lines
    assert "| planners used | 2 | log |" in lines
    assert "(+" not in table_markdown(rows) and "(-" not in table_markdown(rows)  # default


def test_with_cursor_by_hand():
    x = np.array([0.0, 1.0, 2.0])
    xs, a, b, marker = with_cursor(x, [np.array([1.0, 2.0, 3.0]),
                                       np.array([4.0, 5.0, 0.0])], 1)
    np.testing.assert_array_equal(xs, [0, 1, 1, 1, 2])  # the sample at x = 1 three times
    np.testing.assert_array_equal(a, [1, 2, 2, 2, 3])
    np.testing.assert_array_equal(b, [4, 5, 5, 5, 0])
    # below the cursor scale's (0, 1) range but at the middle copy: a vertical line at x = 1
    np.testing.assert_array_equal(marker, [-1, -1, 2, -1, -1])
    xs, a, marker = with_cursor(x, [np.array([1.0, 2.0, 3.0])], 7)  # no sample at x = 7
    np.testing.assert_array_equal(xs, [0, 0, 0, 1, 2])
    np.testing.assert_array_equal(a, [1, 1, 1, 2, 3])
    assert (marker == -1).all()
    _, _, marker = with_cursor(x, [x], 2)
    np.testing.assert_array_equal(marker, [-1, -1, -1, 2, -1])
    assert all(c.dtype == np.float64 and c.shape == (5,) for c in with_cursor(x, [x], 0))
    with pytest.raises(ValueError):
        with_cursor(np.zeros(0), [], 0)


def test_fill_gaps_by_hand():
    np.testing.assert_array_equal(fill_gaps(np.array([np.nan, 1.0, np.nan, 3.0, np.inf])),
                                  [1, 1, 2, 3, 3])
    np.testing.assert_array_equal(fill_gaps(np.full(3, np.nan), 3.0), [3, 3, 3])
    y = np.array([1.0, 2.0])
    out = fill_gaps(y)
    np.testing.assert_array_equal(out, y)
    assert out is not y and out.dtype == np.float64


def test_on_replayed_recordings(tmp_path, wb_trace, view):
    """A SampleView built from a recording (workbench.replay_view, the Compare tab's replay
    path) gives the live values (TTC clipped at the logger's 3 s), also without rewards."""
    from workbench.recordings import read_recording
    from workbench.replay_view import trace_view
    from workbench.rerun.rollout_logger import RolloutLogger

    path = tmp_path / "cmp.rrd"
    with RolloutLogger(path) as rl:
        rl.log_trace(wb_trace, train_step=0, prefix="a")
        rl.log_trace(dataclasses.replace(wb_trace, rewards=None), train_step=0, prefix="bare")
    rec = read_recording(path)
    got = {t.prefix: trace_view(t) for t in rec.traces}
    rv, bare = got["a"], got["bare"]
    live, replayed = diagnostic_series({"x": view}), diagnostic_series({"x": rv})
    for key in ("speed", "progress"):
        np.testing.assert_allclose(replayed[key]["x"], live[key]["x"], atol=1e-4)
    for k in live["step"]:
        np.testing.assert_allclose(replayed["step"][k]["x"], live["step"][k]["x"], atol=1e-4)
    a, b = agent_rows({"x": view}, 2), agent_rows({"x": rv}, 2)
    assert [r["agent"] for r in a] == [r["agent"] for r in b]
    for ra, rb in zip(a, b, strict=True):
        assert ra["planner"] == rb["planner"] and ra["speed"] == pytest.approx(rb["speed"],
                                                                               abs=1e-3)
        assert min(ra["ttc"], 3.0) == pytest.approx(min(rb["ttc"], 3.0), abs=1e-3)
    d = diagnostic_series({"bare": bare})
    assert d["route"] == {"bare": False} and d["step"][("rc", STEP_OVER[0])]["bare"].size == 0
    rows = agent_rows({"bare": bare}, 2)
    assert all(math.isnan(r["step/rc"]) for r in rows)
    assert "Agents at rollout step 2" in agent_table_html(rows, 2, bare.dt)
