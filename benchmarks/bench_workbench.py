"""Workbench latency: server-side time from an edit to the redrawn rollout, for a 41-agent
scene (1 ego + 8 reactive + 32 background slots filled) with two setups side by side and the
default model (``ModelConfig()``, untrained), with a real browser connected.

    .venv/bin/python benchmarks/bench_workbench.py [--edits 40] [--steps 40] [--threads N]
        [--setups default,selector] [--checkpoint model.json] [--freeze-page]

Each edit goes through the same path as the page's "Apply edits" button
(``ClientView.apply_edit``: the session applies and validates it, the worker reruns every
setup, turns the traces into arrays and sends the scene handles, the table and the plots to
the client). The latency is from the edit's call to the flush of the redrawn state. Also
printed: the rollout alone (``run_setups``) over the same edits, and the redraw of a rollout
step change alone (the step slider: handle updates only, no rollout), each with the number of
websocket messages queued for the client and the bytes that went out on its connection per
redraw (counted on the server side). Target (issue 10): p50 <= 60 ms, p95 <= 120 ms on the
2-core machine. Needs Debian's chromium (``apt-get install chromium``).

The load average (``os.getloadavg``) is printed at the start and the end; the last line is one
JSON object with the figures (``p50_ms``, ``p95_ms``, ``rollout_p50_ms``, ``draw_p50_ms``, ...).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from typing import Any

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
    return float(np.percentile(np.asarray(xs), q)) if xs else float("nan")


class WireCounter:
    """Counts, on the server side, the messages queued for one client (its message buffer's
    counter) and the bytes its websocket connection sends (its ``send`` wrapped). Reaches into
    viser's internals (1.1); when they are not there, the counts stay None."""

    def __init__(self, app: WorkbenchApp, client: Any):
        self.bytes = 0
        self.sends = 0
        self._lock = threading.Lock()
        self.buffer = None
        self.ok = False
        try:
            self.buffer = client._websock_connection.get_message_buffer()
            conn = app.server._websock_server._live_connections[client.client_id]
        except (AttributeError, KeyError):
            return
        send = conn.send

        async def counting_send(message: Any, *a: Any, **k: Any) -> Any:
            with self._lock:
                self.bytes += len(message)
                self.sends += 1
            return await send(message, *a, **k)

        conn.send = counting_send
        self.ok = True

    def snapshot(self) -> tuple[int, int, int]:
        """(messages queued so far, websocket sends so far, bytes sent so far)."""
        with self._lock:
            return (self.buffer.message_counter if self.buffer is not None else 0,
                    self.sends, self.bytes)


