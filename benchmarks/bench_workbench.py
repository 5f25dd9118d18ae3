"""Workbench latency: server-side time from an edit to the redrawn rollout, for a 41-agent
scene (1 ego + 8 reactive + 32 background slots filled) with two setups side by side and the
default model (``ModelConfig()``, untrained), with a real browser connected.

    .venv/bin/python benchmarks/bench_workbench.py [--edits 40] [--threads N]
        [--setups default,selector]

Each edit goes through the same path as the page's "Apply edits" button
(``ClientView.apply_edit``: the session applies and validates it, the worker reruns every
setup, turns the traces into arrays and sends the scene handles, the table and the plots to
the client). The latency is from the edit's call to the worker's flush. Also printed: the
rollout alone (``run_setups``) over the same edits. Target (issue 5): p50 <= 100 ms, p95 <=
250 ms on the 2-core machine. Needs Debian's chromium (``apt-get install chromium``).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time

import numpy as np
import torch

from maple.data.samples import make_sample, valid_windows
from maple.errors import MapleInputError
from maple.scene.generator import generate_scene
from workbench.app import WorkbenchApp
from workbench.edits import AddAgent, SetSize, apply_edit
from workbench.session import Setup, default_model, load_checkpoint, run_setups


def dense_scene(cfg, slots: int = 41):
    """A generated scene filled with agents on its lanes until ``slots`` are in the window."""
    sc = generate_scene("DynamicObjectCrossing", 1)
    t = valid_windows(sc, cfg)[0]
    ego = sc.agents.states[sc.ego_index, t, :2]
    for lane in sc.map.lanes:
        seg = np.linalg.norm(np.diff(lane.centerline, axis=0), axis=1)
        cum = np.r_[0.0, np.cumsum(seg)]
        for s in np.arange(0.0, cum[-1], 9.0):
            p = lane.centerline[min(np.searchsorted(cum, s), len(cum) - 1)]
            if np.linalg.norm(p - ego) > 45:
                continue
            try:
                sc = apply_edit(sc, AddAgent(lane.id, float(s), speed=5.0))
            except MapleInputError:
                continue
            if int(make_sample(sc, t, cfg).agent_mask.sum()) >= slots:
                return sc, t
    return sc, t


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs), q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--edits", type=int, default=40)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's)")
    ap.add_argument("--setups", default="default,selector",
                    help="comma-separated: default, selector, planner=K, scorer, expert")
    ap.add_argument("--checkpoint", default=None,
                    help="a trained model (model.json) instead of the default ModelConfig()")
    ap.add_argument("--viewport", default="1400x900", help="browser window WxH")
    ap.add_argument("--freeze-page", action="store_true",
                    help="after loading, freeze the page (Chrome's lifecycle state 'frozen': it "
                         "stays connected, its messages queue, it stops rendering): the "
                         "server-side cost without a software-rendering browser sharing the "
                         "two cores")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    exe = shutil.which("chromium")
    if exe is None:
        sys.exit("error: needs Debian's chromium (apt-get install chromium)")
    lm = default_model() if args.checkpoint is None else load_checkpoint(args.checkpoint)
    scene, t = dense_scene(lm.sample, 1 + lm.sample.num_reactive + lm.sample.max_background)
    n_slots = int(make_sample(scene, t, lm.sample).agent_mask.sum())
    setups = []
    for name in args.setups.split(","):
        if name == "expert":
            setups.append(Setup(name, source="expert"))
        elif name == "scorer":
            setups.append(Setup(name, model=lm.name, ego="scorer"))
        else:
            setups.append(Setup(name, model=lm.name, reactive=name))
    tmp = tempfile.mkdtemp()
    app = WorkbenchApp({lm.name: lm}, scenes_dir=f"{tmp}/scenes", recordings_dir=f"{tmp}/rec",
                       scene=scene, port=0)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, headless=True, args=[
            "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-quic"])
        w, h = (int(x) for x in args.viewport.split("x"))
        ctx = browser.new_context(viewport={"width": w, "height": h})
        page = ctx.new_page()
        page.goto(app.url)
        view = app.wait_for_clients(1, timeout=120)[0]
        cdp = ctx.new_cdp_session(page) if args.freeze_page else None
        view.session.set_setups(setups)
        view.session.set_t(t)
        view._changed(camera=True)
        time.sleep(2.0)
        ctl = view.traces[setups[0].name]
        reactive = [a for a in ctl.agent_ids[0][1: 1 + ctl.num_reactive] if a]
        aid = reactive[0]
        i = scene.agents.ids.index(aid)
        base_len = float(scene.agents.length[i])
        if cdp is not None:
            cdp.send("Page.setWebLifecycleState", {"state": "frozen"})
        # warm-up
        for k in range(3):
            view.apply_edit(SetSize(aid, base_len + 0.1 * (k + 1), 2.0))
            time.sleep(0.5)
        lat, roll, parts = [], [], {"apply_ms": [], "rollout_ms": [], "draw_ms": []}
        for k in range(args.edits):
            n0 = len(view.latencies_ms)
            t0 = time.perf_counter()
            view.apply_edit(SetSize(aid, base_len + 0.05 * (k % 7), 1.9 + 0.02 * (k % 5)))
            parts["apply_ms"].append(1000 * (time.perf_counter() - t0))
            with view.rerun_done:  # block (no polling: a polling thread holds the GIL)
                view.rerun_done.wait_for(lambda n=n0: len(view.latencies_ms) > n, timeout=60)
            lat.append(1000 * (time.perf_counter() - t0))
            for key in ("rollout_ms", "draw_ms"):
                parts[key].append(view.timing[key])
            time.sleep(0.25)  # a user's pace: the next edit after the redraw
        for _ in range(min(args.edits, 20)):
            t0 = time.perf_counter()
            run_setups(view.session.scene, view.session.t, setups, app.models)
            roll.append(1000 * (time.perf_counter() - t0))
            time.sleep(0.25)  # the same pace as the edits
        if cdp is not None:
            cdp.send("Page.setWebLifecycleState", {"state": "active"})
        browser.close()
    app.stop()
    print(f"model {lm.name} ({lm.source}); scene {scene.meta.scene_id} with "
          f"{scene.agents.num_agents} agents, {n_slots} "
          f"slots in the window; setups {[s.name for s in setups]}; torch threads "
          f"{torch.get_num_threads()}; {args.edits} edits; page "
          f"{'frozen' if args.freeze_page else 'rendering'} ({args.viewport})")
    print(f"edit -> redrawn rollout: p50 {pct(lat, 50):.1f} ms, p95 {pct(lat, 95):.1f} ms, "
          f"max {max(lat):.1f} ms (targets 100 / 250 ms)")
    print("parts (p50): " + ", ".join(f"{k} {statistics.median(v):.1f}" for k, v in
                                      parts.items()))
    print(f"rollouts alone (run_setups): p50 {statistics.median(roll):.1f} ms, p95 "
          f"{pct(roll, 95):.1f} ms")


if __name__ == "__main__":
    main()
