"""The Edit tab's Sweep folder in headless Chromium: a reactive agent's speed swept over 8
variants equals :func:`workbench.sweep.run_sweep` on the same scene and window (the summary,
the charts, the critical value), the Variant slider draws its variant in the view, the CSV and
the recording exports land in the recordings folder, a bad range is refused and changes
nothing, Back to live scene returns. Screenshots: ``test-artifacts/workbench/sweep-*.png``."""

from __future__ import annotations

import csv
import time

import numpy as np
import pytest

from tests.workbench.app.browser import (
    ARTIFACTS,
    dismiss_notices,
    open_page,
    pick,
    set_number,
    wait_until,
)
from workbench.app.sweep_panel import CHARTS, critical_text, sweep_charts
from workbench.sample_view import sample_view
from workbench.session import MODEL_COMPUTE
from workbench.sweep import SweepSpec, run_sweep

AGENT = "veh7"  # a reactive agent of HighwayCutIn@3 (the app's first scene), near the ego
STEP = 4  # the last rollout step (the tiny model's horizon): the speed variants apart


def snap(page, name: str) -> None:
    dismiss_notices(page)
    page.mouse.move(700, 890)  # no tooltip over the panel
    time.sleep(1.0)  # the page's last batch rendered
    page.screenshot(path=str(ARTIFACTS / f"sweep-{name}.png"))


def agent_box(view, aid: str) -> np.ndarray:
    with view.lock:
        ids, centers = view.box_sets[0][0], view.box_sets[0][1]
        return np.array(centers[ids.index(aid)])