def settle(view: Any, timeout: float = 120.0) -> None:
    """Wait until no redraw is requested or in flight (before each measured edit: under load
    a redraw still running would end the next measured wait early). Uses the view's
    ``idle()`` where it has one; else (the base commit's view) waits until no request is
    pending and the drawn traces are the session's current ones (its cache), then 0.2 s for
    the flush."""
    deadline = time.monotonic() + timeout
    if hasattr(view, "idle"):
        while not view.idle() and time.monotonic() < deadline:
            time.sleep(0.02)
        return
    ses = view.session

    def drawn() -> bool:
        with ses.lock:
            cache = ses._cache
            return cache is not None and cache[0] == ses.version and cache[1] is view.traces

    while time.monotonic() < deadline and (view.pipeline.pending is not None or not drawn()):
        time.sleep(0.02)
    time.sleep(0.2)


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--edits", type=int, default=40)
    ap.add_argument("--steps", type=int, default=40,
                    help="step-slider redraws measured alone (0: none)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's)")
    ap.add_argument("--setups", default="default,selector",
                    help="comma-separated: default, selector, planner=K, scorer, expert")
    ap.add_argument("--checkpoint", default=None,
                    help="a trained model (model.json) instead of the default ModelConfig()")
    ap.add_argument("--viewport", default="1400x900", help="browser window WxH")
    ap.add_argument("--pace", type=float, default=0.25,
                    help="seconds between a redraw and the next edit (a user's pace)")
    ap.add_argument("--freeze-page", action="store_true",
                    help="after loading, freeze the page (Chrome's lifecycle state 'frozen': it "
                         "stays connected, its messages queue, it stops rendering): the "
                         "server-side cost without a software-rendering browser sharing the "
                         "two cores")
    ap.add_argument("--label", default="", help="a name for this run in the JSON line")
    ap.add_argument("--verbose", action="store_true", help="print every edit's figures")
    args = ap.parse_args()
    load_start = load()
    print(f"load average at start: {load_start}", flush=True)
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

    wire: dict[str, list[float]] = {"edit_msgs": [], "edit_bytes": [], "step_msgs": [],
                                    "step_bytes": [], "step_ms": []}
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
        counter = WireCounter(app, view.client)
        cdp = ctx.new_cdp_session(page) if args.freeze_page else None
        view.session.set_setups(setups)
        view.session.set_t(t)
        view.changed(camera=True)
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
            view.edit.apply_edit(SetSize(aid, base_len + 0.1 * (k + 1), 2.0))
            time.sleep(0.5)
        settle(view)
        lat, roll = [], []
        parts: dict[str, list[float]] = {"apply_ms": []}
        for k in range(args.edits):
            settle(view)  # nothing in flight
            n0 = len(view.latencies_ms)
            c0 = counter.snapshot()
            t0 = time.perf_counter()
            view.edit.apply_edit(SetSize(aid, base_len + 0.05 * (k % 7), 1.9 + 0.02 * (k % 5)))
            parts["apply_ms"].append(1000 * (time.perf_counter() - t0))
            with view.rerun_done:  # block (no polling: a polling thread holds the GIL)
                view.rerun_done.wait_for(lambda n=n0: len(view.latencies_ms) > n, timeout=60)
            lat.append(1000 * (time.perf_counter() - t0))
            for key, val in view.timing.items():
                parts.setdefault(key, []).append(val)
            if args.verbose:
                print(f"edit {k}: {lat[-1]:.1f} ms; " + ", ".join(
                    f"{key} {val:.1f}" for key, val in view.timing.items()), flush=True)
            time.sleep(args.pace)  # a user's pace: the next edit after the redraw
            c1 = counter.snapshot()  # the redraw's messages have gone out by now
            wire["edit_msgs"].append(c1[0] - c0[0])
            wire["edit_bytes"].append(c1[2] - c0[2])
        # the step slider alone: handle updates, no rollout (set as the page's slider would)
        settle(view)
        frames = int(view.scene_panel.step_slider.max) + 1
        for k in range(args.steps):
            c0 = counter.snapshot()
            t0 = time.perf_counter()
            view.scene_panel.step_slider.value = (k + 1) % frames  # runs draw_frame here
            view.client.flush()
            wire["step_ms"].append(1000 * (time.perf_counter() - t0))
            time.sleep(min(args.pace, 0.15))
            c1 = counter.snapshot()
            wire["step_msgs"].append(c1[0] - c0[0])
            wire["step_bytes"].append(c1[2] - c0[2])
        for _ in range(min(args.edits, 20)):
            t0 = time.perf_counter()
            run_setups(view.session.scene, view.session.t, setups, app.models)
            roll.append(1000 * (time.perf_counter() - t0))
            time.sleep(args.pace)  # the same pace as the edits
        if cdp is not None:
            cdp.send("Page.setWebLifecycleState", {"state": "active"})
        browser.close()
    app.stop()
    load_end = load()
    print(f"model {lm.name} ({lm.source}); scene {scene.meta.scene_id} with "
          f"{scene.agents.num_agents} agents, {n_slots} "
          f"slots in the window; setups {[s.name for s in setups]}; torch threads "
          f"{torch.get_num_threads()}; {args.edits} edits; page "
          f"{'frozen' if args.freeze_page else 'rendering'} ({args.viewport})")
    print(f"edit -> redrawn rollout: p50 {pct(lat, 50):.1f} ms, p95 {pct(lat, 95):.1f} ms, "
          f"max {max(lat):.1f} ms (targets 60 / 120 ms)")
    print("parts (p50): " + ", ".join(f"{k} {statistics.median(v):.1f}" for k, v in
                                      parts.items()))
    print(f"rollouts alone (run_setups): p50 {pct(roll, 50):.1f} ms, p95 {pct(roll, 95):.1f} ms")
    if counter.ok:
        print(f"per edit redraw: {statistics.median(wire['edit_msgs']):.0f} messages, "
              f"{statistics.median(wire['edit_bytes']) / 1024:.1f} KiB (p50)")
    if wire["step_ms"]:
        print(f"step change alone: p50 {pct(wire['step_ms'], 50):.1f} ms, p95 "
              f"{pct(wire['step_ms'], 95):.1f} ms"
              + (f", {statistics.median(wire['step_msgs']):.0f} messages, "
                 f"{statistics.median(wire['step_bytes']) / 1024:.1f} KiB (p50)"
                 if counter.ok else ""))
    print(f"load average at end: {load_end}")
    med = {k: round(statistics.median(v), 2) for k, v in parts.items()}
    out = {"label": args.label, "p50_ms": round(pct(lat, 50), 2),
           "p95_ms": round(pct(lat, 95), 2), "max_ms": round(max(lat), 2),
           "rollout_p50_ms": med.get("rollout_ms"), "draw_p50_ms": med.get("draw_ms"),
           "parts_p50_ms": med, "rollout_alone_p50_ms": round(pct(roll, 50), 2),
           "step_p50_ms": round(pct(wire["step_ms"], 50), 2),
           "step_p95_ms": round(pct(wire["step_ms"], 95), 2),
           "edit_msgs_p50": statistics.median(wire["edit_msgs"]) if counter.ok else None,
           "edit_kib_p50": (round(statistics.median(wire["edit_bytes"]) / 1024, 2)
                            if counter.ok else None),
           "step_msgs_p50": (statistics.median(wire["step_msgs"])
                             if counter.ok and wire["step_msgs"] else None),
           "step_kib_p50": (round(statistics.median(wire["step_bytes"]) / 1024, 2)
                            if counter.ok and wire["step_bytes"] else None),
           "loadavg_start": load_start, "loadavg_end": load_end,
           "threads": torch.get_num_threads(), "setups": [s.name for s in setups],
           "slots": n_slots, "edits": args.edits, "frozen": bool(args.freeze_page)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
