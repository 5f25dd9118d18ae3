"""The scene handles of a tab: made once, then updated in place (a real viser server on
127.0.0.1; its scene API queues the messages a browser would get)."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from workbench.app.drawing import MAP_STYLE, SceneDrawer, yaw_quaternions
from workbench.sample_view import sample_view
from workbench.views import focus_box, frame_drawables, map_drawables, setup_offsets


@pytest.fixture()
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def _messages(srv: viser.ViserServer) -> list:
    """The messages queued on the broadcast buffer so far, in order (viser 1.1 internals)."""
    buf = srv._websock_server.get_message_buffer()
    with buf.buffer_lock:
        return [buf.message_from_id[i] for i in sorted(buf.message_from_id)]


@pytest.fixture(scope="module")
def views_and_scene(wb_trace, wb_scenes):
    return [sample_view(wb_trace, 0), sample_view(wb_trace, 1)], wb_scenes[0]


def test_yaw_quaternions():
    q = yaw_quaternions(np.array([0.0, np.pi]))
    np.testing.assert_allclose(q, [[1, 0, 0, 0], [0, 0, 0, 1]], atol=1e-6)
    assert q.dtype == np.float32


def test_redraws_reuse_every_handle(server, views_and_scene):
    vs, scene = views_and_scene
    clicks = []
    d = SceneDrawer(server.scene, lambda k, ev: clicks.append(k))
    offsets = setup_offsets(2, 400.0)
    box = focus_box(scene, 0, 30)
    colors = {kind: rgb for kind, (rgb, _w) in MAP_STYLE.items()}
    d.draw_map(map_drawables(scene, box, offsets, colors), [("1: a", (0, 0, 0)),
                                                            ("2: b", (400, 0, 0))])
    d.draw_frame(frame_drawables(vs, offsets, 0, scene, 0))
    handles = d.handles()
    made = d.created
    assert made == len(handles) and len(d.boxes) == 2 and d.labels
    n0 = len(_messages(server))

    for step in (1, 2, 3, 0):  # step changes: only updates, the same handle objects
        frame = frame_drawables(vs, offsets, step, scene, 0, selected=vs[0].agent_ids[1])
        d.draw_frame(frame)
        assert d.created == made
        assert [id(h) for h in d.handles()] == [id(h) for h in handles]
        np.testing.assert_allclose(d.boxes[0].batched_positions, frame[0].centers, atol=1e-6)
        np.testing.assert_array_equal(d.boxes[1].batched_colors, frame[1].rgb)
        assert d.box_sets[1][0] == frame[1].ids
        segs = frame[0].lines["plans"][0]
        np.testing.assert_allclose(d.lines[(0, "plans")].points, segs, atol=1e-6)
    new = _messages(server)[n0:]
    kinds = {type(m).__name__ for m in new}
    assert new and "RemoveSceneNodeMessage" not in kinds
    assert not any(type(m).__name__.endswith(("MeshesMessage", "LineSegmentsMessage",
                                              "LabelMessage", "PointCloudMessage"))
                   for m in new), kinds  # no node was added again

    # fewer agents in a copy (a deletion): the batched mesh keeps its handle, new count
    frame = frame_drawables(vs, offsets, 0, scene, 0)
    c = frame[0]
    keep = slice(0, len(c.ids) - 2)
    c.ids, c.centers, c.yaws = c.ids[keep], c.centers[keep], c.yaws[keep]
    c.sizes, c.rgb = c.sizes[keep], c.rgb[keep]
    d.draw_frame(frame)
    assert d.created == made and d.boxes[0].batched_positions.shape == (len(c.ids), 3)
    assert d.boxes[0].batched_wxyzs.shape == (len(c.ids), 4)
    assert d.boxes[0].batched_colors.shape == (len(c.ids), 3)

    # one copy instead of two: the second copy is hidden, not removed
    d.draw_frame(frame[:1])
    assert d.created == made and not d.boxes[1].visible and 1 not in d.box_sets
    assert all(not h.visible for (k, _kind), h in d.lines.items() if k == 1)
    assert all(not d.labels[key].visible for key in d.labels if key[0] == 1)
    d.draw_map(map_drawables(scene, box, offsets[:1], colors), [("1: a", (0, 0, 0))])
    assert not d.setup_labels[1].visible and d.setup_labels[0].visible
    # and back to two: shown again with the same handles
    d.draw_frame(frame_drawables(vs, offsets, 1, scene, 0))
    assert d.boxes[1].visible and d.created == made
    assert [id(h) for h in d.handles()] == [id(h) for h in handles]


def test_empty_lines_hide_the_handle(server):
    d = SceneDrawer(server.scene, lambda k, ev: None)
    segs = np.zeros((2, 2, 3), np.float32)
    segs[:, 1, 0] = 1.0
    cols = np.full((2, 2, 3), 9, np.uint8)
    d.draw_map({"centerlines": (segs, cols)}, [])
    h, edges = d.map_lines["centerlines"], d.map_lines["road_edges"]
    assert h.visible and not edges.visible  # nothing to show yet: made hidden
    assert not d.overlays["frames"].visible  # no frames given: hidden
    assert d.created == len(MAP_STYLE) + 1
    d.draw_map({}, [])
    assert not h.visible and d.map_lines["centerlines"] is h
    d.draw_map({"centerlines": (segs[:1], cols[:1]), "road_edges": (segs, cols)}, [])
    assert h.visible and h.points.shape == (1, 2, 3) and d.map_lines["road_edges"] is edges
    assert edges.visible and edges.points.shape == (2, 2, 3)
    assert d.created == len(MAP_STYLE) + 1


def test_frames_titles_and_spread_labels(server, views_and_scene):
    """The copies' frames are one line-segment handle in the setup colours; with the view's
    scale known, labels of agents side by side are moved apart (with leader lines), none
    covering another, and the ego's stays above it."""
    from workbench import layout

    vs, scene = views_and_scene
    d = SceneDrawer(server.scene, lambda k, ev: None)
    lay = layout.copy_layout(focus_box(scene, 0, 30), 2, 1.5)
    colors = {kind: rgb for kind, (rgb, _w) in MAP_STYLE.items()}
    d.draw_map(map_drawables(scene, lay.box, lay.offsets, colors), lay.titles(["a", "b"]),
               lay.frame_segments())
    fr = d.overlays["frames"]
    assert fr.visible and fr.points.shape == (8, 2, 3)
    assert (fr.colors[:4] == layout.SETUP_COLORS[0]).all()
    assert [h.text for h in d.setup_labels] == ["1: a", "2: b"]
    d.draw_map({}, [])  # a replay: no frames, no titles
    assert not fr.visible and not any(h.visible for h in d.setup_labels)

    jam = {s: (f"veh{s} [planner_1]", np.array([0.5 * s, 0.3 * s, 1.5], np.float32))
           for s in range(6)}
    assert d.spread_labels(jam) == (jam, [])  # scale unknown: left as they are
    d.metres_per_px = 0.3
    out, leaders = d.spread_labels(jam)
    lift = layout.LABEL_LIFT_PX * 0.3
    assert out[0][1][1] == pytest.approx(jam[0][1][1] + lift)  # the ego (slot 0) stays
    rects = []
    for s, (text, pos) in out.items():
        w, h = layout.label_size(text, 0.3, 0.9)
        rects.append((pos[0] - w / 2, pos[1], pos[0] + w / 2, pos[1] + h))
        np.testing.assert_allclose(pos[[0, 2]], jam[s][1][[0, 2]])  # moved along y only
    assert layout.frames_overlap(np.array(rects)) >= -1e-6
    assert len(leaders) == sum(abs(out[s][1][1] - jam[s][1][1] - lift) > 1e-6 for s in out)
    assert leaders
    copies = frame_drawables(vs, lay.offsets, 0, scene, 0)
    d.draw_frame(copies)
    assert d.overlays["leaders"].points.shape[1:] == (2, 3)