@pytest.mark.slow
def test_a_speed_sweep_plots_draws_and_exports(browser, app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page, view = open_page(browser, app, 1)
    wait_until(view.idle, what="the first redraws")
    live = next(iter(view.views.values()))
    assert live.roles[live.agent_ids.index(AGENT)] == 1  # reactive
    panel = view.sweep
    page.get_by_role("tab", name="Edit").click()
    pick(page, "Agent", AGENT)
    wait_until(lambda: view.selected == AGENT, what="the agent picked")
    page.get_by_text("Sweep", exact=True).click()  # open the folder
    page.get_by_text(f"Sweeps the agent picked in Agent above: {AGENT}").wait_for()
    pick(page, "Parameter", "speed (m/s)")
    set_number(page, "From", "0")
    set_number(page, "To", "21")
    panel.n.value = 8  # as the page's slider
    wait_until(lambda: panel.lo.value == 0.0 and panel.hi.value == 21.0, what="the range")
    page.get_by_role("button", name="Run sweep").click()
    page.get_by_text("8 variants").first.wait_for(timeout=120_000)
    wait_until(view.idle, what="the sweep")
    r = panel.result

    # the same numbers as the engine on the same scene and window
    ses = view.session
    with MODEL_COMPUTE:
        want = run_sweep(app.models["tiny"].model, app.models["tiny"].sample, ses.scene,
                         SweepSpec.make(AGENT, "speed", 0, 21, 8), ses.t,
                         reward_config=ses.reward_config, threshold=1.0, ego_mode="command")
    assert r.t == want.t == ses.t
    for a in ("values", "ego_collision", "min_ttc", "progress", "total_reward"):
        np.testing.assert_allclose(getattr(r, a), getattr(want, a), atol=1e-4)
    assert r.critical == want.critical
    k0 = int(panel.variant.value)
    assert k0 == (want.critical or 0)  # the slider starts at the critical variant
    for name, (title, data, y) in sweep_charts(want, k0).items():
        h = panel.charts[name]
        assert h.visible and h.title == title and tuple(h.scales["y"]["range"]) == y
        for got, exp in zip(h.data, data, strict=True):
            np.testing.assert_allclose(got, exp, atol=1e-4)
    assert tuple(panel.charts) == CHARTS
    crit = critical_text(want)
    assert crit in panel.summary.content
    page.get_by_text(crit.split(" (")[0]).first.wait_for()

    # the Variant slider draws its variant (the swept agent's box, its rollout's)
    boxes = {}
    for k in (1, 6):
        panel.variant.value = k  # as the page's slider: its callback draws the variant
        wait_until(lambda k=k: view.replay is not None and view.replay.label == f"variant {k}"
                   and view.idle(), what=f"variant {k} drawn")
        view.scene_panel.step_slider.value = STEP
        wait_until(lambda k=k: view.idle() and f"rollout step {STEP} " in
                   view.scene_panel.time_md.content, what="the step")
        (sv,) = view.views.values()
        exp = sample_view(want.trace, k)
        np.testing.assert_allclose(sv.positions, exp.positions, atol=1e-4)
        j = exp.agent_ids.index(AGENT)
        boxes[k] = agent_box(view, AGENT)
        np.testing.assert_allclose(boxes[k][:2], exp.positions[0, STEP, j] + view.offsets[0],
                                   atol=1e-3)
        assert f"Variant {k} / 7" in panel.variant_md.content
    assert np.hypot(*(boxes[1][:2] - boxes[6][:2])) > 1.0
    assert view.banner.visible and "Sweep variant 6" in view.banner.content
    assert view.edit.agent.disabled  # the live controls are off meanwhile
    page.get_by_text("Sweep variant 6").first.wait_for()
    page.get_by_text("Variant 6 / 7: speed").scroll_into_view_if_needed()
    snap(page, "variant")

    # the exports land in the recordings folder
    page.get_by_role("button", name="Export CSV").click()
    path = app.recordings_dir / "sweep.csv"
    wait_until(path.exists, what="the CSV")
    rows = list(csv.DictReader(path.read_text().splitlines()))
    assert len(rows) == 8 and [float(x["speed"]) for x in rows] == pytest.approx(want.values)
    assert [x["critical"] == "True" for x in rows] == [k == want.critical for k in range(8)]
    page.get_by_role("button", name="Export recording (.rrd)").click()
    rrd = app.recordings_dir / "sweep.rrd"
    wait_until(lambda: rrd.exists() and view.idle(), timeout=120, what="the recording")
    from workbench.recordings import read_recording

    rec = read_recording(rrd)
    assert len(rec.traces) == 8 and ses.scene.meta.scene_id in rec.maps
    assert "sweep.rrd" in view.replay_panel.rec_file.options

    # a lon sweep from ahead to behind: the critical value (the first bad variant in sweep
    # order, the ego's TTC under 1 s) is marked; the variant shown follows the new sweep
    pick(page, "Parameter", "lon (m)")
    set_number(page, "From", "30")
    set_number(page, "To", "-30")
    wait_until(lambda: panel.lo.value == 30.0 and panel.hi.value == -30.0, what="the range")
    page.get_by_role("button", name="Run sweep").click()
    page.get_by_text("lon (m), 30 to -30").first.wait_for(timeout=120_000)
    wait_until(lambda: view.idle() and view.replay.label == f"variant {panel.variant.value}",
               what="the lon sweep")
    with MODEL_COMPUTE:
        lon = run_sweep(app.models["tiny"].model, app.models["tiny"].sample, ses.scene,
                        SweepSpec.make(AGENT, "lon", 30, -30, 8), ses.t,
                        reward_config=ses.reward_config)
    r = panel.result
    np.testing.assert_allclose(r.min_ttc, lon.min_ttc, atol=1e-4)
    assert r.critical == lon.critical and int(panel.variant.value) == (lon.critical or 0)
    assert critical_text(lon) in panel.summary.content
    for name, (_, data, _) in sweep_charts(lon, int(panel.variant.value)).items():
        np.testing.assert_allclose(panel.charts[name].data[-2], data[-2])  # the critical line
    page.get_by_text("ego min TTC").first.scroll_into_view_if_needed()
    snap(page, "result")

    # a bad range is refused in the page and changes nothing
    set_number(page, "To", "30")
    wait_until(lambda: panel.hi.value == 30.0, what="To = From")
    page.get_by_role("button", name="Run sweep").click()
    page.get_by_text("is empty").first.wait_for()
    wait_until(view.idle, what="the refusal")
    assert panel.result is r and "8 variants" in panel.summary.content

    # back to the live scene
    page.get_by_role("button", name="Back to live scene").click()
    wait_until(lambda: view.replay is None and view.idle() and view.views
               and "variant" not in next(iter(view.views)), what="the live scene")
    assert not view.banner.visible and not view.edit.agent.disabled
    assert list(view.views) == [s.name for s in ses.setups]
