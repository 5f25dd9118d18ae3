"""The 3D view in a real page (headless Chromium): the camera frames the ego in every copy
beside the docked panel at start, after Generate, after applying 3 setups and after "Fit
view" (and its hotkey); labels for the ego and the selected agent only unless "All labels";
the legend is in the page. Screenshots: test-artifacts/workbench/view-*.png."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.workbench.app.browser import (
    ARTIFACTS,
    CONTEXTS,
    dismiss_notices,
    pick,
    set_number,
    wait_until,
)
from workbench import layout

MIN_EGO_PX = 8.0
"""The ego's box must be at least this long on the screen in every copy."""


def _open(browser, app, width: int, height: int):
    ctx = browser.new_context(viewport={"width": width, "height": height})
    ctx.set_default_timeout(90_000)
    CONTEXTS.append(ctx)
    page = ctx.new_page()
    page.goto(app.url)
    view = app.wait_for_clients(1, timeout=90)[0]
    page.get_by_text("Ready:").wait_for(timeout=60_000)
    return page, view


def _settled(view, timeout: float = 60.0) -> None:
    """Idle, the browser's camera reported, and no camera report for a second."""
    wait_until(lambda: view.idle() and view._camera_known and view.views, timeout,
               what="the redraws and the camera")
    cam = view.client.camera
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        before = cam.update_timestamp
        time.sleep(1.0)
        if cam.update_timestamp == before and view.idle():
            return
    raise AssertionError("the camera kept moving")


def _ego_pixels(view, width: float, height: float) -> list[np.ndarray]:
    """Each copy's ego box corners (4, 2) in pixels of a ``width`` x ``height`` canvas, from
    the browser's camera (its pose and fov)."""
    cam = view.client.camera
    out = []
    with view.lock:
        for k, name in enumerate(view.views):
            ego = view.views[name].agent_ids[0]
            ids, centers, yaws, sizes = view.box_sets[k]
            j = ids.index(ego)
            c, s = np.cos(yaws[j]), np.sin(yaws[j])
            half = sizes[j] / 2
            loc = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
            xy = centers[j] + loc @ np.array([[c, s], [-s, c]])
            out.append(layout.project(np.c_[xy, np.full(4, 0.75)], cam.position, cam.look_at,
                                      cam.fov, width, height))
    return out


def _check_fit(page, view, n: int, shot: str) -> None:
    """The ego of each of the n copies lies inside the canvas, which lies beside (not
    under) the docked panel, and is at least MIN_EGO_PX long; a screenshot is kept."""
    _settled(view)
    assert len(view.views) == n
    cam = view.client.camera
    canvas = page.evaluate("""() => { let best = null;
        for (const c of document.querySelectorAll('canvas')) {
            const r = c.getBoundingClientRect();
            if (!best || r.width * r.height > best.width * best.height) best = r; }
        return {x: best.x, y: best.y, width: best.width, height: best.height}; }""")
    w, h = canvas["width"], canvas["height"]  # CSS px (the camera reports device pixels,
    # fewer under viser's adaptive resolution in software WebGL): the same aspect
    assert cam.aspect == pytest.approx(w / h, rel=0.01), (canvas, cam.aspect)
    panel_x = page.get_by_role("tab", name="Scene").bounding_box()["x"]
    assert canvas["x"] + canvas["width"] <= panel_x + 1, "the canvas runs under the panel"
    for k, px in enumerate(_ego_pixels(view, w, h)):
        assert (px[:, 0] >= 0).all() and (px[:, 0] <= w).all(), (k, px)
        assert (px[:, 1] >= 0).all() and (px[:, 1] <= h).all(), (k, px)
        long = max(np.linalg.norm(px[1] - px[2]), np.linalg.norm(px[0] - px[1]))
        assert long >= MIN_EGO_PX, (k, long)
    dismiss_notices(page)  # the software-WebGL notice covers copy 1's title
    time.sleep(1.0)  # new meshes can take a moment in software WebGL
    page.screenshot(path=str(ARTIFACTS / shot))


