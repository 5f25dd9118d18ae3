"""The Edit tab in headless Chromium: the highlight follows the selection, the fields refill
after every edit / gizmo move / undo / refusal, number fields refuse NaN and keep their last
valid value, Ctrl+Z undoes, a map click picks a lane for "Add an agent", the gizmo hides away
from rollout step 0. Screenshots: ``test-artifacts/workbench/edit-*.png``."""

from __future__ import annotations

import math
import re
import time
from types import SimpleNamespace

import numpy as np
import pytest

from tests.workbench.app.browser import (
    ARTIFACTS,
    look_down,
    open_page,
    pick,
    set_number,
    wait_until,
)
from workbench import views
from workbench.edits import SetSize, nearest_lane


def colour(view, aid: str) -> tuple[int, ...]:
    """The drawn colour of ``aid``'s box in the first copy."""
    with view.lock:
        k = view.box_sets[0][0].index(aid)
        return tuple(int(c) for c in view.drawer.boxes[0].batched_colors[k])


def shown(page, label: str) -> str:
    """What the page's number field ``label`` shows."""
    return page.get_by_label(label, exact=True).first.input_value()


def shows(page, label: str, value: float, tol: float = 0.051) -> bool:
    text = shown(page, label)
    try:
        return abs(float(text) - value) <= tol
    except ValueError:
        return False


def snap(page, name: str) -> None:
    page.mouse.move(5, 890)  # no tooltip over the fields
    time.sleep(0.8)  # the page's last batch rendered
    page.screenshot(path=str(ARTIFACTS / f"edit-{name}.png"))


def start_pose(view, aid: str) -> np.ndarray:
    sc = view.session.scene
    return sc.agents.states[sc.agents.ids.index(aid), view.session.t]


def settled(view, edits: int):
    try:
        return wait_until(lambda: len(view.session.history.edits) == edits and view.idle(),
                          what=f"{edits} edit(s) applied and drawn")
    except AssertionError as err:
        raise AssertionError(f"{err}; the status line: {view.status.content}") from None


