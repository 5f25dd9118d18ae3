"""The Rerun layout stored in the recordings (issue 14, item 8): it opens on ``rollout_step``
(``sim_time`` for simulator runs), no text view is handed several documents (the viewer's "Can
only show one text document at a time"), every trace has views of its own, and the web viewer
draws it (a real ``rerun --serve-web`` and headless Chromium)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from maple.eval.sim import ConstantVelocityPolicy, run_route
from maple.scene.generator import generate_scene
from tests.workbench.rerun_web import CHROMIUM_ARGS, canvas_stats, colour_pixels, serve_web
from workbench.recordings import read_recording
from workbench.rerun.blueprints import MAX_TRACE_TABS
from workbench.rerun.rollout_logger import RolloutLogger
from workbench.rerun.rrd import chunk_tables, read_blueprint, read_chunks
from workbench.rerun.schema import ROLE_COLORS
from workbench.rerun.sim_logger import SimLogger

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "test-artifacts" / "rerun"
BIN = Path(sys.executable).parent


def _under(ent: str, origin: str) -> bool:
    return ent == origin or ent.startswith(origin.rstrip("/") + "/")


def check_layout(path: Path, timeline: str, trace_keys: list[str]) -> None:
    """The stored layout of ``path``: opens on ``timeline``; a text view holds at most one
    document; each trace key has its own TTC (or speed) view and top-down view."""
    bp = read_blueprint(path)
    assert bp is not None and bp.timeline == timeline
    _, chunks = read_chunks(path)
    docs = [e for e, tab in chunk_tables(chunks).items() if "TextDocument:text" in tab]
    assert docs, "the recording has no text documents to show"
    texts = [v for v in bp.views if v.kind == "TextDocument"]
    for v in texts:
        inside = [d for d in docs if _under(d, v.origin)]
        assert len(inside) <= 1, f"text view {v.name!r} is given {len(inside)} documents"
    shown = {d for d in docs for v in texts if _under(d, v.origin)}
    assert shown, "no text view shows a document"
    names = [v.name for v in bp.views]
    for key in trace_keys[-MAX_TRACE_TABS:]:
        assert sum(n.startswith("Top-down") and n.endswith(key) for n in names) == 1, key
        plots = [v for v in bp.views if v.kind == "TimeSeries" and v.name.endswith(key)]
        assert plots and all(key in v.origin for v in plots), key
    per_trace = ("plots/ttc/", "plots/ttc_min/", "plots/reward_step/", "plots/ego_speed/",
                 "plots/progress/")
    for v in bp.views:  # no plot view gathers the per-trace series of several traces
        if v.kind == "TimeSeries" and v.origin.startswith(per_trace):
            assert sum(v.origin.endswith(f"/{k}") for k in trace_keys) == 1, v


def test_rollout_logger_layout(tmp_path, wb_trace, wb_scenes):
    path = tmp_path / "run.rrd"
    with RolloutLogger(path) as log:
        log.log_map(wb_scenes[0])
        keys = [log.log_trace(wb_trace, train_step=s, prefix=p)
                for s, p in ((0, "sft"), (0, "rl"), (1, "rl"))]
    check_layout(path, "rollout_step", keys)
    assert read_blueprint(path).stores == 1 + len(keys)  # sent again with each new trace
    data = read_recording(path)  # the per-trace world roots read back
    assert {t.key for t in data.traces} == set(keys)


def test_planner_table_has_one_row_per_agent(tmp_path, wb_trace):
    path = tmp_path / "run.rrd"
    with RolloutLogger(path) as log:
        key = log.log_trace(wb_trace, train_step=3)
    _, chunks = read_chunks(path)
    md = chunk_tables(chunks)[f"tables/{key}/planners"]["TextDocument:text"][-1]
    md = md[0] if isinstance(md, list) else md
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| agent")]
    ids = [a for i, a in enumerate(wb_trace.agent_ids[0][:wb_trace.num_controlled])
           if bool(wb_trace.agent_mask[0, i])]
    assert [r.split("|")[1].strip() for r in rows] == ids
    assert all(r.count("|") == 4 + wb_trace.group_size for r in rows)  # a column per member


def test_many_traces_keep_the_newest_tabs(tmp_path, wb_trace):
    path = tmp_path / "run.rrd"
    with RolloutLogger(path) as log:
        keys = [log.log_trace(wb_trace, train_step=s) for s in range(MAX_TRACE_TABS + 2)]
    bp = read_blueprint(path)
    tops = [v.name for v in bp.views if v.kind == "3D"]
    assert sorted(tops) == sorted(f"Top-down {k}" for k in keys[-MAX_TRACE_TABS:])


def test_sim_logger_layout(tmp_path):
    path = tmp_path / "sim.rrd"
    scene = generate_scene("HighwayCutIn", 0)
    with SimLogger(path) as log:
        keys = []
        for rid in ("a", "b"):
            keys.append(log.begin_route(scene, rid))
            log.end_route(run_route(scene, ConstantVelocityPolicy(), on_step=log.step))
    check_layout(path, "sim_time", keys)


# ------------------------------------------------------------------------------------------
# real recordings, from the command lines


def _run(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=900,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def workbench_recording(tmp_path_factory) -> tuple[Path, list[str]]:
    out = tmp_path_factory.mktemp("wb") / "case.rrd"
    r = _run(BIN / "maple-workbench", "record", "--scene", "HighwayCutIn@3", "-o", out)
    assert r.returncode == 0, r.stderr[-2000:]
    return out, [t.key for t in read_recording(out).traces]


@pytest.fixture(scope="module")
def train_recording(tmp_path_factory) -> tuple[Path, list[str]]:
    from dataclasses import replace

    from maple.configio import config_to_dict
    from tests.train.test_trainer import _to_toml, tiny_config

    tmp = tmp_path_factory.mktemp("train")
    cfg = tiny_config(tmp / "runs")
    toml = tmp / "tiny.toml"
    toml.write_text(_to_toml(config_to_dict(replace(cfg, sft=replace(cfg.sft, steps=4)))))
    rec = tmp / "recordings"
    r = _run(BIN / "maple", "train", "--stage", "sft", "--config", toml, "--log-rerun",
             "--rerun-every", "2", "--rerun-dir", rec)
    assert r.returncode == 0, r.stderr[-2000:]
    (path,) = rec.glob("*.rrd")
    return path, [t.key for t in read_recording(path).traces]


@pytest.mark.slow
def test_cli_recordings_layout(workbench_recording, train_recording):
    path, keys = workbench_recording
    assert len(keys) == 2
    check_layout(path, "rollout_step", keys)
    path, keys = train_recording
    assert keys
    check_layout(path, "rollout_step", keys)


def _drawn(shot: bytes) -> tuple[bool, str]:
    changed, colours = canvas_stats(shot)
    # the welcome page or a blank canvas has a few hundred colours; a layout of views, plots
    # and a map drawn by the software rasteriser thousands
    if not (changed > 0.05 and colours > 2000):
        return False, f"a blank page ({changed}, {colours})"
    # the top-down view (the left part of the page) frames the ego: its red box and label
    ego = colour_pixels(shot, tuple(ROLE_COLORS[0]), tolerance=25, right=0.45)
    if ego <= 50:
        return False, f"the ego is not in the top-down view ({ego} red pixels)"
    return True, ""


def _shoot(browser, path: Path, png: Path, first_s: float = 30.0, limit_s: float = 180.0
           ) -> list[str]:
    """Screenshot of ``path`` in the web viewer; returns the page's console errors. The viewer
    draws everything (text included) on its canvas, so the checks are on the pixels. It loads,
    streams the data and draws in the software rasteriser at its own pace (slower on a loaded
    machine): screenshots are taken every 10 s after ``first_s`` until one shows the layout
    drawn, for at most ``limit_s``; the last one is kept."""
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        with serve_web(path) as url:
            page.goto(url)
            t0 = time.monotonic()
            time.sleep(first_s)
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            while True:
                shot = page.screenshot(path=str(png), timeout=180_000)
                ok, why = _drawn(shot)
                if ok or time.monotonic() - t0 > limit_s:
                    break
                time.sleep(10.0)
    finally:
        page.close()
    assert ok, f"{png.name}: {why}"
    return errors


@pytest.fixture(scope="module")
def browser():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Debian's chromium package is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.mark.slow
def test_web_viewer_screenshots(browser, workbench_recording, train_recording):
    for name, (path, _) in (("workbench-record", workbench_recording),
                               ("train-log-rerun", train_recording)):
        errors = _shoot(browser, path, ARTIFACTS / f"{name}.png")
        (ARTIFACTS / f"{name}.console.txt").write_text("\n".join(errors))
        assert not [e for e in errors if "panic" in e.lower()], errors
