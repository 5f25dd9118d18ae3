"""The Closed loop tab in headless Chromium: the live scene driven in closed loop under the
session's setups plays on the step slider with the latest replan's imagination beside what
happened; an eval run's infraction plays from the Failures tab, the slider at it."""

from __future__ import annotations

import numpy as np
import pytest

from maple.eval.policies import MaplePolicy
from maple.eval.runner import PolicySpec, RouteOutcome, route_scores, to_record, write_report
from maple.eval.sim import run_route
from maple.eval.suites import get_suite
from tests.workbench.app.browser import (
    ARTIFACTS,
    dismiss_notices,
    open_first_infraction,
    open_page,
    pick,
    set_number,
    wait_until,
)
from tests.workbench.app.conftest import eval_app
from workbench.closed_loop_view import overlay, time_label

SECONDS = 3.0
STEP = 17


def _shot(page, name: str) -> None:
    dismiss_notices(page)
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / name))


def _playing(view):
    rep = view.replay
    return (rep is not None and rep.file == "closed loop" and view.views is rep.views
            and view.idle())


def _assert_drawn(view, step: int) -> None:
    """Each copy's boxes sit where its drive's agents were at ``step``; the overlay drawn is
    the latest replan's (its ego path starts where the ego was at that replan)."""
    drives = view.closed_loop.drives
    with view.lock:
        off = view.offsets.copy()
        frame = view._frame(step)
        d = view.drawer
        for k, dr in enumerate(drives.values()):
            ids, centers, _, _ = d.box_sets[k]
            assert dr.scene.agents.ids[dr.scene.ego_index] in ids
            r = dr.result
            at = min(step, dr.steps)
            for a, c in zip(ids, centers, strict=True):
                j = dr.scene.agents.ids.index(a)
                np.testing.assert_allclose(c - off[k], r.agent_states[j, at, :2], atol=1e-3)
            np.testing.assert_allclose(d.boxes[k].batched_positions, frame[k].centers,
                                       atol=1e-5)
            im = dr.latest(step)
            h = d.lines[(k, "imagined")]
            if im is None:
                assert not h.visible
                continue
            assert h.visible and d.lines[(k, "simulated")].visible
            np.testing.assert_allclose(h.points, frame[k].lines["imagined"][0], atol=1e-5)
            starts = h.points[:, 0, :2] - off[k]
            e = dr.scene.ego_index
            assert np.min(np.hypot(*(starts - r.agent_states[e, im.step, :2]).T)) < 1e-3
            raw, _ = overlay(dr, step)["imagined"]
            assert len(h.points) <= len(raw)
            assert d.lines[(k, "driven")].visible  # the closed-loop trace up to step


