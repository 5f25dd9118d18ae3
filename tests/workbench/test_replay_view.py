"""A recorded trace as the live view's SampleView: round trip through the Rerun logger, the same
drawables, table rows and plot series as live."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench import views
from workbench.app.drawing import MAP_COLORS
from workbench.recordings import read_recording
from workbench.replay_view import (
    NO_LIGHTS,
    map_segments,
    read_lines,
    replay_box,
    setup_names,
    trace_choices,
    trace_view,
)
from workbench.rerun.rollout_logger import RolloutLogger
from workbench.rerun.schema import REWARD_TERMS, STEP_TERMS
from workbench.sample_view import sample_view

CLIP = 3.0  # RolloutLogger's ttc_clip


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, wb_trace, wb_scenes):
    path = tmp_path_factory.mktemp("replay") / "cmp.rrd"
    with RolloutLogger(path) as rl:
        rl.log_map(wb_scenes[0])
        rl.log_trace(wb_trace, train_step=0, prefix="default")
        rl.log_trace(wb_trace, train_step=0, prefix="other")
        rl.log_trace(wb_trace, train_step=0, sample=1, prefix="second")
    return read_recording(path)


@pytest.mark.parametrize("sample", [0, 1])
def test_trace_view_round_trip(recorded, wb_trace, sample):
    live = sample_view(wb_trace, sample)
    td = recorded.trace(0, "default" if sample == 0 else "second")
    got = trace_view(td)
    assert (got.scene_id, got.sample, got.agent_ids, got.planner_names) == (
        live.scene_id, live.sample, live.agent_ids, live.planner_names)
    assert got.dt == pytest.approx(live.dt)
    assert got.positions.shape == live.positions.shape
    np.testing.assert_array_equal(got.mask, live.mask)
    np.testing.assert_array_equal(got.roles, live.roles)
    np.testing.assert_array_equal(got.planner, live.planner)
    ok = live.valid & live.mask  # (G, R, A)
    np.testing.assert_array_equal(got.valid, ok)
    np.testing.assert_allclose(got.positions[ok], live.positions[ok], atol=1e-3)
    dyaw = np.angle(np.exp(1j * (got.yaw[ok] - live.yaw[ok])))
    assert np.abs(dyaw).max() < 1e-3
    seen = ok.any((0, 1))
    np.testing.assert_allclose(got.size[seen], live.size[seen], atol=1e-5)
    # plans from each valid controlled agent's box, background motion of the others
    nc = live.num_controlled
    assert got.plans.shape == live.plans.shape
    assert got.background[:, :, nc:].shape == live.background[:, :, nc:].shape
    np.testing.assert_allclose(got.plans[ok[..., :nc]], live.plans[ok[..., :nc]], atol=1e-3)
    np.testing.assert_allclose(got.background[:, :, nc:][ok[..., nc:]],
                               live.background[:, :, nc:][ok[..., nc:]], atol=1e-3)
    assert np.isnan(got.plans[~ok[..., :nc]]).all()
    # TTC as logged: clipped; collisions of valid agents
    np.testing.assert_allclose(got.ttc[ok], np.minimum(live.ttc[ok], CLIP), atol=1e-6)
    assert np.isinf(got.ttc[~ok]).all()
    np.testing.assert_array_equal(got.collision, live.collision & ok)
    assert live.collision[ok].any() or sample == 1  # the fixture's plans do collide
    for term in REWARD_TERMS:
        np.testing.assert_allclose(got.rewards[term], live.rewards[term], rtol=1e-6)
    np.testing.assert_allclose(got.vehicle, live.vehicle, rtol=1e-6)
    np.testing.assert_array_equal(got.step_valid, live.step_valid)
    for term in STEP_TERMS:
        sv = live.step_valid
        np.testing.assert_allclose(got.step_rewards[term][sv], live.step_rewards[term][sv],
                                   rtol=1e-6, atol=1e-9)


def test_replay_draws_what_live_draws(recorded, wb_trace, wb_scenes):
    """frame_drawables of the replayed views equal the live ones (lights aside), and so do
    the table rows (TTC clipped as logged) and the plot series."""
    live = {"default": sample_view(wb_trace, 0), "other": sample_view(wb_trace, 0)}
    tds = [recorded.trace(0, p) for p in live]
    rep = dict(zip(setup_names(tds), map(trace_view, tds), strict=True))
    assert list(rep) == list(live)
    box = views.focus_box(wb_scenes[0], 0, 10)
    offsets = views.setup_offsets(2, views.box_extent(box))
    checked = 0
    for d in range(live["default"].num_frames):
        a = views.frame_drawables(list(live.values()), offsets, d, wb_scenes[0], 0, "ego")
        b = views.frame_drawables(list(rep.values()), offsets, d, NO_LIGHTS, 0, "ego")
        for x, y in zip(a, b, strict=True):
            assert x.ids == y.ids
            np.testing.assert_allclose(y.centers, x.centers, atol=1e-3)
            np.testing.assert_allclose(y.sizes, x.sizes, atol=1e-5)
            np.testing.assert_array_equal(y.rgb, x.rgb)  # roles, collisions, selection
            assert {k: t for k, (t, _) in y.labels.items()} == \
                {k: t for k, (t, _) in x.labels.items()}
            for kind in ("plans", "motion", "driven"):
                np.testing.assert_allclose(y.lines[kind][0], x.lines[kind][0], atol=1e-3)
                np.testing.assert_array_equal(y.lines[kind][1], x.lines[kind][1])
            assert len(y.lights[0]) == 0  # not recorded
            checked += len(x.labels)
    assert checked
    rows_live, rows_rep = views.comparison_table(live), views.comparison_table(rep)
    for x, y in zip(rows_live, rows_rep, strict=True):
        x = dict(x, min_ttc=min(x["min_ttc"], CLIP))
        assert x.keys() == y.keys()
        for k in x:
            if isinstance(x[k], float):
                assert y[k] == pytest.approx(x[k], rel=1e-6, abs=1e-6, nan_ok=True), k
            else:
                assert y[k] == x[k], k
    s_live, s_rep = views.comparison_series(live), views.comparison_series(rep)
    for k in s_live:
        for name in live:
            np.testing.assert_allclose(s_rep[k][name], s_live[k][name], atol=1e-6)


def test_picker_box_and_map(recorded, wb_scenes):
    choices = trace_choices(recorded)
    first = next(iter(choices))
    assert first.startswith("all 2 traces of") and len(choices[first]) == 2
    assert sum(len(v) == 1 for v in choices.values()) == len(recorded.traces)
    vs = [trace_view(recorded.traces[i]) for i in choices[first]]
    x0, y0, x1, y1 = replay_box(vs)
    ego = vs[0].positions[0, vs[0].valid[0, :, 0], 0]
    assert x0 <= ego[:, 0].min() - 49 and x1 >= ego[:, 0].max() + 49
    assert y0 <= ego[:, 1].min() - 49 and y1 >= ego[:, 1].max() + 49
    offsets = views.setup_offsets(2, views.box_extent((x0, y0, x1, y1)))
    m = recorded.maps[vs[0].scene_id]
    segs = map_segments(m, (x0, y0, x1, y1), offsets, MAP_COLORS)
    want = views.map_drawables(wb_scenes[0], (x0, y0, x1, y1), offsets, MAP_COLORS)
    for kind in ("centerlines", "road_edges"):
        assert len(segs[kind][0]) == len(want[kind][0]) > 0
        np.testing.assert_allclose(segs[kind][0], want[kind][0], atol=1e-3)
    assert all(len(s) == 0 for s, _ in map_segments(None, (x0, y0, x1, y1), offsets,
                                                    MAP_COLORS).values())


def test_without_plans_or_rewards(tmp_path, wb_trace):
    """A recording without plan entities (an older file) or rewards replays its boxes, ids and
    planner labels; the table says n/a for the rewards."""
    from dataclasses import replace

    assert read_lines({}, "world/x/k", "k", 2, 3, 4, 2) == (None, None)
    path = tmp_path / "bare.rrd"
    with RolloutLogger(path) as rl:
        rl.log_trace(replace(wb_trace, rewards=None), train_step=1)
    td = read_recording(path).traces[0]
    assert td.rewards == {} and td.plans is not None
    td.plans = td.background = None
    v = trace_view(td)
    assert v.plans.shape[3] == 0 and v.background.shape[3] == 0 and v.step_valid is None
    row = views.comparison_table({"x": v})[0]
    assert math.isnan(row["reward/total"]) and math.isnan(row["progress"])
    assert len(views.comparison_series({"x": v})["reward_step"]["x"]) == 0
    frame = views.frame_drawables([v], np.zeros((1, 2)), 2, NO_LIGHTS, 0)[0]
    assert len(frame.lines["plans"][0]) == 0 and len(frame.ids) > 0 and frame.labels
