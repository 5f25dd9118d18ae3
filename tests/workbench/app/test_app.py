"""The viser app, really served on 127.0.0.1 and driven by headless Chromium (Debian's
``chromium`` package through Playwright's ``executable_path``; no browser download)."""

from __future__ import annotations

import re
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.scene.io import load_scene, save_scene
from tests.workbench.app.browser import (
    ARTIFACTS,
    look_down,
    open_page,
    pick,
    set_number,
    text_box,
    wait_until,
)
from workbench.app import WorkbenchApp, is_loopback, list_files
from workbench.edits import DeleteAgent, SetSize


def test_serves_http_200_on_loopback(app):
    assert app.host == "127.0.0.1" and app.warning is None
    with urllib.request.urlopen(app.url, timeout=10) as r:
        assert r.status == 200
        assert b"<html" in r.read().lower()


def test_wide_bind_warns(models, tmp_path, wb_scenes):
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and not is_loopback("0.0.0.0")
    wb = WorkbenchApp(models, scenes_dir=tmp_path / "s", recordings_dir=tmp_path / "r",
                      scene=wb_scenes[0], host="0.0.0.0", port=0)
    try:
        assert wb.warning and "other machines" in wb.warning
    finally:
        wb.stop()


def test_list_files_stays_in_folder(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.json.gz").write_bytes(b"")
    (tmp_path / "c.txt").write_text("")
    assert list_files(tmp_path, (".json", ".json.gz")) == ["a.json", "sub/b.json.gz"]


def test_the_scene_picker_lists_scene_files_only(tmp_path):
    from workbench.app import list_scene_files

    for name in ("a.json", "summary.json", "sub/b.json.gz", "sub/summary.json", "c.txt"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("{}")
    assert list_scene_files(tmp_path) == ["a.json", "sub/b.json.gz"]


@pytest.mark.slow
def test_browser_edit_rerun_compare(browser, app):
    """Loads the page, selects an agent, applies an edit, sees the rollout rerun and the
    comparison table change; an invalid edit is refused in the page; a screenshot is kept."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    assert "untrained model" in page.content()
    # under the sliders: the window start and the shown rollout step in steps and seconds
    t_text = page.get_by_text("· rollout step").first
    t_text.wait_for(timeout=30_000)
    assert re.search(r"window t = \d+ \(\d+\.\d s\) · rollout step \d+ / \d+ \(\+\d+\.\d s\)",
                     t_text.inner_text()), t_text.inner_text()
    page.get_by_role("tab", name="Compare").click()
    table = page.locator("table").first
    table.wait_for(timeout=30_000)
    before = table.inner_text()
    assert "default" in before and "selector" in before
    draws = view.draws

    trace = view.traces["default"]
    aid = trace.agent_ids[0][1]  # the nearest reactive agent
    page.get_by_role("tab", name="Edit").click()
    pick(page, "Agent", aid)
    wait_until(lambda: view.selected == aid, what="the selection")
    page.get_by_text(f"{aid}").first.wait_for()
    i = view.session.scene.agents.ids.index(aid)
    old_len = float(view.session.scene.agents.length[i])
    set_number(page, "length (m)", f"{old_len + 3.0:.1f}")
    set_number(page, "width (m)", "2.8")
    wait_until(lambda: abs(float(view.edit.f_length.value) - (old_len + 3.0)) < 0.06,
               what="the length field to reach the server")
    page.get_by_role("button", name="Apply edits").click()
    wait_until(lambda: len(view.session.history.edits) == 1 and view.draws > draws,
               what="the edit and its rerun")
    assert view.session.scene.agents.length[i] == pytest.approx(old_len + 3.0, abs=0.06)
    page.get_by_role("tab", name="Compare").click()
    page.get_by_text("edits: 1;").first.wait_for(timeout=30_000)
    after = table.inner_text()
    assert after != before
    page.screenshot(path=str(ARTIFACTS / "edit-compare.png"), full_page=True)

    # an invalid edit: a message in the page, nothing applied, the server keeps serving
    page.get_by_role("tab", name="Edit").click()
    set_number(page, "width (m)", "-1")
    wait_until(lambda: float(view.edit.f_width.value) < 0, what="the width field")
    page.get_by_role("button", name="Apply edits").click()
    page.get_by_text("Not applied").first.wait_for(timeout=30_000)
    assert f"agents[{aid}].width" in page.content()
    assert len(view.session.history.edits) == 1
    page.screenshot(path=str(ARTIFACTS / "invalid-edit.png"))

    # clicking a box: the click's ray (straight down onto another agent) selects it
    other = trace.agent_ids[0][2]
    boxes = view.box_sets[0]
    x, y = boxes[1][boxes[0].index(other)]
    view._clicked(0, SimpleNamespace(ray_origin=(x + 0.3, y, 80.0), ray_direction=(0, 0, -1)))
    assert view.selected == other
    page.get_by_role("tab", name="Edit").click()
    page.get_by_text(f"**{other}**".strip("*")).first.wait_for(timeout=30_000)
    # dragging the gizmo (its pose set as a drag would, then released): a MoveAgent edit
    j = view.session.scene.agents.ids.index(other)
    t0 = view.session.t
    x0, y0 = view.session.scene.agents.states[j, t0, :2]
    view.edit.gizmo.position = (float(x0) + 0.5, float(y0), 0.8)
    view.edit.gizmo_moved()
    wait_until(lambda: len(view.session.history.edits) == 2, what="the gizmo move")
    x1, y1 = view.session.scene.agents.states[j, t0, :2]
    assert x1 == pytest.approx(x0 + 0.5, abs=1e-3) and y1 == pytest.approx(y0, abs=1e-3)
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: len(view.session.history.edits) == 1, what="the undo")

    # undo goes back to the original rollout
    page.get_by_role("button", name="Undo").click()
    wait_until(lambda: not view.session.history.edits, what="the undo")
    page.get_by_role("tab", name="Compare").click()
    page.get_by_text("edits: 0;").first.wait_for(timeout=30_000)
    with urllib.request.urlopen(app.url, timeout=10) as r:
        assert r.status == 200


@pytest.mark.slow
def test_two_clients_edit_independently(browser, app):
    page1, v1 = open_page(browser, app, 1)
    page2, v2 = open_page(browser, app, 2)
    assert v1 is not v2 and v1.session is not v2.session
    aid = v1.traces["default"].agent_ids[0][1]
    page1.get_by_role("tab", name="Edit").click()
    pick(page1, "Agent", aid)
    wait_until(lambda: v1.selected == aid, what="the selection")
    page1.get_by_role("button", name="Delete agent").click()
    wait_until(lambda: aid not in v1.session.scene.agents.ids, what="the delete")
    page1.get_by_role("tab", name="Compare").click()
    page1.get_by_text("edits: 1;").first.wait_for(timeout=30_000)
    # the other tab still has the agent, no edit, and its own table
    assert aid in v2.session.scene.agents.ids and not v2.session.history.edits
    page2.get_by_role("tab", name="Compare").click()
    page2.get_by_text("edits: 0;").first.wait_for(timeout=30_000)
    assert page2.get_by_text("edits: 1;").count() == 0
    # scene browser in tab 2: loading another scene leaves tab 1's scene alone
    page2.get_by_role("tab", name="Scene").click()
    pick(page2, "Scene file", "second.json")
    page2.get_by_role("button", name="Load scene").click()
    wait_until(lambda: v2.session.scene.meta.scene_id != v1.session.scene.meta.scene_id,
               what="the second scene")
    assert len(v1.session.history.edits) == 1


@pytest.mark.slow
def test_save_export_and_replay(browser, app, tmp_path):
    page, view = open_page(browser, app, 1)
    page.get_by_role("tab", name="Edit").click()
    # a name leaving the scenes folder is refused in the page
    box = text_box(page, "Save as")
    box.fill("../escape.json")
    box.press("Tab")
    wait_until(lambda: view.edit.save_name.value == "../escape.json", what="the name")
    page.get_by_role("button", name="Save scene JSON").click()
    page.get_by_text("outside the directory").first.wait_for(timeout=30_000)
    assert not (tmp_path / "escape.json").exists()
    box.fill("mine.json")
    box.press("Tab")
    wait_until(lambda: view.edit.save_name.value == "mine.json", what="the name")
    page.get_by_role("button", name="Save scene JSON").click()
    wait_until(lambda: (app.scenes_dir / "mine.json").exists(), what="the saved scene")
    assert load_scene(app.scenes_dir / "mine.json").meta.scene_id == \
        view.session.scene.meta.scene_id

    page.get_by_role("tab", name="Recordings").click()
    with page.expect_download() as dl:  # the browser gets a copy too
        page.get_by_role("button", name="Export comparison (.rrd)").click()
    assert dl.value.suggested_filename == "comparison.rrd"
    out = app.recordings_dir / "comparison.rrd"
    wait_until(out.exists, what="the exported recording")
    from workbench.recordings import read_recording

    rec = read_recording(out)
    assert sorted(t.prefix for t in rec.traces) == ["default", "selector"]
    # replay it in the same view
    pick(page, "Recording", "comparison.rrd")
    page.get_by_role("button", name="Open recording").click()
    page.get_by_text("Replaying").first.wait_for(timeout=30_000)
    assert view.replay is not None
    page.get_by_role("button", name="Back to live scene").click()
    wait_until(lambda: view.replay is None, what="live mode")


def test_bad_recording_path_refused(app, models):
    from workbench.app.replay_panel import ReplayPanel
    from workbench.session import Session

    panel = ReplayPanel.__new__(ReplayPanel)  # only the path check: no client needed
    panel.v = SimpleNamespace(app=app)
    with pytest.raises(MapleInputError, match="outside"):
        panel._recording_path("../../etc/passwd.rrd")
    assert Session(models, app.first_scene).run()


@pytest.mark.slow
def test_redraws_reuse_handles_and_a_browser_click_picks(browser, app):
    """An edit and a step change update the same scene handles and plots (none removed or
    made again); the page still shows the scene (screenshots); a real click in Chromium on a
    box selects its agent, also after a deletion changed the boxes' instance count."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(lambda: view.idle(), what="the first redraws")
    d = view.drawer
    with view.lock:
        before = {id(h): h for h in d.handles()}
        made, labels = d.created, set(d.labels)
        plots = (view.compare.plots.ttc, view.compare.plots.reward, view.compare.plots.created)
    assert plots[0] is not None and plots[1] is not None
    trace = view.traces["default"]
    aid = trace.agent_ids[0][1]
    i = view.session.scene.agents.ids.index(aid)
    new_len = float(view.session.scene.agents.length[i]) + 2.5
    n = view.draws
    view.edit.apply_edit(SetSize(aid, new_len, 2.7))  # the path of "Apply edits"
    wait_until(lambda: view.draws > n and view.idle(), what="the edit's redraw")
    page.screenshot(path=str(ARTIFACTS / "after-edit.png"))
    view.scene_panel.step_slider.value = 3  # as the page's slider: its callback redraws the frame
    with view.lock:
        frame = view._frame(3)
        now = {id(h): h for h in d.handles()}
        assert set(before) <= set(now)  # every handle kept
        assert d.created - made == len(set(d.labels) - labels)  # only new labels are made
        pl = view.compare.plots
        assert (pl.ttc, pl.reward, pl.created) == plots
        for k, c in enumerate(frame):
            np.testing.assert_allclose(d.boxes[k].batched_positions, c.centers, atol=1e-5)
            assert d.boxes[k].visible
            j = c.ids.index(aid)
            assert d.boxes[k].batched_scales[j, 0] == pytest.approx(new_len, abs=1e-4)
        assert all(d.labels[(0, s)].visible for s in frame[0].labels)
        plans = frame[1].lines["plans"][0]
        np.testing.assert_allclose(d.lines[(1, "plans")].points, plans, atol=1e-5)
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "after-step.png"))

    # a deletion: one box fewer in the same batched mesh; then a click from the browser
    gone = next(a for a in trace.agent_ids[0][trace.num_controlled:] if a)
    n = view.draws
    view.edit.apply_edit(DeleteAgent(gone))
    wait_until(lambda: view.draws > n and view.idle(), what="the deletion's redraw")
    view.scene_panel.step_slider.value = 0
    with view.lock:
        ids, centers, _, _ = view.box_sets[0]
        assert gone not in ids and d.boxes[0].batched_positions.shape == (len(ids), 3)
        target = trace.agent_ids[0][2]
        x, y = (float(v) for v in centers[ids.index(target)])
    assert view.selected is None  # no gizmo over the boxes
    look_down(page, view, (x, y))  # straight down onto the agent, a click on it
    wait_until(lambda: view.selected == target, what="the clicked agent's selection")
    page.get_by_role("tab", name="Edit").click()
    page.get_by_text(f"{target}").first.wait_for(timeout=30_000)
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "after-click.png"))
    with view.lock:  # the selected agent's box turned yellow without a rerun
        k = view.box_sets[0][0].index(target)
        assert tuple(d.boxes[0].batched_colors[k]) == (255, 200, 0)