@pytest.mark.slow
def test_edit_tab_stays_current(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(view.idle, what="the first redraws")
    panel = view.edit
    assert all(h.hint for h in panel.live_controls[:-1])  # every control has a tooltip
    assert all(hasattr(h, "disabled") for h in panel.live_controls)
    trace = view.traces["default"]
    a, b = trace.agent_ids[0][1], trace.agent_ids[0][2]
    plain = colour(view, a)
    yellow = tuple(int(c) for c in views.SELECTED_RGB)
    assert plain != yellow

    # the highlight: the dropdown selects a, a box click selects b; the yellow box moves
    page.get_by_role("tab", name="Edit").click()
    pick(page, "Agent", a)
    wait_until(lambda: view.selected == a and colour(view, a) == yellow, what="a highlighted")
    page.get_by_text(f"{a}").first.wait_for()
    snap(page, "highlight-first")
    x, y = view.box_sets[0][1][view.box_sets[0][0].index(b)]
    view._clicked(0, SimpleNamespace(ray_origin=(x + 0.2, y, 80.0), ray_direction=(0, 0, -1)))
    assert view.selected == b and colour(view, b) == yellow and colour(view, a) != yellow
    st = start_pose(view, b)
    wait_until(lambda: shows(page, "x (m)", st[0]) and shows(page, "y (m)", st[1]),
               what="b's pose in the fields")
    snap(page, "highlight-moved")

    # a speed edit re-times the path: the pose fields refill, the note says how far it moved
    assert "keeps the logged path and re-times it" in page.content()
    set_number(page, "speed (m/s)", "1")
    wait_until(lambda: panel.f_speed.value == 1.0, what="the speed field")
    page.get_by_role("button", name="Apply edits").click()
    settled(view, 1)
    st = start_pose(view, b)
    assert st[3] == pytest.approx(1.0)
    wait_until(lambda: shows(page, "x (m)", st[0]) and shows(page, "speed (m/s)", 1.0),
               what="the fields after the speed edit")
    assert panel.f_x.value == pytest.approx(st[0], abs=1e-3)
    page.get_by_text("Last speed edit").first.wait_for()
    assert re.search(r"at the window start \(t = \d+\), `[^`]+` moved \d+\.\d\d m",
                     panel.speed_md.content), panel.speed_md.content
    snap(page, "speed")

    # a gizmo drag (released): the fields follow; undo: they go back
    x0, y0 = float(st[0]), float(st[1])
    panel.gizmo.position = (x0 + 1.0, y0, 0.8)
    panel.gizmo_moved()
    settled(view, 2)
    wait_until(lambda: shows(page, "x (m)", x0 + 1.0), what="x after the gizmo move")
    assert panel.f_x.value == pytest.approx(x0 + 1.0, abs=1e-3)
    page.get_by_role("button", name="Undo").click()
    settled(view, 1)
    wait_until(lambda: shows(page, "x (m)", x0), what="x after the undo")
    snap(page, "undo")

    # a refused edit puts the fields back to the scene's values
    width = float(view.session.scene.agents.width[view.session.scene.agents.ids.index(b)])
    set_number(page, "width (m)", "-1")
    wait_until(lambda: panel.f_width.value == -1.0, what="the width field")
    page.get_by_role("button", name="Apply edits").click()
    page.get_by_text("Not applied").first.wait_for()
    wait_until(lambda: shows(page, "width (m)", width), what="the width back")
    assert panel.f_width.value == pytest.approx(width, abs=1e-3)
    assert len(view.session.history.edits) == 1
    snap(page, "refused")

    # NaN reaching the server (the page never sends one; a client could): refused, the field
    # named as shown, its last valid value back
    last = panel.f_x.value
    panel.f_x.value = float("nan")  # viser calls the field's on_update as for a client's value
    assert panel.f_x.value == last
    page.get_by_text("x (m) must be a number, got nan").first.wait_for()
    wait_until(lambda: shows(page, "x (m)", last), what="x back after NaN")
    snap(page, "nan")
    # "abc" typed in the page: the page sends nothing and shows the field empty; the server
    # keeps the last valid value, which the field shows again at the next Apply
    box = page.get_by_label("x (m)", exact=True)
    box.click()
    page.keyboard.press("Control+A")
    page.keyboard.type("abc")
    page.keyboard.press("Tab")
    time.sleep(0.5)
    assert shown(page, "x (m)") == "" and panel.f_x.value == last
    page.get_by_role("button", name="Apply edits").click()
    wait_until(lambda: shows(page, "x (m)", last), what="x shown again after 'abc'")
    assert len(view.session.history.edits) == 1
    snap(page, "abc")

    # Ctrl+Z undoes (the page's hotkey, focus outside the fields)
    page.get_by_text(f"{b}").first.click()
    page.keyboard.press("Control+z")
    settled(view, 0)
    st = start_pose(view, b)
    wait_until(lambda: shows(page, "speed (m/s)", st[3]), what="the speed after Ctrl+Z")

    # the gizmo edits the window start: hidden away from rollout step 0, the tab says why
    assert panel.gizmo.visible
    view.scene_panel.step_slider.value = 3
    wait_until(lambda: not panel.gizmo.visible and "rollout step 0" in panel.gizmo_md.content,
               what="the gizmo hidden at step 3")
    page.get_by_text("set Rollout step to 0").first.wait_for()
    snap(page, "gizmo-step")
    view.scene_panel.step_slider.value = 0
    wait_until(lambda: panel.gizmo.visible and not panel.gizmo_md.content, what="gizmo back")


@pytest.mark.slow
def test_a_map_click_picks_a_lane_and_ctrl_z(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(view.idle, what="the first redraws")
    panel = view.edit
    sc = view.session.scene
    page.get_by_role("tab", name="Edit").click()
    page.get_by_text("Add an agent").first.click()  # the folder opens
    # a point 0.5 m beside a lane's centerline, in the drawn part of the map, 8 m from every
    # agent at step 0 (where an added agent is checked) and at the window start
    ids, centers, yaws, sizes = view.box_sets[0]
    x0, y0, x1, y1 = view.focus()
    others = np.concatenate([sc.agents.states[:, 0, :2], sc.agents.states[:, view.session.t, :2]])
    p = next(q for lane in sc.map.lanes for q in np.asarray(lane.centerline)[1:-1] + [0.0, 0.5]
             if x0 < q[0] < x1 and y0 < q[1] < y1
             and np.linalg.norm(others - q, axis=1).min() > 8.0)
    lane_id, arc, dist = nearest_lane(sc, p)
    assert dist <= 0.5 + 1e-6
    panel.map_clicked(SimpleNamespace(ray_origin=(p[0], p[1], 80.0), ray_direction=(0, 0, -1)))
    assert panel.add_lane.value == pytest.approx(lane_id, abs=1e-3)
    assert panel.add_arc.value == pytest.approx(round(arc, 1), abs=1e-3)
    assert f"Picked lane {lane_id}" in panel.lane_md.content
    page.get_by_text(f"Picked lane {lane_id}").first.wait_for()
    wait_until(lambda: shows(page, "lane id", lane_id, 0.5), what="the lane id in the page")
    snap(page, "lane-pick")
    # a click on a box leaves the lane fields alone (the box's own click selects)
    k = ids.index(view.traces["default"].agent_ids[0][1])
    bx, by = centers[k]
    panel.map_clicked(SimpleNamespace(ray_origin=(bx, by, 80.0), ray_direction=(0, 0, -1)))
    assert panel.add_lane.value == pytest.approx(lane_id, abs=1e-3)
    # far from every lane: no lane
    panel.map_clicked(SimpleNamespace(ray_origin=(p[0], p[1] + 500.0, 80.0),
                                      ray_direction=(0, 0, -1)))
    assert "No lane within" in panel.lane_md.content
    # real clicks in Chromium, the camera straight down: on the map a lane is picked, on a box
    # its agent is selected (and the lane fields stay)
    look_down(page, view, p)
    wait_until(lambda: f"Picked lane {lane_id}" in panel.lane_md.content, what="a map click")
    snap(page, "map-click")
    target = view.traces["default"].agent_ids[0][2]
    look_down(page, view, view.box_sets[0][1][view.box_sets[0][0].index(target)])
    wait_until(lambda: view.selected == target, what="a box click's selection")
    assert f"Picked lane {lane_id}" in panel.lane_md.content
    page.get_by_role("button", name="Add on lane").click()
    settled(view, 1)
    new = view.session.scene.agents.ids[-1]
    assert view.selected == new and colour(view, new) == tuple(views.SELECTED_RGB)
    snap(page, "added")
    # Ctrl+Z undoes the add (hotkey from the page)
    aid = view.traces["default"].agent_ids[0][1]
    i = view.session.scene.agents.ids.index(aid)
    panel.apply_edit(SetSize(aid, float(view.session.scene.agents.length[i]) + 1.0, 2.2))
    settled(view, 2)
    page.get_by_text("Add an agent").first.click()
    page.keyboard.press("Control+z")
    settled(view, 1)
    page.keyboard.press("Control+z")
    settled(view, 0)
    assert new not in view.session.scene.agents.ids
    assert not math.isnan(panel.add_arc.value)
