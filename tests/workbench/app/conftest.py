"""The app's fixtures: a workbench served on 127.0.0.1 with a tiny model and two scene files,
and headless Chromium (Debian's ``chromium`` package through Playwright's ``executable_path``;
no browser download) with helpers to drive viser's widgets."""

from __future__ import annotations

import os

import pytest

from maple.scene.io import save_scene
from tests.model.conftest import TINY_DATA, tiny_model
from tests.workbench.app.browser import CHROMIUM_ARGS, CONTEXTS, chromium_path
from workbench.app import WorkbenchApp
from workbench.session import LoadedModel


@pytest.fixture(scope="module")
def models():
    return {"tiny": LoadedModel("tiny", tiny_model().eval(), TINY_DATA, False, "test")}


def eval_app(tmp_path, models, scene, eval_dir) -> WorkbenchApp:
    """A workbench served with one scene file (``scene``) and ``eval_dir`` for the Failures
    tab (the caller stops it)."""
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    save_scene(scene, scenes / "first.json")
    return WorkbenchApp(models, scenes_dir=scenes, recordings_dir=tmp_path / "recs", port=0,
                        eval_dir=eval_dir)


@pytest.fixture()
def app(tmp_path, models, wb_scenes):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    save_scene(wb_scenes[0], scenes / "first.json.gz")
    save_scene(wb_scenes[1], scenes / "second.json")
    wb = WorkbenchApp(models, scenes_dir=scenes, recordings_dir=tmp_path / "recs", port=0)
    yield wb
    wb.stop()


@pytest.fixture(scope="module")
def browser():
    exe = chromium_path()
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs Debian's chromium package")
        pytest.skip("Debian's chromium package is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(autouse=True)
def _close_pages():
    """Pages opened by a test are closed after it (a page left open keeps rendering WebGL in
    software, slowing the next tests on a small machine)."""
    yield
    while CONTEXTS:
        CONTEXTS.pop().close()