@pytest.mark.slow
def test_pipeline_computes_while_a_send_waits_and_draws_the_newest(browser, app):
    """With the send thread held (the test holds the view's lock), the worker still computes
    the next edits' rollouts; a computed redraw not sent yet is replaced by the newer one, so
    after the release only the first and the newest states are drawn."""
    page, view = open_page(browser, app, 1)
    wait_until(lambda: view.idle(), what="the first redraws")
    aid = view.traces["default"].agent_ids[0][1]
    i = view.session.scene.agents.ids.index(aid)
    base = float(view.session.scene.agents.length[i])
    draws, lat, comp = view.draws, len(view.latencies_ms), view.pipeline.computes
    with view.lock:
        view.edit.apply_edit(SetSize(aid, base + 1.0, 2.0))  # A
        wait_until(lambda: view.pipeline.computes == comp + 1 and view.pipeline.outbox is None,
                   what="A computed and taken by the send thread")
        t_b = time.perf_counter()
        view.edit.apply_edit(SetSize(aid, base + 2.0, 2.0))  # B: computed while A waits
        wait_until(lambda: view.pipeline.computes == comp + 2, what="B computed")
        t_c = time.perf_counter()
        view.edit.apply_edit(SetSize(aid, base + 3.0, 2.0))  # C replaces B
        wait_until(lambda: view.pipeline.computes == comp + 3 and view.pipeline.pending is None,
                   what="C computed")
        job = view.pipeline.outbox
        assert job is not None and view.draws == draws  # nothing sent meanwhile
        assert job.scene.agents.length[i] == pytest.approx(base + 3.0)
        assert t_b <= job.t_request <= t_c  # it serves B's request too
    wait_until(lambda: len(view.latencies_ms) == lat + 2 and view.idle(),
               what="A and C drawn")
    time.sleep(0.5)
    assert view.draws == draws + 2 and len(view.latencies_ms) == lat + 2
    assert {"rollout_ms", "arrays_ms", "wait_ms", "send_ms", "draw_ms"} <= set(view.timing)
    assert view.timing["wait_ms"] >= 0 and view.timing["send_ms"] > 0
    with view.lock:
        drawn = view.views["default"]
        a = drawn.agent_ids.index(aid)
        assert drawn.size[a, 0] == pytest.approx(base + 3.0, abs=1e-4)
        k = view.box_sets[0][0].index(aid)
        assert view.drawer.boxes[0].batched_scales[k, 0] == pytest.approx(base + 3.0, abs=1e-4)

    # a burst without holding anything: the newest state ends up drawn
    n0 = len(view.latencies_ms)
    for k in range(6):
        view.edit.apply_edit(SetSize(aid, base + 0.5 * k, 2.0))
    wait_until(lambda: view.idle() and view.views["default"].size[a, 0] == pytest.approx(
        base + 2.5, abs=1e-4), what="the burst's last state drawn")
    assert 1 <= len(view.latencies_ms) - n0 <= 6
    page.get_by_role("tab", name="Compare").click()
    page.get_by_text(f"edits: {len(view.session.history.edits)};").first.wait_for(
        timeout=30_000)


