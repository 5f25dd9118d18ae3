"""Helpers that drive the served app from headless Chromium (Playwright) and wait for the
server's state; the fixtures are in this folder's ``conftest.py``."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

ARTIFACTS = Path(__file__).resolve().parents[3] / "test-artifacts" / "workbench"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-quic"]


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def wait_until(cond, timeout: float = 30.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


CONTEXTS: list = []


def open_page(browser, app, n: int):
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    ctx.set_default_timeout(90_000)  # a page rendering WebGL in software on a loaded machine
    CONTEXTS.append(ctx)
    page = ctx.new_page()
    page.goto(app.url)
    views = app.wait_for_clients(n, timeout=90)
    view = next(v for v in views if v.client.client_id == max(app.clients))
    page.get_by_text("Ready:").wait_for(timeout=60_000)
    return page, view


def pick(page, label: str, option: str) -> None:
    """Choose ``option`` in the viser dropdown labelled ``label``."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def text_box(page, label: str):
    """The input of viser's text field ``label`` (its label's ``for`` names no element, so it
    is found through the row holding both)."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']"
                        "/ancestor::div[.//input][1]//input").first


def set_number(page, label: str, value: str) -> None:
    box = page.get_by_label(label, exact=True)
    box.fill(value)
    box.press("Tab")


def dismiss_notices(page) -> None:
    """Close the page's notifications (e.g. viser's "Software WebGL rendering detected", which
    covers the first copy's title in screenshots). A notice closing by itself meanwhile is
    fine: each click gets a short timeout and a failure is ignored."""
    from playwright.sync_api import Error

    close = page.locator(".mantine-Notification-closeButton")
    for _ in range(min(close.count(), 4)):
        try:
            close.first.click(timeout=2_000)
        except Error:
            break


def look_down(page, view, xy) -> None:
    """Point the browser's camera straight down at ``xy`` and click the canvas's centre."""
    x, y = (float(v) for v in xy)
    cam = view.client.camera
    cam.position = (x, y - 0.05, 40.0)
    cam.look_at = (x, y, 0.0)
    wait_until(lambda: np.allclose(view.client.camera.position, (x, y - 0.05, 40.0), atol=0.2)
               and np.allclose(view.client.camera.look_at, (x, y, 0.0), atol=0.2),
               what="the browser's camera")
    time.sleep(1.0)
    bb = page.locator("canvas").first.bounding_box()
    page.mouse.click(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)


def open_first_infraction(page, view):
    """In the Failures tab of a loaded eval folder: pick the first infraction of the worst
    route that has one, open it and wait for its rerun; returns (route row, infraction)."""
    row = next(r for r in view.failures.folder.rows if r.infractions)
    label = next(o for o in view.failures.pick.options if o.startswith(row.route_id))
    pick(page, "Infraction", label)
    wait_until(lambda: view.failures.pick.value == label, what="the infraction picked")
    page.get_by_role("button", name="Open infraction").click()
    page.get_by_text("Opened").first.wait_for(timeout=90_000)
    wait_until(view.idle, timeout=90, what="the rerun")
    return row, row.infractions[0]
