"""One browser tab of the workbench: :class:`ClientView`, its session, its panels and its
rerun pipeline.

One :class:`ClientView` per tab, with its own :class:`~workbench.session.Session`, panels (the
Scene, Edit, Compare and Recordings tabs: :mod:`workbench.app.scene_panel`, ...) and scene
handles (:mod:`workbench.app.drawing`), so tabs never see each other's edits. Everything that
turns scenes and traces into arrays lives in :mod:`workbench.views`; the scene handles are made
once and updated in place.

viser runs callbacks on a thread pool: a session is guarded by its lock, the drawn state and
the handles by the view's lock. A rerun is a pipeline of two threads per tab: the *compute*
worker coalesces bursts of requests (a drag, several fields) into one rollout of the latest
state and builds its arrays; the *send* thread assigns them to the handles and flushes. The
next rollout starts as soon as the previous arrays are built, while they are being sent; a
computed redraw that is not sent yet is replaced by a newer one (only the newest is drawn).
The buttons that change the state or do heavy work (load, generate, apply setups, export, ...)
run one at a time on the tab's :class:`~workbench.action_queue.ActionQueue`, bursts of the
same button coalesced, so one tab cannot flood the shared thread pool.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Hashable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from maple.errors import MapleError
from maple.scene.types import Scene
from workbench import layout, views
from workbench.action_queue import ActionQueue
from workbench.app.closed_loop_panel import ClosedLoopPanel
from workbench.app.compare_panel import ComparePanel
from workbench.app.drawing import MAP_COLORS, SceneDrawer
from workbench.app.edit_panel import EditPanel
from workbench.app.failures_panel import FailuresPanel
from workbench.app.pipeline import Redraw, RerunPipeline
from workbench.app.replay_panel import ReplayPanel
from workbench.app.scene_panel import ScenePanel
from workbench.app.sweep_panel import SweepPanel
from workbench.rerun.schema import BOX_HEIGHT
from workbench.sample_view import SampleView, sample_view
from workbench.session import Session

if TYPE_CHECKING:
    from workbench.app.server import WorkbenchApp

log = logging.getLogger(__name__)

PLAY_INTERVAL_S = 0.5
BUSY_NOTICE_S = 3.0
"""A tab told its queue is full is told again at most this often."""


class ClientView:
    """One browser tab: a session, its GUI, its scene handles and its rerun pipeline (the
    compute worker and the send thread, see the module's docstring).

    For benchmarks and tests: ``latencies_ms`` (request -> flushed redraw, one per sent
    redraw), ``timing`` (the last redraw's parts: ``rollout_ms``, ``arrays_ms``, ``wait_ms``
    between its compute and its send, ``send_ms`` the handle updates and flush, ``draw_ms`` =
    arrays + send), ``rerun_done`` (notified after every sent redraw), ``draws`` (sent) and
    ``computes`` (computed by the worker; one replaced in the outbox is never sent).
    """

    def __init__(self, app: WorkbenchApp, client: viser.ClientHandle):
        self.app, self.client = app, client
        self.session = Session(app.models, app.first_scene)
        self.lock = threading.RLock()  # the handles and the drawn state
        self.running = True
        self.pipeline = RerunPipeline(self.compute, self.send, self.error,
                                      name=str(client.client_id))
        self.drawn = threading.Event()
        self.latencies_ms: list[float] = []
        self.rerun_done = threading.Condition()  # notified after every redraw (benchmarks)
        self.timing: dict[str, float] = {}  # the last redraw's parts
        self.draws = 0
        self.traces: dict[str, Any] = {}  # the drawn state (under self.lock)
        self.views: dict[str, SampleView] = {}
        self.offsets = np.zeros((1, 2))
        self.box: tuple[float, float, float, float] | None = None
        self._camera_known = False  # the browser has reported its camera (fov, aspect)
        self._fit_aspect = 0.0  # the canvas aspect of the last fit
        self.drawn_scene: Scene | None = None
        self.drawn_t = 0
        self.map_key: tuple | None = None
        self.drawer = SceneDrawer(client.scene, self._box_clicked)
        self._in_send = False  # the send thread is moving the step slider (under self.lock)
        self.selected: str | None = None
        self.replay: Any = None  # a replay_panel.Replay being shown, or None
        self._busy_told = 0.0
        self.actions = ActionQueue(lambda fn: self.guarded(fn)(),
                                   name=f"actions-{client.client_id}")
        self._build_gui()
        self.sync()
        self.fit_camera()

    def _build_gui(self) -> None:
        """The side panel: the model note, the status line and one tab per panel."""
        gui = self.client.gui
        gui.configure_theme(control_width="large")
        gui.main_panel.dock_right()  # the canvas is the rest of the page: the fit sees it all
        self.fit_command = gui.add_command(
            "Fit view", description="Frame the ego's neighbourhood in every setup's copy",
            hotkey="F")
        self.fit_command.on_trigger(self.guarded(self.fit_camera))
        self.client.camera.on_update(self._camera_moved)
        self.banner = gui.add_markdown("", visible=False)  # the replay's (replay_panel)
        self.model_md = gui.add_markdown(self._model_note())
        self.status = gui.add_markdown("Starting...")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Scene"):
            self.scene_panel = ScenePanel(self)
        with tabs.add_tab("Edit"):
            self.edit = EditPanel(self)
            with gui.add_folder("Sweep", expand_by_default=False):
                self.sweep = SweepPanel(self)
        compare_tab = tabs.add_tab("Compare")
        with compare_tab:
            self.compare = ComparePanel(self, compare_tab)
        with tabs.add_tab("Recordings"):
            self.replay_panel = ReplayPanel(self)
        with tabs.add_tab("Failures"):
            self.failures = FailuresPanel(self)
        with tabs.add_tab("Closed loop"):
            self.closed_loop = ClosedLoopPanel(self)

    def _model_note(self) -> str:
        app = self.app
        parts = [f"`{m.name}`: " + ("trained, " + m.source if m.trained else
                                    "**untrained model (random weights)**")
                 for m in app.models.values()]
        note = "Models: " + "; ".join(parts)
        if not app.trained:
            note += (" - no `--checkpoint` given: rollouts come from an untrained model; the "
                     "`expert` setup replays the scene's logged (expert) tracks.")
        if app.warning:
            note += f"\n\n**Warning:** {app.warning}"
        return note

    @property
    def box_sets(self) -> dict[int, Any]:
        """Copy k -> (ids, centres, yaws, sizes) of the boxes drawn (for picking)."""
        return self.drawer.box_sets

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        self.pipeline.start()
        threading.Thread(target=self._play_loop, daemon=True).start()
        self.request()

    def stop(self) -> None:
        self.running = False
        self.actions.stop()
        self.pipeline.stop()

    def request(self) -> None:
        """Ask for a rerun and redraw of the current state (coalesced with pending ones)."""
        self.pipeline.request()

    def idle(self) -> bool:
        """Nothing queued, requested, being computed, waiting to be sent or being sent (tests,
        benchmarks: read it after the requests of interest were made)."""
        return self.actions.idle() and self.pipeline.idle()

    def _play_loop(self) -> None:
        while self.running:
            time.sleep(PLAY_INTERVAL_S)
            if self.running and self.scene_panel.play.value:
                s = self.scene_panel.step_slider
                s.value = 0 if s.value >= s.max else s.value + 1

    # -- messages --------------------------------------------------------------------------

    def error(self, text: str) -> None:
        self.status.content = f"**Not applied:** {text}"
        self.client.add_notification("Not applied", text, color="red", auto_close_seconds=8.0)

    def info(self, text: str) -> None:
        self.status.content = text

    def guarded(self, fn: Callable[[], Any]) -> Callable[[Any], None]:
        """A GUI callback that shows a user's mistake in the page instead of raising."""
        def cb(_event: Any = None) -> None:
            try:
                fn()
            except MapleError as err:
                self.error(str(err))
            except Exception as err:
                log.exception("callback failed")
                self.error(f"internal error: {err!r}")
        return cb

    def queued(self, fn: Callable[[], Any], key: Hashable | None = None
               ) -> Callable[[Any], None]:
        """A GUI callback that queues ``fn`` on the tab's :class:`ActionQueue` (run by its
        worker, guarded; bursts of the same ``key`` coalesced)."""
        def cb(_event: Any = None) -> None:
            if self.actions.submit(fn, key) or not self.running:
                return
            now = time.monotonic()
            if now - self._busy_told > BUSY_NOTICE_S:
                self._busy_told = now
                self.client.add_notification(
                    "Busy", f"{self.actions.limit} actions are waiting: this click was "
                    "dropped, click again when they are done", color="yellow",
                    auto_close_seconds=4.0)
        return cb

    # -- view ------------------------------------------------------------------------------

    def focus(self) -> tuple[float, float, float, float]:
        """The drawn part of the map: around the ego's logged path over the window."""
        return self._focus(self.session.scene, self.session.t)

    def _fov_aspect(self) -> tuple[float, float, int | None]:
        """The browser camera's vertical fov (rad), canvas aspect and height (px); until it
        reported them, 50 degrees, :data:`workbench.layout.DEFAULT_ASPECT` and None."""
        cam = self.client.camera
        if not self._camera_known:
            return math.radians(50.0), layout.DEFAULT_ASPECT, None
        return float(cam.fov), float(cam.aspect), int(cam.image_height)

    def _camera_moved(self, cam: Any) -> None:
        """A camera report of the browser: the view's scale for the labels. The first one
        (the canvas's true fov and aspect) and one with a new canvas aspect (a resized
        window, the panel docked or resized) fit the camera and lay the copies out again."""
        self._camera_known = True
        if cam.image_height <= 0:
            return
        dist = float(np.linalg.norm(cam.position - cam.look_at))
        self.drawer.metres_per_px = layout.metres_per_px(dist, cam.fov, cam.image_height)
        if self.replay is None and abs(cam.aspect - self._fit_aspect) > 0.02 * cam.aspect:
            self.fit_camera()
            self.request()

    def fit_camera(self, box: tuple[float, float, float, float] | None = None,
                   offsets: np.ndarray | None = None) -> None:
        """Point the camera straight down at ``box`` (world ``(x0, y0, x1, y1)``; None: the
        live view's :meth:`focus`) repeated at ``offsets`` ((n, 2) copy translations; None:
        the current setups' :func:`~workbench.layout.copy_layout`; both with the titles), as
        large as the canvas beside the docked panel allows (its fov and aspect)."""
        box = self.focus() if box is None else box
        fov, aspect, height_px = self._fov_aspect()
        if offsets is None:
            region = layout.copy_layout(box, len(self.session.setups), aspect).region
        else:
            off = np.asarray(offsets, np.float64).reshape(-1, 2)
            band = layout.TITLE_FRACTION * max(box[2] - box[0], box[3] - box[1])
            region = (box[0] + off[:, 0].min(), box[1] + off[:, 1].min(),
                      box[2] + off[:, 0].max(), box[3] + off[:, 1].max() + band)
        position, look_at = layout.fit_view(region, fov, aspect)
        if height_px:
            self._fit_aspect = aspect
        cam = self.client.camera
        cam.far = max(1000.0, 4 * position[2])
        cam.up_direction = (0.0, 0.0, 1.0)
        cam.position = position
        cam.look_at = look_at
        if height_px:
            self.drawer.metres_per_px = layout.metres_per_px(position[2], fov, height_px)

    # -- the redraw pipeline ---------------------------------------------------------------

    def _focus(self, scene: Scene, t: int) -> tuple[float, float, float, float]:
        cfg = self.session.sample_config
        return views.focus_box(scene, t, int(round(cfg.horizon * 10 / cfg.rate_hz)),
                               margin=layout.FOCUS_MARGIN)

    def compute(self, t_request: float) -> Redraw | None:
        """The first half of a rerun (the compute worker): roll out the current state under
        every setup and build every array the redraw sends. None while a recording is
        replayed or after the tab closed."""
        ses = self.session
        with ses.lock:
            scene, t = ses.scene, ses.t
        t0 = time.perf_counter()
        traces = ses.run()
        t1 = time.perf_counter()
        if self.replay is not None or not self.running:
            return None
        vs = {name: sample_view(tr) for name, tr in traces.items()}
        box = self._focus(scene, t)
        lay = layout.copy_layout(box, len(vs), self._fov_aspect()[1])
        offsets = lay.offsets
        key = (id(scene.map), offsets.tobytes(), box, tuple(vs))
        map_lines = (None if key == self.map_key
                     else views.map_drawables(scene, box, offsets, MAP_COLORS))
        titles = lay.titles(list(vs))
        frames = min(v.num_frames for v in vs.values())
        step, selected = min(int(self.scene_panel.step_slider.value), frames - 1), self.selected
        frame = layout.copy_drawables(list(vs.values()), offsets, lay.frames, step, scene, t,
                                      selected, bool(self.scene_panel.all_labels.value))
        rows = views.comparison_table(vs, reward_config=ses.reward_config)
        for r in rows:
            if not vs[r["setup"]].planner_names[1:]:
                r["planners_used"] = "log"
        series = views.comparison_series(vs)
        diag = self.compare.prepare(vs, ses.reward_config)
        t2 = time.perf_counter()
        return Redraw(t_request=t_request, t_computed=t2, rollout_ms=1000 * (t1 - t0),
                      arrays_ms=1000 * (t2 - t1), scene=scene, t=t, traces=traces, views=vs,
                      offsets=offsets, box=box, map_key=key, map_lines=map_lines,
                      titles=titles, step=step, selected=selected, frame=frame, rows=rows,
                      series=series, diagnostics=diag)

    def send(self, job: Redraw) -> None:
        """The second half of a rerun (the send thread): make ``job`` the drawn state, assign
        its arrays to the scene handles, the table and the plots (one atomic batch), flush."""
        t3 = time.perf_counter()
        with self.lock:
            if self.replay is None and self.running:
                self._send_locked(job)
        self.client.flush()
        t4 = time.perf_counter()
        send_ms = 1000 * (t4 - t3)
        timing = {"rollout_ms": job.rollout_ms, "arrays_ms": job.arrays_ms,
                  "wait_ms": 1000 * (t3 - job.t_computed), "send_ms": send_ms,
                  "draw_ms": job.arrays_ms + send_ms}
        with self.rerun_done:
            self.timing = timing
            self.latencies_ms.append(1000 * (t4 - job.t_request))
            self.rerun_done.notify_all()
        self.drawn.set()

    def _send_locked(self, job: Redraw) -> None:
        self.traces, self.views, self.offsets = job.traces, job.views, job.offsets
        self.box = job.box
        self.drawn_scene, self.drawn_t = job.scene, job.t
        frames = min(v.num_frames for v in job.views.values())
        with self.client.atomic():
            if job.map_key != self.map_key:
                lines = job.map_lines
                if lines is None:  # drawn meanwhile by a replay: build it again
                    lines = views.map_drawables(job.scene, job.box, job.offsets, MAP_COLORS)
                outlines = layout.frame_segments(layout.offset_frames(job.box, job.offsets))
                self.drawer.draw_map(lines, job.titles, outlines)
                self.map_key = job.map_key
            self._in_send = True  # the slider's callback must not draw the frame twice
            try:
                self.scene_panel.step_slider.max = max(1, frames - 1)
                if self.scene_panel.step_slider.value > frames - 1:
                    self.scene_panel.step_slider.value = frames - 1
            finally:
                self._in_send = False
            d = int(self.scene_panel.step_slider.value)
            same = (job.step, job.selected) == (d, self.selected)
            self.drawer.draw_frame(job.frame if same else self._frame(d))
            self.edit.show_agent()
            self.scene_panel.show_time()
            self.compare.show(job)
        self.draws += 1
        if self.status.content == "Starting...":
            self.status.content = "Ready: click an agent, edit it in the Edit tab."

    def rerun(self) -> None:
        """Roll out the current state and redraw it in the calling thread (the pipeline's
        two halves back to back)."""
        job = self.compute(time.perf_counter())
        if job is not None:
            self.send(job)

    def _frame(self, step: int) -> list[views.CopyDrawables]:
        assert self.drawn_scene is not None and self.box is not None
        rep = self.replay
        extra = rep.overlay(step) if rep is not None and rep.overlay is not None else None
        return layout.copy_drawables(list(self.views.values()), self.offsets,
                                     layout.offset_frames(self.box, self.offsets), step,
                                     self.drawn_scene, self.drawn_t, self.selected,
                                     bool(self.scene_panel.all_labels.value), extra=extra)

    def draw_frame(self) -> None:
        """Redraw the drawn state at the step slider's frame (its callback)."""
        with self.lock:
            if self._in_send:
                return
            if self.replay is not None:
                self.replay_panel.draw()
                return
            if not self.views:
                return
            frame = self._frame(int(self.scene_panel.step_slider.value))
            with self.client.atomic():
                self.drawer.draw_frame(frame)
                self.edit.show_agent()
                self.scene_panel.show_time()
                self.compare.show_step(int(self.scene_panel.step_slider.value))
        self.client.flush()

    def _box_clicked(self, k: int, event: Any) -> None:
        self.guarded(lambda: self._clicked(k, event))()

    def _clicked(self, k: int, event: Any) -> None:
        """A click on copy ``k``'s boxes: the ray meets the boxes' mid-height plane; the agent
        whose footprint holds that point (else the nearest within 2 m) is selected."""
        with self.lock:
            picked = self.box_sets.get(k)
        if picked is None:
            return
        o, r = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        if abs(r[2]) < 1e-9:
            return
        hit = o + r * ((BOX_HEIGHT / 2 - o[2]) / r[2])
        ids, centers, yaws, sizes = picked
        j = views.pick_box(centers, yaws, sizes, hit[:2])
        if j is not None:
            self.select(ids[j])

    # -- state changes and the selection ----------------------------------------------------

    def changed(self, camera: bool = False) -> None:
        """After a change of the state: request the rerun first (its rollout starts while the
        widgets follow), then the panels' widgets (and the camera) as one batch."""
        with self.lock:
            replayed, self.replay = self.replay, None
        if replayed is not None:
            self.replay_panel.ended()  # the live controls again
        self.request()
        with self.client.atomic():
            self.sync()
            if camera:
                self.fit_camera()

    def sync(self) -> None:
        """The panels' widgets that show the state (the scene, the window, the agents)."""
        self.edit.sync()
        self.scene_panel.sync()

    def select(self, agent_id: str | None) -> None:
        """Select ``agent_id`` (None: none): the agent picker, the fields, the highlight."""
        before, self.selected = self.selected, agent_id
        if agent_id is not None and self.edit.agent.value != agent_id:
            self.edit.agent.value = agent_id  # fires EditPanel.agent_changed
        else:
            self.edit.fill()
            if agent_id != before:
                self.draw_frame()  # its box turns yellow


__all__ = ["ClientView", "Redraw"]