def test_a_huge_first_scene_file_is_not_loaded_at_start(models, tmp_path, wb_scenes,
                                                         monkeypatch):
    """The first file of --scenes was loaded at start whatever its size (a huge one blocked
    the server); now one over the bound is only offered in the picker."""
    import workbench.app.server as wapp

    scenes = tmp_path / "scenes"
    scenes.mkdir()
    huge = scenes / "a_huge.json"
    huge.write_bytes(b" " * (wapp.FIRST_SCENE_MAX_BYTES + 1))
    save_scene(wb_scenes[1], scenes / "b_small.json")
    loaded = []
    real = wapp.load_scene
    monkeypatch.setattr(wapp, "load_scene", lambda p: loaded.append(Path(p).name) or real(p))
    wb = WorkbenchApp(models, scenes_dir=scenes, recordings_dir=tmp_path / "r", port=0)
    try:
        assert loaded == ["b_small.json"]
        assert wb.first_scene.meta.scene_id == wb_scenes[1].meta.scene_id
        assert list_files(scenes, (".json",)) == ["a_huge.json", "b_small.json"]
    finally:
        wb.stop()


def test_an_address_of_another_machine_is_refused_before_viser(models, tmp_path, wb_scenes):
    with pytest.raises(MapleInputError, match="--host"):
        WorkbenchApp(models, scenes_dir=tmp_path / "s", recordings_dir=tmp_path / "r",
                     scene=wb_scenes[0], host="192.0.2.1", port=0)
