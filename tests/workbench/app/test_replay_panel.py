"""The Recordings tab in Chromium: an exported comparison replays as the live view drew it (the
same drawables, labels, table), with a banner, the live controls disabled and the camera
fitted; back to live enables them again."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.workbench.app.browser import ARTIFACTS, dismiss_notices, open_page, pick, wait_until
from workbench import layout, views
from workbench.replay_view import NO_LIGHTS

STEP = 2
CLIP = 3.0  # the exported recording's TTC clip (RolloutLogger's default)


def _texts(frame):
    return [{s: t for s, (t, _) in c.labels.items()} for c in frame]


def _shot(page, name: str) -> None:
    """A screenshot once the page has drawn (the software-WebGL notice closed: it covers the
    first copy's title)."""
    dismiss_notices(page)
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / f"replay-{name}.png"))


def _assert_same_frame(got, want, got_off, want_off):
    """Copy by copy: the same agents, box centres (relative to the copy), colours (roles,
    collisions, the selection), label texts and plan / motion / driven segments."""
    assert len(got) == len(want)
    for k, (x, y) in enumerate(zip(want, got, strict=True)):
        assert y.ids == x.ids, k
        dx = np.r_[want_off[k] - got_off[k], 0.0].astype(np.float32)
        np.testing.assert_allclose(y.centers + dx, x.centers, atol=1e-3)
        np.testing.assert_array_equal(y.rgb, x.rgb)
        assert {s: t for s, (t, _) in y.labels.items()} == \
            {s: t for s, (t, _) in x.labels.items()}
        for kind in ("plans", "motion", "driven"):
            assert len(y.lines[kind][0]) == len(x.lines[kind][0]), kind
            np.testing.assert_allclose(y.lines[kind][0] + dx, x.lines[kind][0], atol=1e-3)
            np.testing.assert_array_equal(y.lines[kind][1], x.lines[kind][1])


