"""The viser web app behind ``maple-workbench serve``: edit a scene's agents, rerun the latent
rollout, compare planner setups side by side, replay recordings.

One :class:`ClientView` per browser tab, with its own :class:`~workbench.session.Session`,
GUI (:mod:`workbench.panels`) and scene handles (:mod:`workbench.scene_draw`), so tabs never
see each other's edits. Everything that turns scenes and traces into arrays lives in
:mod:`workbench.views`; the scene handles are made once and updated in place.

viser runs callbacks on a thread pool: a session is guarded by its lock, the drawn state and
the handles by the view's lock. A rerun is a pipeline of two threads per tab: the *compute*
worker coalesces bursts of requests (a drag, several fields) into one rollout of the latest
state and builds its arrays; the *send* thread assigns them to the handles and flushes. The
next rollout starts as soon as the previous arrays are built, while they are being sent; a
computed redraw that is not sent yet is replaced by a newer one (only the newest is drawn).
The buttons that change the state or do heavy work (load, generate, apply setups, export, ...)
run one at a time on the tab's :class:`~workbench.action_queue.ActionQueue`, bursts of the
same button coalesced, so one tab cannot flood the shared thread pool.

The server starts only on an address :func:`workbench.web_server.check_bind` accepts, and
refuses websockets from other web pages (:class:`workbench.web_server.OriginPolicy`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser

from maple.errors import MapleError, MapleInputError
from maple.scene.generator import generate_scene
from maple.scene.io import load_scene
from maple.scene.types import Scene
from workbench import views
from workbench.action_queue import ActionQueue
from workbench.actions import EditActions
from workbench.panels import DEFAULT_SCENE, GuiPanels, list_files, list_scene_files
from workbench.replay import MAP_COLORS, RecordingActions
from workbench.rerun.schema import BOX_HEIGHT
from workbench.sample_view import SampleView, sample_view
from workbench.scene_draw import SceneDrawer
from workbench.session import LoadedModel, Session
from workbench.web_server import OriginPolicy, check_bind, origin_checked_serve

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")
PLAY_INTERVAL_S = 0.5
FIRST_SCENE_MAX_BYTES = 2_000_000
"""The largest scene file the server loads at start (the first of ``--scenes``)."""
FIRST_SCENE_TRIES = 5
BUSY_NOTICE_S = 3.0
"""A tab told its queue is full is told again at most this often."""


def is_loopback(host: str) -> bool:
    return host in LOOPBACK or host.startswith("127.")


class WorkbenchApp:
    """The server: shared models and directories, one :class:`ClientView` per client.

    ``models`` name -> :class:`LoadedModel` (the first is the default setups' model);
    ``scenes_dir`` the scene browser's folder (also where edited scenes are saved);
    ``recordings_dir`` the recordings picker's folder (also where comparisons are exported);
    ``recording`` a recording to offer first; ``scene`` the first scene of every client (None:
    the first file of ``scenes_dir`` of at most :data:`FIRST_SCENE_MAX_BYTES`, else a
    generated one); ``allow_origins`` / ``allow_any_origin``: the web pages besides the
    served one that may connect (:class:`workbench.web_server.OriginPolicy`). The address is
    checked before viser starts (:func:`workbench.web_server.check_bind`).
    """

    def __init__(self, models: Mapping[str, LoadedModel], *, scenes_dir: str | Path,
                 recordings_dir: str | Path, recording: str | Path | None = None,
                 scene: Scene | None = None, host: str = "127.0.0.1", port: int = 8080,
                 verbose: bool = False, allow_origins: Sequence[str] = (),
                 allow_any_origin: bool = False):
        if not models:
            raise ValueError("the workbench needs at least one model")
        check_bind(host)  # viser hangs on an address it cannot bind
        self.origins = OriginPolicy.make(host, allow_origins, allow_any_origin)
        self.models = dict(models)
        self.scenes_dir = Path(scenes_dir).resolve()
        self.recordings_dir = Path(recordings_dir).resolve()
        for flag, folder in (("--scenes", self.scenes_dir), ("--recordings",
                                                            self.recordings_dir)):
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise MapleInputError(f"cannot use it as a folder: {err.strerror or err}",
                                      source=folder, field=flag) from None
        self.recording = None if recording is None else Path(recording).resolve()
        self.host, self.warning = host, None
        if not is_loopback(host):
            self.warning = (f"bound to {host}: the workbench is reachable from other machines "
                            "and anyone who reaches it can run the model and write scenes")
        self.first_scene = scene or self._initial_scene()
        self.lock = threading.Lock()
        self.clients: dict[int, ClientView] = {}
        self.connected = threading.Condition(self.lock)
        with origin_checked_serve(self.origins):
            self.server = viser.ViserServer(host=host, port=port, label="MAPLE workbench",
                                            verbose=verbose)
        self.port = self.server.get_port()
        if self.warning:  # said once the bind happened
            log.warning(self.warning)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _initial_scene(self) -> Scene:
        """The first scene file of the folder that loads and is small enough to load at
        start (a larger one is offered in the picker, loaded when picked), else a generated
        one; at most :data:`FIRST_SCENE_TRIES` files are tried."""
        for name in list_scene_files(self.scenes_dir)[:FIRST_SCENE_TRIES]:
            path = self.scenes_dir / name
            try:
                size = path.stat().st_size
                if size > FIRST_SCENE_MAX_BYTES:
                    log.warning("not loading %s at start (%d bytes); pick it in the page",
                                name, size)
                    continue
                return load_scene(path)
            except (MapleError, OSError) as err:
                log.warning("skipping %s: %s", name, err)
        return generate_scene(*DEFAULT_SCENE)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::", "") else self.host
        return f"http://{'[' + host + ']' if ':' in host else host}:{self.port}"

    @property
    def trained(self) -> bool:
        return any(m.trained for m in self.models.values())

    def _on_connect(self, client: viser.ClientHandle) -> None:
        view = ClientView(self, client)
        with self.lock:
            self.clients[client.client_id] = view
            self.connected.notify_all()
        view.start()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            view = self.clients.pop(client.client_id, None)
        if view is not None:
            view.stop()

    def wait_for_clients(self, n: int = 1, timeout: float = 30.0) -> list[ClientView]:
        """Blocks until ``n`` clients are connected and drawn once (tests, benchmarks)."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while len(self.clients) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{len(self.clients)} of {n} clients connected")
                self.connected.wait(left)
            views_ = list(self.clients.values())
        for v in views_:
            if not v.drawn.wait(max(0.0, deadline - time.monotonic())):
                raise TimeoutError("a client was not drawn in time")
        return views_

    def stop(self) -> None:
        with self.lock:
            views_ = list(self.clients.values())
        for v in views_:
            v.stop()
        self.server.stop()