def test_the_legend_is_built_from_the_drawing_constants():
    from maple.rollout import planner_names
    from workbench import layout, views
    from workbench.app.drawing import LINE_THICKNESS
    from workbench.app.legend import legend_html
    from workbench.app.widgets import css
    from workbench.rerun.schema import ROLE_COLORS

    names = planner_names(3)
    text = legend_html(names, ["default", "selector"])
    want = [*ROLE_COLORS.tolist(), views.SELECTED_RGB.tolist(), views.COLLISION_RGB.tolist(),
            *[rgb for rgb, _w in MAP_STYLE.values()], *views.PLANNER_PALETTE[:4].tolist(),
            *layout.SETUP_COLORS[:2]]
    for rgb in want:
        assert css(tuple(int(v) for v in rgb)) in text, rgb
    from workbench.closed_loop_view import imagined_rgb, simulated_rgb

    for rgb in (imagined_rgb(0), simulated_rgb(0)):
        assert css(tuple(int(v) for v in rgb)) in text, rgb
    for name in [*names, "1: default", "2: selector", "lane centre", "background motion",
                 "imagined at the latest replan", "simulated over the same seconds"]:
        assert name in text, name
    assert set(LINE_THICKNESS) == {"plans", "motion", "driven", "imagined", "simulated"}
