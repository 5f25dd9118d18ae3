"""The copies' layout, the camera fit, the clipping of a copy to its frame and the labels'
placement (workbench.layout: pure maths, no server)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench import layout
from workbench.layout import (
    SETUP_COLORS,
    clip_copy,
    clip_segments,
    copy_drawables,
    copy_layout,
    fit_view,
    frame_segments,
    frames_overlap,
    grids,
    label_size,
    place_labels,
    project,
)
from workbench.rerun.schema import ROLE_COLORS
from workbench.sample_view import sample_view
from workbench.views import COLLISION_RGB, SELECTED_RGB, focus_box

BOXES = [(0.0, 0.0, 120.0, 300.0), (-50.0, 10.0, 250.0, 110.0), (5.0, 5.0, 105.0, 105.0)]
ASPECTS = [0.8, 1.0, 1.3, 1.8, 2.5]


@pytest.fixture(scope="module")
def scene_and_views(wb_trace, wb_scenes):
    return wb_scenes[0], [sample_view(wb_trace, 0), sample_view(wb_trace, 0)]


def test_grids_have_no_empty_row_or_column():
    assert grids(1) == [(1, 1)]
    assert sorted(grids(2)) == [(1, 2), (2, 1)]
    assert sorted(grids(3)) == [(1, 3), (2, 2), (3, 1)]
    assert (2, 2) in grids(4) and (3, 2) not in grids(4)


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("aspect", ASPECTS)
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_frames_never_overlap_and_hold_their_titles(box, aspect, n):
    lay = copy_layout(box, n, aspect)
    assert lay.offsets.shape == (n, 2) and lay.frames.shape == (n, 4)
    w, h = box[2] - box[0], box[3] - box[1]
    np.testing.assert_allclose(lay.frames[:, 2] - lay.frames[:, 0], w)
    np.testing.assert_allclose(lay.frames[:, 3] - lay.frames[:, 1], h)
    np.testing.assert_allclose(lay.offsets[0], 0.0)  # copy 1 stays where the scene is
    if n > 1:
        assert frames_overlap(lay.frames) >= layout.MIN_GAP - 1e-9
    # a title lies in its frame's band, outside every frame
    for text, (x, y, _z) in lay.titles([f"s{k}" for k in range(n)]):
        k = int(text.split(":")[0]) - 1
        assert lay.frames[k, 3] < y < lay.frames[k, 3] + lay.title_band
        assert not any(f[0] <= x <= f[2] and f[1] <= y <= f[3] for f in lay.frames)
    x0, y0, x1, y1 = lay.region
    assert x0 <= lay.frames[:, 0].min() and x1 >= lay.frames[:, 2].max()
    assert y0 <= lay.frames[:, 1].min() and y1 >= lay.frames[:, 3].max() + lay.title_band - 1e-9


def test_the_grid_follows_the_canvas_and_the_box():
    tall, wide = (0.0, 0.0, 100.0, 300.0), (0.0, 0.0, 300.0, 100.0)
    assert (copy_layout(tall, 2, 1.3).cols, copy_layout(tall, 2, 1.3).rows) == (2, 1)
    assert (copy_layout(wide, 2, 1.3).cols, copy_layout(wide, 2, 1.3).rows) == (1, 2)
    assert copy_layout(BOXES[2], 4, 1.2).cols == 2
    for bad in (0, 5):
        with pytest.raises(ValueError):
            copy_layout(tall, bad)
    with pytest.raises(ValueError):
        copy_layout((0, 0, 0, 10), 1)
    with pytest.raises(ValueError):
        copy_layout(tall, 2, aspect=float("nan"))


def test_frame_segments_outline_each_frame_in_its_setup_colour():
    lay = copy_layout(BOXES[0], 3, 1.5)
    segs, cols = frame_segments(lay.frames)
    assert segs.shape == (12, 2, 3) and cols.shape == (12, 2, 3) and cols.dtype == np.uint8
    for k, f in enumerate(lay.frames):
        s = segs[4 * k: 4 * k + 4]
        assert (cols[4 * k: 4 * k + 4] == SETUP_COLORS[k]).all()
        np.testing.assert_allclose(s[:, :, 0].min(), f[0], atol=1e-3)
        np.testing.assert_allclose(s[:, :, 1].max(), f[3], atol=1e-3)
        np.testing.assert_allclose(s[:, 1], np.roll(s[:, 0], -1, axis=0))  # a closed loop


def test_setup_colours_are_not_the_agents_colours():
    agent = [*ROLE_COLORS.astype(int).tolist(), SELECTED_RGB.tolist(), COLLISION_RGB.tolist()]
    for rgb in SETUP_COLORS:
        assert min(np.abs(np.subtract(rgb, a)).sum() for a in agent) > 120, rgb
    from workbench.app.compare_panel import SETUP_RGB

    assert SETUP_RGB is SETUP_COLORS  # the Compare plots use the same palette


@pytest.mark.parametrize("box", BOXES)
@pytest.mark.parametrize("aspect", ASPECTS)
@pytest.mark.parametrize("n", [1, 2, 4])
def test_the_fit_contains_the_region_and_fills_the_canvas(box, aspect, n):
    fov, hpx = math.radians(50), 800.0
    wpx = aspect * hpx
    region = copy_layout(box, n, aspect).region
    pos, look = fit_view(region, fov, aspect)
    x0, y0, x1, y1 = region
    corners = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float64)
    px = project(corners, pos, look, fov, wpx, hpx)
    assert (px[:, 0] >= 0).all() and (px[:, 0] <= wpx).all()
    assert (px[:, 1] >= 0).all() and (px[:, 1] <= hpx).all()
    span = px.max(0) - px.min(0)
    fill = max(span[0] / wpx, span[1] / hpx)
    assert fill > 1 / layout.FIT_MARGIN - 0.01  # tight: the region fills one side
    # world +y is screen up, +x screen right (the titles read left to right, above)
    assert px[2, 1] < px[1, 1] and px[1, 0] > px[0, 0]


def test_clip_segments_cuts_at_the_frame():
    rect = (0.0, 0.0, 10.0, 10.0)
    segs = np.array([[[1, 1, 0], [4, 4, 0]],      # inside
                     [[5, 5, 0], [15, 5, 0]],     # leaves: cut at x = 10
                     [[-5, 5, 0], [15, 5, 0]],    # crosses: cut at both sides
                     [[11, 0, 0], [11, 10, 0]],   # outside, parallel to a side
                     [[-3, -3, 0], [-1, 20, 0]]], np.float32)
    cols = np.arange(5 * 6, dtype=np.uint8).reshape(5, 2, 3)
    out, c = clip_segments(segs, cols, rect)
    assert len(out) == 3 and c.shape == (3, 2, 3)
    np.testing.assert_allclose(out[0], segs[0])
    np.testing.assert_allclose(out[1], [[5, 5, 0], [10, 5, 0]], atol=1e-5)
    np.testing.assert_allclose(out[2], [[0, 5, 0], [10, 5, 0]], atol=1e-5)
    np.testing.assert_array_equal(c, cols[:3])


def _inside(p, f, tol=1e-3):
    p = np.asarray(p).reshape(-1, np.shape(p)[-1])
    return ((p[:, 0] >= f[0] - tol) & (p[:, 0] <= f[2] + tol) & (p[:, 1] >= f[1] - tol)
            & (p[:, 1] <= f[3] + tol)).all()


def test_an_agent_leaving_its_copy_never_reaches_the_next(scene_and_views):
    """Everything of a copy lies in its own frame, also for an agent driven far out of it
    (into where the next copy is drawn), at every frame of the rollout."""
    scene, vs = scene_and_views
    box = focus_box(scene, 0, 30)
    lay = copy_layout(box, 2, 2.0)
    v = vs[0]
    far = v.positions.copy()
    a = 1  # a reactive agent drives off to the right, through the gap, into copy 2's place
    far[0, :, a, 0] += np.linspace(0.0, 3 * (box[2] - box[0]), v.num_frames)
    v.positions = far
    v.plans = v.plans + np.array([lay.offsets[1][0], 0.0])  # plans pointing into copy 2
    for step in range(v.num_frames):
        copies = copy_drawables(vs, lay.offsets, lay.frames, step, scene, 0, all_labels=True)
        for c, f in zip(copies, lay.frames, strict=True):
            assert _inside(c.centers, f) and c.sizes.shape[0] == len(c.ids)
            assert all(_inside(pos, f) for _t, pos in c.labels.values())
            for segs, cols in c.lines.values():
                assert len(segs) == len(cols) and _inside(segs.reshape(-1, 3), f)
            assert _inside(c.lights[0], f) if len(c.lights[0]) else True
    last = copy_drawables(vs, lay.offsets, lay.frames, v.num_frames - 1, scene, 0)
    assert v.agent_ids[a] not in last[0].ids  # it left its frame: not drawn


def test_labels_only_for_the_ego_and_the_selected_agent(scene_and_views):
    scene, vs = scene_and_views
    v = vs[0]
    lay = copy_layout(focus_box(scene, 0, 30), 2, 1.5)
    plain = copy_drawables(vs, lay.offsets, lay.frames, 0, scene, 0)
    assert all(set(c.labels) == {0} for c in plain)  # the ego only
    assert plain[0].labels[0][0].startswith(v.agent_ids[0])
    bg = v.num_controlled + int(np.flatnonzero(v.mask[v.num_controlled:]
                                               & v.valid[0, 0, v.num_controlled:])[0])
    for sel in (v.agent_ids[2], v.agent_ids[bg]):
        got = copy_drawables(vs, lay.offsets, lay.frames, 0, scene, 0, selected=sel)
        s = v.agent_ids.index(sel)
        assert all(set(c.labels) == {0, s} for c in got)
        assert got[0].labels[s][0].startswith(sel)
    every = copy_drawables(vs, lay.offsets, lay.frames, 0, scene, 0, all_labels=True)
    ctrl = {s for s in range(v.num_controlled) if v.mask[s] and v.valid[0, 0, s]}
    assert set(every[0].labels) == {s for s in ctrl
                                    if _inside(every[0].labels[s][1], lay.frames[0])}
    assert len(every[0].labels) >= 2


def test_clip_copy_keeps_arrays_aligned(scene_and_views):
    scene, vs = scene_and_views
    lay = copy_layout(focus_box(scene, 0, 30), 1)
    c = copy_drawables(vs[:1], lay.offsets, lay.frames, 0, scene, 0)[0]
    small = (c.centers[0, 0] - 1, c.centers[0, 1] - 1, c.centers[0, 0] + 1, c.centers[0, 1] + 1)
    d = clip_copy(c, small)
    assert d.ids == [c.ids[0]] and d.centers.shape == (1, 3) and d.rgb.shape == (1, 3)
    assert d.yaws.shape == (1,) and set(d.labels) <= {0}


def test_placed_labels_never_overlap():
    rng = np.random.default_rng(0)
    mpp = 0.4
    texts = [f"veh{i} [planner_{i % 3 + 1}]" for i in range(12)]
    anchors = rng.normal(0, 6, (12, 2))  # a jam: labels would pile on each other
    sizes = np.array([label_size(t, mpp, 0.9) for t in texts])
    lift = layout.LABEL_LIFT_PX * mpp
    dy = place_labels(anchors, sizes, lift, tries=40)
    assert dy[0] == pytest.approx(lift)  # the first (the ego) keeps its place
    rects = np.c_[anchors[:, 0] - sizes[:, 0] / 2, anchors[:, 1] + dy,
                  anchors[:, 0] + sizes[:, 0] / 2, anchors[:, 1] + dy + sizes[:, 1]]
    assert frames_overlap(rects) >= -1e-9
    # labels far apart stay straight above their agents
    apart = np.array([[0.0, 0.0], [500.0, 0.0]])
    np.testing.assert_allclose(place_labels(apart, sizes[:2], lift), lift)
    w, h = label_size("ego [ego]", 0.5, 1.0)
    assert w == pytest.approx((0.6 * 9 + 0.6) * 12 * 0.5) and h > 0


def test_metres_per_px_takes_a_tall_canvas_as_hidpi():
    d, fov = 100.0, math.radians(50)
    full = 2 * d * math.tan(fov / 2)
    assert layout.metres_per_px(d, fov, 900) == pytest.approx(full / 900)
    assert layout.metres_per_px(d, fov, 2000) == pytest.approx(full / 1000)  # 2x display
    assert layout.metres_per_px(d, fov, 700) == pytest.approx(full / 700)  # adaptive dpr
