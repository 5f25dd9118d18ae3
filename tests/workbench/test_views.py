"""Drawable arrays: map, lights, agent boxes, setup offsets, comparison table and series."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from maple.rollout import rollout
from maple.scene.types import LightState
from tests.helpers import tiny_scene
from tests.model.conftest import tiny_model
from workbench.rerun.schema import ROLE_COLORS
from workbench.sample_view import sample_view
from workbench.views import (
    COLLISION_RGB,
    LOG_COLOR,
    PLANNER_PALETTE,
    SELECTED_RGB,
    TABLE_COLUMNS,
    TABLE_REWARDS,
    agent_boxes,
    clip_strips,
    comparison_series,
    comparison_table,
    focus_box,
    frame_drawables,
    light_colors,
    map_arrays,
    map_drawables,
    pick_box,
    scene_extent,
    setup_offsets,
    strips_to_segments,
    table_markdown,
    trajectory_segments,
)


def test_map_arrays_shapes():
    arrays = map_arrays(tiny_scene(num_steps=11))
    counts = {k: len(v) for k, v in arrays.items()}
    assert counts == {"centerlines": 2, "boundaries": 4, "road_edges": 2, "crosswalks": 1,
                      "stop_lines": 1}
    for strips in arrays.values():
        for a in strips:
            assert a.dtype == np.float32 and a.ndim == 2 and a.shape[1] == 3
            assert np.all(a[:, 2] == 0)
    assert arrays["centerlines"][0].shape == (21, 3)
    cw = arrays["crosswalks"][0]
    assert cw.shape == (5, 3) and np.array_equal(cw[0], cw[-1])
    assert arrays["stop_lines"][0].shape == (2, 3)


def test_light_colors_follow_state():
    scene = tiny_scene(num_steps=11)
    scene.map.traffic_lights[0].states[5:] = int(LightState.RED)
    pos, rgb = light_colors(scene, 0)
    assert pos.shape == (1, 3) and rgb.shape == (1, 3) and rgb.dtype == np.uint8
    np.testing.assert_allclose(pos[0], [140.0, -3.0, 0.0])
    red = light_colors(scene, 99)[1]  # clipped to the last step
    assert rgb[0, 1] > rgb[0, 0] and red[0, 0] > red[0, 1]


def test_setup_offsets():
    np.testing.assert_array_equal(setup_offsets(2, 100.0), [[0, 0], [100, 0]])
    four = setup_offsets(4, 50.0)
    assert four.shape == (4, 2) and len({tuple(r) for r in four}) == 4
    assert setup_offsets(3, 10.0).shape == (3, 2)
    for bad in (0, 5):
        with pytest.raises(ValueError):
            setup_offsets(bad, 1.0)
    assert scene_extent(tiny_scene(num_steps=3)) > 200.0


@pytest.fixture(scope="module")
def traces(wb_batch):
    model = tiny_model().eval()
    out = {}
    for name, pool_id in (("planner_1", 1), ("planner_3", 3)):
        override = torch.full((wb_batch.batch_size, wb_batch.num_reactive), pool_id)
        torch.manual_seed(0)
        with torch.no_grad():
            out[name] = rollout(model, wb_batch, planner_override=override).validate()
    return out


def test_agent_boxes(traces):
    view = sample_view(traces["planner_1"], 0)
    boxes = agent_boxes(view, 1)
    n = len(boxes["slots"])
    assert n >= 2 and boxes["ids"][0] == view.agent_ids[0]
    assert boxes["centers"].shape == (n, 3) and boxes["sizes"].shape == (n, 3)
    assert boxes["yaws"].shape == (n,) and boxes["rgb"].shape == (n, 3)
    assert boxes["roles"][0] == "ego" and len(boxes["labels"]) == n
    assert any("[planner_1]" in label for label in boxes["labels"])
    np.testing.assert_allclose(boxes["centers"][:, :2],
                               view.positions[0, 1, boxes["slots"]], atol=1e-3)


def test_comparison_table_differs_by_planner(traces):
    rows = comparison_table(traces)
    assert [r["setup"] for r in rows] == ["planner_1", "planner_3"]
    for r in rows:
        for key in ("collisions", "ego_collision", "min_ttc", "progress", "planners_used"):
            assert key in r
        for term in TABLE_REWARDS:
            assert math.isfinite(r[f"reward/{term}"])
        assert math.isfinite(r["progress"])
    assert all("planner_1" in p for p in rows[0]["planners"][1:])
    assert all("planner_3" in p for p in rows[1]["planners"][1:])
    assert rows[0]["planners"] != rows[1]["planners"]
    assert any(rows[0][f"reward/{t}"] != rows[1][f"reward/{t}"] for t in TABLE_REWARDS)


def test_comparison_series(traces):
    s = comparison_series(traces)
    R = traces["planner_1"].horizon + 1
    for name in traces:
        assert s["ttc_min"][name].shape == (R,) and s["ego_ttc"][name].shape == (R,)
        assert np.all(s["ttc_min"][name] <= 3.0)
        assert s["reward_step"][name].shape == (R - 1,)
        np.testing.assert_array_equal(s["frames"][name], np.arange(R))


def test_trajectory_segments(traces):
    v = sample_view(next(iter(traces.values())), 0)
    d = 1
    segs = trajectory_segments(v, d)
    ok = v.mask & v.valid[0, d]
    nc = v.num_controlled
    W = v.plans.shape[3]
    s, c = segs["plans"]
    # one strip per valid controlled agent: W segments from its box centre through its plan
    assert s.shape == (int(ok[:nc].sum()) * W, 2, 3) and c.shape == s.shape
    np.testing.assert_allclose(s[0, 0, :2], v.positions[0, d, 0], atol=1e-4)
    np.testing.assert_allclose(s[W - 1, 1, :2], v.plans[0, d, 0, -1], atol=1e-4)
    assert (c[0, 0] == PLANNER_PALETTE[int(v.planner[0, 0])]).all()
    m, _ = segs["motion"]
    assert m.shape[0] == int(ok[nc:].sum()) * W
    drv, _ = segs["driven"]
    seen = (v.valid[0, : d + 1] & v.mask).sum(0)
    assert drv.shape[0] == int((seen[seen >= 2] - 1).sum())


def _loop_segments(strips, colors):
    """The reference: one strip at a time."""
    segs, cols = [], []
    for p, c in zip(strips, colors, strict=True):
        if len(p) >= 2:
            segs.append(np.stack([p[:-1], p[1:]], 1))
            cols.append(np.broadcast_to(np.asarray(c, np.uint8), (len(p) - 1, 2, 3)))
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs).astype(np.float32), np.concatenate(cols).astype(np.uint8)


def _loop_trajectories(view, d, z=0.05):
    """The reference trajectories, agent by agent."""
    def xyz(p):
        return np.c_[p, np.full(len(p), z)].astype(np.float32)
    ok = view.mask & view.valid[0, d]
    nc = view.num_controlled
    plans, pc, motion = [], [], []
    for a in np.flatnonzero(ok):
        start = view.positions[0, d, a][None]
        if a < nc:
            plans.append(xyz(np.concatenate([start, view.plans[0, d, a]])))
            p = int(view.planner[0, a])
            pc.append(PLANNER_PALETTE[p % len(PLANNER_PALETTE)] if p >= 0 else LOG_COLOR)
        else:
            motion.append(xyz(np.concatenate([start, view.background[0, d, a]])))
    driven, dc = [], []
    for a in np.flatnonzero(view.mask):
        seen = view.valid[0, : d + 1, a]
        if seen.sum() >= 2:
            driven.append(xyz(view.positions[0, : d + 1, a][seen]))
            dc.append(ROLE_COLORS[view.roles[a]])
    return {"plans": _loop_segments(plans, pc),
            "motion": _loop_segments(motion, [np.array([170, 170, 170])] * len(motion)),
            "driven": _loop_segments(driven, dc)}


def test_vectorised_segments_match_the_loop(traces):
    rng = np.random.default_rng(0)
    strips = [rng.normal(size=(n, 3)).astype(np.float32) for n in (3, 1, 0, 5, 2)]
    colors = [rng.integers(0, 255, 3) for _ in strips]
    got, want = strips_to_segments(strips, (1, 2, 3)), _loop_segments(strips, [(1, 2, 3)] * 5)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    from workbench.views import _segments

    got = _segments(strips, colors)
    want = _loop_segments(strips, colors)
    assert got[0].shape == (2 + 4 + 1, 2, 3)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    with pytest.raises(ValueError):
        _segments(strips, colors[:2])
    # some agents invalid at some frames: the driven path skips their gaps
    v = sample_view(traces["planner_1"], 0)
    v.valid[0, 1, 2] = False
    v.valid[0, :, 3] = False
    for d in range(v.num_frames):
        got = trajectory_segments(v, d)
        want = _loop_trajectories(v, d)
        for kind in ("plans", "motion", "driven"):
            np.testing.assert_allclose(got[kind][0], want[kind][0], atol=1e-5)
            np.testing.assert_array_equal(got[kind][1], want[kind][1])
            assert got[kind][0].dtype == np.float32 and got[kind][1].dtype == np.uint8


def test_frame_drawables(traces, wb_scenes):
    vs = [sample_view(tr, 0) for tr in traces.values()]
    offsets = setup_offsets(2, 300.0)
    v = vs[0]
    sel = v.agent_ids[1]
    v.collision[0, 2, 2] = True
    frames = frame_drawables(vs, offsets, 2, wb_scenes[0], 0, selected=sel)
    assert len(frames) == 2
    for k, (c, view) in enumerate(zip(frames, vs, strict=True)):
        boxes = agent_boxes(view, 2)
        assert c.ids == boxes["ids"]
        np.testing.assert_allclose(c.centers[:, :2], boxes["centers"][:, :2] + offsets[k],
                                   atol=1e-3)
        assert c.rgb.dtype == np.uint8 and c.rgb.shape == (len(c.ids), 3)
        assert (c.rgb[c.ids.index(sel)] == SELECTED_RGB).all()
        assert set(c.labels) == {int(s) for s in boxes["slots"] if s < view.num_controlled}
        text, pos = c.labels[0]
        assert text.startswith(view.agent_ids[0])
        np.testing.assert_allclose(pos, c.centers[0] + (0, 0, 1.5), atol=1e-5)
        plans = trajectory_segments(view, 2)["plans"][0]
        np.testing.assert_allclose(c.lines["plans"][0][:, :, :2], plans[:, :, :2]
                                   + offsets[k].astype(np.float32), atol=1e-3)
        assert c.lights[0].shape == c.lights[1].shape
    j = frames[0].ids.index(v.agent_ids[2])
    assert (frames[0].rgb[j] == COLLISION_RGB).all()


def test_map_drawables_repeat_per_copy(wb_scenes):
    sc = wb_scenes[0]
    box = focus_box(sc, 0, 30)
    offsets = setup_offsets(3, 500.0)
    out = map_drawables(sc, box, offsets, {"centerlines": (1, 2, 3), "road_edges": (4, 5, 6)})
    assert set(out) == {"centerlines", "road_edges"}
    segs, cols = out["centerlines"]
    n = len(segs) // 3
    assert n > 0 and len(segs) == 3 * n and cols.shape == segs.shape
    assert (cols == (1, 2, 3)).all()
    for k in range(3):
        np.testing.assert_allclose(segs[k * n: (k + 1) * n, :, :2] - segs[:n, :, :2],
                                   np.broadcast_to(offsets[k], (n, 2, 2)), atol=1e-3)


def test_table_and_series_take_views(traces):
    vs = {n: sample_view(tr, 0) for n, tr in traces.items()}
    assert comparison_table(vs) == comparison_table(traces)
    a, b = comparison_series(vs), comparison_series(traces)
    for key in a:
        for n in traces:
            np.testing.assert_array_equal(a[key][n], b[key][n])


def test_log_colour_without_planner(traces):
    v = sample_view(next(iter(traces.values())), 0)
    v.planner[:] = -1
    _, c = trajectory_segments(v, 0)["plans"]
    assert (c == LOG_COLOR).all()


def test_pick_box():
    centers = np.array([[0.0, 0.0], [10.0, 0.0], [0.5, 0.0]])
    yaws = np.array([0.0, math.pi / 2, 0.0])
    sizes = np.array([[4.0, 2.0], [4.0, 2.0], [1.0, 1.0]])
    assert pick_box(centers, yaws, sizes, np.array([-1.5, 0.5])) == 0
    assert pick_box(centers, yaws, sizes, np.array([0.6, 0.1])) == 2  # the smaller box
    assert pick_box(centers, yaws, sizes, np.array([10.5, 1.8])) == 1  # rotated footprint
    assert pick_box(centers, yaws, sizes, np.array([11.5, 0.0])) == 1  # nearest, within 2 m
    assert pick_box(centers, yaws, sizes, np.array([30.0, 30.0])) is None
    assert pick_box(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.zeros(2)) is None


def test_clip_strips_cuts_at_the_box():
    line = np.stack([np.arange(-5.0, 6.0), np.zeros(11)], 1)
    out = clip_strips([line], (-2.0, -1.0, 2.0, 1.0))
    assert len(out) == 1 and out[0][0, 0] == -2 and out[0][-1, 0] == 2
    zig = np.array([[0.0, 0.0], [1.0, 0.0], [9.0, 0.0], [0.0, 0.5], [0.5, 0.5]])
    pieces = clip_strips([zig], (-1.0, -1.0, 2.0, 1.0))
    assert [len(p) for p in pieces] == [2, 2]
    assert clip_strips([np.array([[5.0, 5.0], [6.0, 6.0]])], (0, 0, 1, 1)) == []


def test_focus_box_follows_the_ego():
    sc = tiny_scene(num_steps=11)
    x0, y0, x1, y1 = focus_box(sc, 2, 4, margin=10.0)
    ego = sc.agents.states[sc.ego_index, 2:7, :2]
    assert x0 == pytest.approx(ego[:, 0].min() - 10) and x1 == pytest.approx(
        ego[:, 0].max() + 10)
    assert y0 == pytest.approx(ego[:, 1].min() - 10) and y1 == pytest.approx(
        ego[:, 1].max() + 10)


def test_table_markdown(traces):
    rows = comparison_table(traces)
    text = table_markdown(rows)
    lines = text.splitlines()
    assert len(lines) == 2 + len(TABLE_COLUMNS)
    assert lines[0] == "| metric | " + " | ".join(r["setup"] for r in rows) + " |"
    assert lines[2] == "| collisions (agents) | " + " | ".join(
        str(r["collisions"]) for r in rows) + " |"
    total = next(x for x in lines if x.startswith("| reward: total |"))
    assert total.split(" | ")[1:] == [f"{r['reward/total']:.2f}" for r in rows[:-1]] + [
        f"{rows[-1]['reward/total']:.2f} |"]