@pytest.mark.slow
def test_replay_equals_live(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(view.idle, what="the first redraws")
    view.scene_panel.all_labels.value = True  # every controlled agent's planner label
    view.scene_panel.step_slider.value = STEP  # as the page's slider: redraws the frame
    wait_until(view.idle, what="the step's frame")
    with view.lock:
        live = dict(view.views)
        live_off, live_box = view.offsets.copy(), view.box
        live_frame = view._frame(STEP)
        selected = view.selected
    live_rows = views.comparison_table(live, reward_config=view.session.reward_config)
    _shot(page, "live")

    page.get_by_role("tab", name="Recordings").click()
    with page.expect_download():
        page.get_by_role("button", name="Export comparison (.rrd)").click()
    wait_until((app.recordings_dir / "comparison.rrd").exists, what="the export")
    pick(page, "Recording", "comparison.rrd")
    page.get_by_role("button", name="Open recording").click()
    banner = page.get_by_text("live controls disabled; Back to live scene").first
    banner.wait_for(timeout=30_000)
    wait_until(lambda: view.replay is not None and view.views is view.replay.views
               and view.idle(), what="the replay")
    rep = view.replay
    assert rep.label.startswith("all 2 traces of") and list(rep.views) == list(live)
    assert view.banner.visible and "comparison.rrd" in view.banner.content
    assert "Replaying" in view.status.content

    # the replayed views draw what the live ones drew, in the live layout ...
    same = layout.copy_drawables(list(rep.views.values()), live_off,
                                 layout.offset_frames(live_box, live_off), STEP, NO_LIGHTS, 0,
                                 selected, True)
    _assert_same_frame(same, live_frame, live_off, live_off)
    assert any(_texts(live_frame)), "no label drawn"
    # ... and the view shows them in its own layout, through the same drawing path
    with view.lock:
        assert int(view.scene_panel.step_slider.value) == STEP
        frame = view._frame(STEP)
        off = view.offsets.copy()
        d = view.drawer
        for k, c in enumerate(frame):
            np.testing.assert_allclose(d.boxes[k].batched_positions, c.centers, atol=1e-5)
            assert d.boxes[k].visible
        shown = {key: st[0] for key, st in d.label_state.items() if st is not None}
        drawn_lines = {kind: d.lines[(0, kind)].visible for kind in ("plans", "driven")}
    unclipped = views.frame_drawables(list(rep.views.values()), off, STEP, NO_LIGHTS, 0,
                                      selected)
    want = views.frame_drawables(list(live.values()), live_off, STEP, view.session.scene,
                                 view.session.t, selected)
    _assert_same_frame(unclipped, want, off, live_off)
    names = {n for v in rep.views.values() for n in v.planner_names}
    assert shown and any(f"[{n}]" in t for t in shown.values() for n in names), shown
    assert drawn_lines == {"plans": True, "driven": True}

    # the Compare table from the recording equals the live one (TTC clipped as recorded)
    rows = views.comparison_table(rep.views, reward_config=view.session.reward_config)
    for x, y in zip(live_rows, rows, strict=True):
        x = dict(x, min_ttc=min(x["min_ttc"], CLIP))
        for key, val in x.items():
            if isinstance(val, float):
                assert y[key] == pytest.approx(val, rel=1e-6, abs=1e-6, nan_ok=True), key
            else:
                assert y[key] == val, key
    table = view.compare.table_md.content
    assert "Replayed from `comparison.rrd`" in table
    for r in rows:
        assert f"| {r['setup']} " in table.split("\n\n", 1)[1] or r["setup"] in table
        if not math.isnan(r["reward/total"]):
            assert f"{r['reward/total']:.2f}" in table
    assert view.compare.plots.ttc is not None

    # live-only controls disabled, the camera on the replayed copies
    assert view.edit.live_controls and all(h.disabled for h in view.edit.live_controls)
    assert all(h.disabled for h in view.compare.live_controls)
    assert view.scene_panel.window.disabled
    page.get_by_role("tab", name="Edit").click()
    assert page.get_by_role("button", name="Apply edits").is_disabled()
    x0, y0, x1, y1 = rep.box
    cx = (x0 + x1 + off[:, 0].min() + off[:, 0].max()) / 2
    band = layout.TITLE_FRACTION * max(x1 - x0, y1 - y0)  # the titles above the frames
    cy = (y0 + y1 + off[:, 1].min() + off[:, 1].max() + band) / 2
    wait_until(lambda: np.allclose(np.asarray(view.client.camera.look_at)[:2], (cx, cy),
                                   atol=1.0), what="the camera on the replay")
    page.get_by_role("tab", name="Compare").click()
    page.get_by_text("Replayed from").first.wait_for(timeout=30_000)
    _shot(page, "compare")
    page.get_by_role("tab", name="Recordings").click()
    _shot(page, "side-by-side")

    # another step redraws the replay; one trace alone replays as one copy
    view.scene_panel.step_slider.value = STEP + 1
    wait_until(view.idle, what="the replay's step")
    with view.lock:
        for k, c in enumerate(view._frame(STEP + 1)):
            np.testing.assert_allclose(d.boxes[k].batched_positions, c.centers, atol=1e-5)
    one = next(o for o in view.replay_panel.choices if o.startswith("1: "))
    pick(page, "Trace", one)
    wait_until(lambda: view.replay is not rep and view.replay is not None
               and len(view.views) == 1 and view.idle(), what="one trace")
    _shot(page, "one-trace")

    # back to live: the controls again, the banner gone, a live redraw
    page.get_by_role("button", name="Back to live scene").click()
    wait_until(lambda: view.replay is None and view.idle() and view.traces,
               what="the live scene")
    assert not view.banner.visible
    assert not any(h.disabled for h in view.edit.live_controls)
    assert not any(h.disabled for h in view.compare.live_controls)
    assert not view.scene_panel.window.disabled
    assert "Replayed" not in view.compare.table_md.content
    page.get_by_role("tab", name="Edit").click()
    assert page.get_by_role("button", name="Apply edits").is_enabled()
    _shot(page, "back-live")
