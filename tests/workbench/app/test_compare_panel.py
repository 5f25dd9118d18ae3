"""The Compare tab's diagnostics in the served app, driven by headless Chromium: the agent
table at the shown rollout step, the deltas against setup 1, the plots (updated in place) with
their step cursor and reward term choice, the tooltips; screenshots in
test-artifacts/workbench/compare-*.png."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from tests.workbench.app.browser import ARTIFACTS, open_page, pick, wait_until
from workbench.app.compare_panel import CHARTS


def _cursor_x(h) -> float | None:
    """The x of a chart's step cursor: where its marker series (the last) peaks."""
    x, marker = h.data[0], h.data[-1]
    ok = np.flatnonzero(marker > 1.0)
    return float(x[ok[0]]) if len(ok) else None


def _charts(page) -> list:
    """Every uPlot chart of the page: [y scale min, y scale max, times made in the page]
    (viser's test points)."""
    return page.evaluate("() => Object.values(window.__viserTestpoints?.uplots || {}).map("
                         "t => [t.chart.scales.y.min, t.chart.scales.y.max, t.createCount])")


def _drawn(page, n: int) -> list:
    """Wait until the page has ``n`` charts, each with a y range (a NaN would leave it
    null: nothing drawn); their :func:`_charts`."""
    return wait_until(lambda: (c := _charts(page)) and len(c) == n
                      and all(lo is not None and hi is not None and lo < hi for lo, hi, _ in c)
                      and c, what=f"{n} charts with a y range")


def _collapse_setups(page) -> None:
    """Fold the setup folders so that the tables and the plots fit the 900 px page."""
    for name in ("Setup 1", "Setup 2", "Setup 3"):
        title = page.get_by_text(name, exact=True)
        if title.count() and title.first.is_visible():
            title.first.click()
    time.sleep(0.5)


@pytest.mark.slow
def test_compare_tab_agents_deltas_and_plots(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(lambda: view.idle(), what="the first redraws")
    cp = view.compare
    page.get_by_role("tab", name="Compare").click()
    table = page.locator("table").first
    table.wait_for(timeout=30_000)
    # the delta column: setup 2's values carry their difference to setup 1's
    text = table.inner_text()
    assert "difference to setup 1" in page.content()
    assert re.search(r"\((?:[+-]\d|±0)", text), text

    # the agent table at the shown step (0: the window start), one block per controlled agent
    page.get_by_text("Agents at rollout step 0").first.wait_for(timeout=30_000)
    agents = page.locator("table").nth(1)
    at0 = agents.inner_text()
    ids = [a for a in view.views["default"].agent_ids[:view.views["default"].num_controlled]
           if a]
    assert all(a in at0 for a in ids) and "planner" in at0 and "veh" in at0
    with view.lock:
        before = {k: id(h) for k, h in cp.plots.handles().items()}
        made = cp.plots.created
        assert set(before) == set(CHARTS)
        assert _cursor_x(cp.plots.ttc) == 0.0 and _cursor_x(cp.plots.reward) is None
    _drawn(page, len(CHARTS))
    _collapse_setups(page)
    agents.scroll_into_view_if_needed()
    page.screenshot(path=str(ARTIFACTS / "compare-table.png"))

    # the step slider (as the page's: its callback) moves the agent table and the cursors
    n = view.draws
    view.scene_panel.step_slider.value = 2
    page.get_by_text("Agents at rollout step 2").first.wait_for(timeout=30_000)
    at2 = agents.inner_text()
    assert at2 != at0 and "reward terms of step 2" in page.content()
    with view.lock:
        assert view.draws == n  # no rerun
        pl = cp.plots
        assert {k: id(h) for k, h in pl.handles().items()} == before and pl.created == made
        assert all(_cursor_x(h) == 2.0 for h in pl.handles().values())
    rows_html = cp.agents_html.content
    v = view.views["default"]
    r = v.step_rewards["vehicle_step"][0, 0, 1]  # the ego's reward of step 2
    assert f">{r:.2f}<" in rows_html
    # the charts got new data, not made again in the page either
    assert all(made_ == 1 for *_, made_ in _drawn(page, len(CHARTS)))
    page.locator(".uplot").first.scroll_into_view_if_needed()
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "compare-plots.png"))
    page.locator(".uplot").nth(3).scroll_into_view_if_needed()
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "compare-ego.png"))

    # another reward term: the same chart, its data and title follow (no rerun)
    pick(page, "Step reward", "rc")
    wait_until(lambda: cp.plots.reward.title.startswith("rc ("), what="the rc term")
    with view.lock:
        assert id(cp.plots.reward) == before["reward"] and cp.plots.created == made
        y = cp.plots.reward.data[1]
        rc = v.step_rewards["rc"][0]
        want = np.nansum(np.where(v.step_valid[0], rc, 0.0), 0)
        np.testing.assert_allclose(np.delete(y, [1, 2]), want, rtol=1e-6)  # x = 2 tripled
    pick(page, "summed over", "ego")
    wait_until(lambda: cp.plots.reward.title == "rc (the ego's)", what="the ego's rc")

    # a rerun (Apply setups, same names): the same plots, new data
    page.get_by_role("button", name="Apply setups").click()
    wait_until(lambda: view.draws > n and view.idle(), what="the rerun")
    with view.lock:
        assert {k: id(h) for k, h in cp.plots.handles().items()} == before
        assert cp.plots.created == made
        assert _cursor_x(cp.plots.speed) == 2.0  # the slider's step is kept
    page.get_by_text("Agents at rollout step 2").first.wait_for(timeout=30_000)

    # tooltips on every control; the live controls (disabled while a recording is replayed)
    assert all(h.hint for h in [*cp.live_controls, cp.term, cp.over])
    assert cp.apply in cp.live_controls and cp.n_setups in cp.live_controls
    assert cp.term not in cp.live_controls
    for flag in (True, False):
        for h in cp.live_controls:
            h.disabled = flag
    # the side panel with three setups: still readable (a screenshot), the plots made again
    cp.n_setups.value = 3
    n = view.draws
    page.get_by_role("button", name="Apply setups").click()
    wait_until(lambda: view.draws > n and view.idle() and len(view.views) == 3,
               what="three setups")
    with view.lock:
        assert cp.plots.created == made + len(CHARTS)  # new names: new series
    _drawn(page, len(CHARTS))
    page.get_by_text("Agents at rollout step 2").first.wait_for(timeout=30_000)
    _collapse_setups(page)
    page.locator("table").first.scroll_into_view_if_needed()
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "compare-3-setups.png"))
    page.locator("table").nth(1).scroll_into_view_if_needed()
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "compare-3-setups-agents.png"))