@pytest.mark.slow
def test_the_live_scene_plays_in_closed_loop_with_its_imagination(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(view.idle, what="the first redraws")
    page.get_by_role("tab", name="Closed loop").click()
    set_number(page, "Seconds", str(SECONDS))
    wait_until(lambda: view.closed_loop.seconds.value == SECONDS, what="the seconds")
    page.get_by_role("button", name="Run closed loop").click()
    wait_until(lambda: _playing(view), timeout=120, what="the closed loop")
    drives = view.closed_loop.drives
    names = [s.name for s in view.session.setups]
    assert list(drives) == names == list(view.replay.views)
    first = drives[names[0]]
    assert first.steps == round(SECONDS / 0.1) and first.imagined
    assert int(view.scene_panel.step_slider.max) == first.steps
    assert view.banner.visible and "Closed loop of" in view.banner.content
    assert view.scene_panel.window.disabled  # a replay: the live controls are off

    view.scene_panel.step_slider.value = STEP  # as the page's slider: redraws the frame
    want = time_label(first, STEP, first.steps)
    assert "latest replan 1.5 s" in want
    wait_until(lambda: view.idle() and view.scene_panel.time_md.content == want,
               what="the frame at the step")
    _assert_drawn(view, STEP)
    n = first.numbers(first.latest(STEP))
    table = view.closed_loop.table.content
    assert f"{first.driving_score:.1f}" in table and f"{n.ade_ego:.2f} m" in table
    assert "latest replan" in table and "1.5 s" in table
    page.get_by_text("ADE reactive").first.wait_for(timeout=30_000)
    page.get_by_role("tab", name="Scene").click()  # the time line under the sliders
    page.get_by_text(want).first.wait_for(timeout=30_000)
    page.get_by_role("tab", name="Closed loop").click()
    _shot(page, "closed-loop.png")

    page.get_by_role("button", name="Back to live scene").click()
    wait_until(lambda: view.replay is None and view.idle() and view.traces,
               what="the live scene")
    assert not view.scene_panel.window.disabled


@pytest.fixture()
def maple_eval_app(tmp_path, models, wb_scenes):
    """An eval folder of the MAPLE policy on the workbench's own model (two short smoke
    routes, scored as maple eval scores them), and the app reading it."""
    lm = models["tiny"]
    outs = []
    for route in get_suite("smoke"):
        if route.route_id.startswith("HighwayCutIn"):
            continue  # the long one: not needed here
        scene = route.load()
        progress: list[float] = []
        result = run_route(scene, MaplePolicy(lm.model, lm.sample),
                           on_step=lambda _k, st, p=progress: p.append(float(st["progress"])))
        record = to_record(route.route_id, result, np.asarray(progress))
        outs.append(RouteOutcome(record, route_scores(record), float("nan"), 1.0))
    out = tmp_path / "eval" / "smoke-maple"
    write_report(out, "maple", PolicySpec("maple", checkpoint="tiny"), "smoke", outs, 1.0)
    wb = eval_app(tmp_path, models, wb_scenes[0], out)
    yield wb
    wb.stop()


@pytest.mark.slow
def test_an_infraction_plays_its_closed_loop_up_to_it(browser, maple_eval_app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, maple_eval_app, 1)
    page.get_by_role("tab", name="Failures").click()
    page.get_by_role("button", name="Load eval").click()
    page.get_by_text("worst first").first.wait_for(timeout=60_000)
    folder = view.failures.folder
    assert folder.policy["kind"] == "maple"
    row, inf = open_first_infraction(page, view)
    page.get_by_role("button", name="Play closed loop").click()
    wait_until(lambda: _playing(view), timeout=120, what="the closed loop")
    page.get_by_role("tab", name="Closed loop").click()  # its table beside the player
    (dr,) = view.closed_loop.drives.values()
    assert int(view.scene_panel.step_slider.value) == inf.step  # the slider at it
    assert dr.steps >= inf.step
    assert any(e.kind == inf.kind and e.step == inf.step for e in dr.result.events)
    im = dr.latest(inf.step)
    assert im is not None and im.step <= inf.step < im.step + 5  # the replan before it
    wait_until(lambda: f"t = {inf.step * 0.1:.1f} s" in view.scene_panel.time_md.content,
               what="the time line")
    _assert_drawn(view, inf.step)
    assert inf.kind in view.closed_loop.table.content
    if inf.detail in dr.scene.agents.ids:
        assert view.selected == inf.detail  # the other party stays highlighted
    _shot(page, "closed-loop-failure.png")

    # any route of the run plays whole, as the run drove it, the slider at its first infraction
    page.get_by_role("button", name="Back to live scene").first.click()
    wait_until(lambda: view.replay is None, what="back to live")
    page.get_by_role("tab", name="Failures").click()
    other = next(r for r in folder.rows if r.route_id != row.route_id)
    label = next(o for o in view.failures.route.options if o.startswith(other.route_id))
    pick(page, "Route", label)
    wait_until(lambda: view.failures.route.value == label, what="the route picked")
    page.get_by_role("button", name="Play route in closed loop").click()
    wait_until(lambda: _playing(view) and other.route_id in view.replay.label, timeout=180,
               what="the route's closed loop")
    (dr,) = view.closed_loop.drives.values()
    assert dr.result.termination == other.termination  # driven to where the run ended
    assert dr.driving_score == pytest.approx(other.driving_score, abs=1e-6)
    first = other.infractions[0].step if other.infractions else 0
    assert int(view.scene_panel.step_slider.value) == min(first, dr.steps)
    _shot(page, "closed-loop-route.png")