def _visible_labels(view) -> set[tuple[int, int]]:
    with view.lock:
        return {key for key, st in view.drawer.label_state.items() if st is not None}


@pytest.mark.slow
def test_the_view_fits_and_labels_stay_readable(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = _open(browser, app, 1600, 1000)
    _check_fit(page, view, 2, "view-load-1600.png")
    # the legend is in the page, built for the loaded model's planners
    page.get_by_text("Legend").first.wait_for()
    html = page.content()
    for text in ("Agents (boxes)", "planner_1", "lane centre", "background motion",
                 "Setup copies"):
        assert text in html, text
    # labels: the ego only; then the ego and the selected agent; all with "All labels"
    assert {s for _k, s in _visible_labels(view)} == {0}
    aid = view.traces["default"].agent_ids[0][2]
    view.select(aid)
    wait_until(lambda: {s for _k, s in _visible_labels(view)} == {0, 2}, what="2 labels")
    page.get_by_text("All labels").first.click()
    wait_until(lambda: view.scene_panel.all_labels.value, what="the checkbox")
    wait_until(lambda: len({s for _k, s in _visible_labels(view)}) > 2, what="every label")
    _settled(view)
    dismiss_notices(page)
    page.screenshot(path=str(ARTIFACTS / "view-all-labels.png"))
    page.get_by_text("All labels").first.click()
    wait_until(lambda: {s for _k, s in _visible_labels(view)} == {0, 2}, what="2 labels")

    # Generate: another scene, the camera follows it
    scene_id = view.session.scene.meta.scene_id
    pick(page, "Scenario type", "SignalizedJunctionLeftTurn")
    set_number(page, "Seed", "2")
    wait_until(lambda: view.scene_panel.gen_seed.value == 2, what="the seed")
    page.get_by_role("button", name="Generate").click()
    wait_until(lambda: view.session.scene.meta.scene_id != scene_id, what="the new scene")
    _check_fit(page, view, 2, "view-generate.png")

    # three setups: a layout for three copies, all of them framed
    page.get_by_role("tab", name="Compare").click()
    view.compare.n_setups.value = 3
    wait_until(lambda: view.compare.setup_fields[2]["folder"].visible, what="setup 3")
    page.get_by_role("button", name="Apply setups").click()
    wait_until(lambda: len(view.session.setups) == 3 and len(view.views) == 3,
               what="three setups drawn")
    _check_fit(page, view, 3, "view-3-setups.png")

    # the camera moved away; "Fit view" and its hotkey bring the copies back
    page.get_by_role("tab", name="Scene").click()
    for how in ("button", "hotkey"):
        cam = view.client.camera
        cam.position = (5000.0, 5000.0, 30.0)
        cam.look_at = (5000.0, 5001.0, 0.0)
        _settled(view)
        assert not any((px >= 0).all() and (px[:, 0] <= 1000).all()
                       for px in _ego_pixels(view, 1000, 1000 / cam.aspect))
        if how == "button":
            page.get_by_role("button", name="Fit view").click()
        else:
            page.mouse.click(200, 500)  # the canvas has the focus, not a text field
            page.keyboard.press("f")
        wait_until(lambda: np.linalg.norm(view.client.camera.look_at[:2] - 5000) > 100,
                   what=f"the fit ({how})")
        _check_fit(page, view, 3, f"view-fit-{how}.png")


@pytest.mark.slow
def test_the_view_fits_a_smaller_window(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = _open(browser, app, 1400, 900)
    _check_fit(page, view, 2, "view-load-1400.png")
    view.compare.n_setups.value = 4
    page.get_by_role("tab", name="Compare").click()
    page.get_by_role("button", name="Apply setups").click()
    wait_until(lambda: len(view.views) == 4, what="four setups drawn")
    _check_fit(page, view, 4, "view-4-setups-1400.png")