@dataclass
class Redraw:
    """One computed redraw waiting for the send thread: the traces of one state and the
    arrays that show them. ``t_request`` is the ``perf_counter`` of the oldest request it
    serves; ``map_lines`` is None when the map need not be sent again (``map_key`` drawn)."""

    t_request: float
    t_computed: float
    rollout_ms: float
    arrays_ms: float
    scene: Scene
    t: int
    traces: dict[str, Any]
    views: dict[str, SampleView]
    offsets: np.ndarray
    box: tuple[float, float, float, float]
    map_key: tuple
    map_lines: dict[str, tuple[np.ndarray, np.ndarray]] | None
    titles: list[tuple[str, tuple[float, float, float]]]
    step: int
    selected: str | None
    frame: list[views.CopyDrawables]
    rows: list[dict[str, Any]]
    series: dict[str, Any] = field(default_factory=dict)


class ClientView(GuiPanels, EditActions, RecordingActions):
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
        self.wake = threading.Condition(threading.Lock())
        self.pending: float | None = None  # perf_counter of the oldest unserved request
        self.outbox_ready = threading.Condition(threading.Lock())
        self.outbox: Redraw | None = None  # computed, not sent yet (only the newest is kept)
        self.running = True
        self._computing = self._sending = False  # set under wake / outbox_ready
        self.drawn = threading.Event()
        self.latencies_ms: list[float] = []
        self.rerun_done = threading.Condition()  # notified after every redraw (benchmarks)
        self.timing: dict[str, float] = {}  # the last redraw's parts
        self.draws = 0
        self.computes = 0  # redraws computed by the worker (some replaced before sending)
        self.traces: dict[str, Any] = {}  # the drawn state (under self.lock)
        self.views: dict[str, SampleView] = {}
        self.offsets = np.zeros((1, 2))
        self.drawn_scene: Scene | None = None
        self.drawn_t = 0
        self.map_key: tuple | None = None
        self.drawer = SceneDrawer(client.scene, self._box_clicked)
        self._in_send = False  # the send thread is moving the step slider (under self.lock)
        self.selected: str | None = None
        self.gizmo = None
        self.replay: Any = None  # a recordings.TraceData being replayed, or None
        self.replay_data: Any = None
        self._busy_told = 0.0
        self.actions = ActionQueue(lambda fn: self.guarded(fn)(),
                                   name=f"actions-{client.client_id}")
        self._build_gui()
        self._sync_scene_widgets()
        self._set_camera()

    @property
    def box_sets(self) -> dict[int, Any]:
        """Copy k -> (ids, centres, yaws, sizes) of the boxes drawn (for picking)."""
        return self.drawer.box_sets

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        cid = self.client.client_id
        self.worker = threading.Thread(target=self._work, name=f"rerun-{cid}", daemon=True)
        self.sender = threading.Thread(target=self._send_loop, name=f"send-{cid}",
                                       daemon=True)
        self.worker.start()
        self.sender.start()
        threading.Thread(target=self._play_loop, daemon=True).start()
        self.request()

    def stop(self) -> None:
        self.running = False
        self.actions.stop()
        with self.wake:
            self.wake.notify_all()
        with self.outbox_ready:
            self.outbox_ready.notify_all()

    def request(self) -> None:
        """Ask for a rerun and redraw of the current state (coalesced with pending ones)."""
        with self.wake:
            if self.pending is None:
                self.pending = time.perf_counter()
            self.wake.notify_all()

    def _work(self) -> None:
        """The compute worker: the newest requested state's rollout and arrays, handed to
        the send thread; then on to the next request without waiting for the send."""
        while True:
            with self.wake:
                while self.running and self.pending is None:
                    self.wake.wait()
                if not self.running:
                    return
                t0, self.pending = self.pending, None
                self._computing = True
            try:
                job = self.compute(t0)
                if job is not None:
                    self._post(job)
                    self.computes += 1
            except MapleError as err:
                self.error(str(err))
            except Exception as err:  # a bug must not kill the worker: show it, log it
                log.exception("rerun failed")
                self.error(f"internal error: {err!r}")
            finally:
                self._computing = False

    def _post(self, job: Redraw) -> None:
        with self.outbox_ready:
            old = self.outbox
            if old is not None:  # not sent yet: the newer state replaces it
                job.t_request = min(job.t_request, old.t_request)
                if job.map_lines is None and old.map_key == job.map_key:
                    job.map_lines = old.map_lines
            self.outbox = job
            self.outbox_ready.notify_all()

    def _send_loop(self) -> None:
        while True:
            with self.outbox_ready:
                while self.running and self.outbox is None:
                    self.outbox_ready.wait()
                if not self.running:
                    return
                job, self.outbox = self.outbox, None
                self._sending = True
            try:
                self.send(job)
            except MapleError as err:
                self.error(str(err))
            except Exception as err:
                log.exception("redraw failed")
                self.error(f"internal error: {err!r}")
            finally:
                self._sending = False

    def idle(self) -> bool:
        """Nothing requested, being computed, waiting to be sent or being sent (tests,
        benchmarks: read it after the requests of interest were made)."""
        if not self.actions.idle():
            return False
        with self.wake:
            if self.pending is not None or self._computing:
                return False
        with self.outbox_ready:
            return self.outbox is None and not self._sending

    def _play_loop(self) -> None:
        while self.running:
            time.sleep(PLAY_INTERVAL_S)
            if self.running and self.play.value:
                s = self.step_slider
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

    def _set_camera(self) -> None:
        box = self.focus()
        x0, y0, x1, y1 = box
        n = len(self.session.setups)
        off = views.setup_offsets(n, views.box_extent(box))
        cx = (x0 + x1) / 2 + off[:, 0].mean()
        cy = (y0 + y1) / 2 + off[:, 1].mean()
        span = max(x1 - x0, y1 - y0) + float(np.ptp(off[:, 0]) + np.ptp(off[:, 1]))
        h = max(50.0, 0.62 * span)
        cam = self.client.camera
        cam.up_direction = (0.0, 0.0, 1.0)
        cam.position = (cx, cy - 1e-3 * h, h)  # straight down (a hair off the orbit pole)
        cam.look_at = (cx, cy, 0.0)

    # -- the redraw pipeline ---------------------------------------------------------------

    def _focus(self, scene: Scene, t: int) -> tuple[float, float, float, float]:
        cfg = self.session.sample_config
        return views.focus_box(scene, t, int(round(cfg.horizon * 10 / cfg.rate_hz)))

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
        offsets = views.setup_offsets(len(vs), views.box_extent(box))
        key = (id(scene.map), len(offsets), box, tuple(vs))
        map_lines = (None if key == self.map_key
                     else views.map_drawables(scene, box, offsets, MAP_COLORS))
        x0, _, _, y1 = box
        titles = [(f"{k + 1}: {name}", (float(x0 + o[0]), float(y1 + o[1] + 3), 0.0))
                  for k, (name, o) in enumerate(zip(vs, offsets, strict=True))]
        frames = min(v.num_frames for v in vs.values())
        step, selected = min(int(self.step_slider.value), frames - 1), self.selected
        frame = views.frame_drawables(list(vs.values()), offsets, step, scene, t, selected)
        rows = views.comparison_table(vs, reward_config=ses.reward_config)
        for r in rows:
            if not vs[r["setup"]].planner_names[1:]:
                r["planners_used"] = "log"
        series = views.comparison_series(vs)
        t2 = time.perf_counter()
        return Redraw(t_request=t_request, t_computed=t2, rollout_ms=1000 * (t1 - t0),
                      arrays_ms=1000 * (t2 - t1), scene=scene, t=t, traces=traces, views=vs,
                      offsets=offsets, box=box, map_key=key, map_lines=map_lines,
                      titles=titles, step=step, selected=selected, frame=frame, rows=rows,
                      series=series)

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
        self.drawn_scene, self.drawn_t = job.scene, job.t
        frames = min(v.num_frames for v in job.views.values())
        with self.client.atomic():
            if job.map_key != self.map_key:
                lines = job.map_lines
                if lines is None:  # drawn meanwhile by a replay: build it again
                    lines = views.map_drawables(job.scene, job.box, job.offsets, MAP_COLORS)
                self.drawer.draw_map(lines, job.titles)
                self.map_key = job.map_key
            self._in_send = True  # the slider's callback must not draw the frame twice
            try:
                self.step_slider.max = max(1, frames - 1)
                if self.step_slider.value > frames - 1:
                    self.step_slider.value = frames - 1
            finally:
                self._in_send = False
            d = int(self.step_slider.value)
            same = (job.step, job.selected) == (d, self.selected)
            self.drawer.draw_frame(job.frame if same else self._frame(d))
            self._show_agent()
            self.show_time()
            self._draw_table(job)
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
        assert self.drawn_scene is not None
        return views.frame_drawables(list(self.views.values()), self.offsets, step,
                                     self.drawn_scene, self.drawn_t, self.selected)

    def draw_frame(self) -> None:
        """Redraw the drawn state at the step slider's frame (its callback)."""
        with self.lock:
            if self._in_send:
                return
            if self.replay is not None:
                self.draw_replay()
                return
            if not self.views:
                return
            frame = self._frame(int(self.step_slider.value))
            with self.client.atomic():
                self.drawer.draw_frame(frame)
                self._show_agent()
                self.show_time()
        self.client.flush()

    def show_time(self) -> None:
        """The window start and the shown rollout step in steps and seconds, under the
        sliders ("window t = 35 (3.5 s) · rollout step 3 / 8 (+1.5 s)")."""
        t, dt = self.session.t, float(self.session.scene.meta.dt)
        text = f"window t = {t} ({t * dt:.1f} s)"
        view = next(iter(self.views.values()), None)
        if view is not None:
            d = int(self.step_slider.value)
            text += (f" · rollout step {d} / {max(int(self.step_slider.max), 0)} "
                     f"(+{d * view.dt:.1f} s)")
        self.time_md.content = text

    def _show_agent(self) -> None:
        sel = self.selected
        if sel is not None and sel in self.session.scene.agents.ids:
            self.agent_md.content = self._agent_text(sel)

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

    def _draw_table(self, job: Redraw) -> None:
        text = views.table_markdown(job.rows)
        lat = (f" Last rerun {self.latencies_ms[-1]:.0f} ms." if self.latencies_ms else "")
        self.table_md.content = (f"**Comparison** (window t = {job.t}; "
                                 f"edits: {len(self.session.history.edits)}; "
                                 f"rerun #{self.draws + 1}).{lat}\n\n{text}")
        self.plots.update(job.series)

__all__ = ["ClientView", "WorkbenchApp", "is_loopback", "list_files"]
