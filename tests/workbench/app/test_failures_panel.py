"""The Failures tab in headless Chromium: an eval folder's infractions, one opened as the
closed loop drove it (the window at the last replan before it), saved as a regression scene."""

from __future__ import annotations

import pytest

from maple.eval.runner import PolicySpec, evaluate, write_report
from maple.eval.suites import get_suite
from maple.scene.io import load_scene
from tests.workbench.app.browser import (
    ARTIFACTS,
    dismiss_notices,
    open_first_infraction,
    open_page,
    pick,
    wait_until,
)
from tests.workbench.app.conftest import eval_app


@pytest.fixture()
def failures_app(tmp_path, models, wb_scenes):
    out = tmp_path / "eval" / "smoke-cv"
    spec = PolicySpec("cv")
    write_report(out, "cv", spec, "smoke", evaluate(get_suite("smoke"), spec), 1.0)
    wb = eval_app(tmp_path, models, wb_scenes[0], out)
    yield wb
    wb.stop()


@pytest.mark.slow
def test_an_infraction_opens_where_it_happened_and_saves_as_a_regression(browser,
                                                                         failures_app):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    app = failures_app
    page, view = open_page(browser, app, 1)
    page.get_by_role("tab", name="Failures").click()
    run = str((app.eval_dir).resolve())
    assert run in view.failures.runs.options  # found beside --eval
    pick(page, "Eval run", run)  # picking a run loads it
    page.get_by_text("worst first").first.wait_for(timeout=60_000)
    assert str(view.failures.path.value) == run
    folder = view.failures.folder
    row, inf = open_first_infraction(page, view)
    ses = view.session
    want = folder.scene(row.route_id)
    assert ses.scene.meta.scene_id == want.meta.scene_id
    assert ses.t <= inf.step - 10 and ses.t in ses.windows()
    assert any("closed loop" in n for n in ses.scene.meta.notes)
    if inf.detail in ses.scene.agents.ids:
        assert view.selected == inf.detail  # the other party is selected
    dismiss_notices(page)
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / "failures-opened.png"))
    page.get_by_role("button", name="Save as regression scene").click()
    path = app.scenes_dir / "regression.json"
    wait_until(path.exists, what="the regression scene")
    back = load_scene(path)
    assert row.route_id in back.meta.notes[-1] and inf.kind in back.meta.notes[-1]
    page.screenshot(path=str(ARTIFACTS / "failures-saved.png"))
    # loaded from the folder field, the picker names the run loaded (not "pick an eval run")
    pick(page, "Eval run", "(pick an eval run)")
    wait_until(lambda: view.failures.runs.value == "(pick an eval run)", what="the picker")
    page.get_by_role("button", name="Load eval").click()
    wait_until(lambda: view.failures.runs.value == run, what="the picker naming the run")
    assert str(view.failures.folder.path.parent) == run
