"""The viser web app behind ``maple-workbench serve``: edit a scene's agents, rerun the latent
rollout, compare planner setups side by side, replay recordings.

One :class:`ClientView` per browser tab, with its own :class:`~workbench.session.Session`,
GUI and scene handles (``client.gui`` / ``client.scene``), so tabs never see each other's edits.
Everything that turns scenes and traces into arrays lives in :mod:`workbench.views`; this module
only hands those arrays to viser. viser runs callbacks on a thread pool: a session is guarded
by its lock, and reruns go through one worker thread per client that coalesces bursts of
requests (a drag, several fields) into one rollout of the latest state.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from maple.errors import MapleError, MapleInputError
from maple.scene.generator import generate_scene, list_scenario_types
from maple.scene.io import load_scene
from maple.scene.types import YAW, AgentType, Behavior, Role, Scene
from workbench import edits as E
from workbench import views
from workbench.edits import SCENE_SUFFIXES, safe_path, save_scene_json
from workbench.rerun_log import BOX_HEIGHT, ROLE_COLORS, ROLES, sample_view
from workbench.session import (
    BACKGROUND_CHOICES,
    EGO_CHOICES,
    MAX_SETUPS,
    LoadedModel,
    Session,
    Setup,
    default_setups,
    reactive_choices,
)

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")
DEFAULT_SCENE = ("HighwayCutIn", 0)
SETUP_RGB = [(230, 60, 60), (31, 119, 180), (44, 160, 44), (148, 103, 189)]
MAP_STYLE = {"centerlines": ((200, 200, 200), 0.08), "boundaries": ((120, 120, 120), 0.12),
             "road_edges": ((60, 60, 60), 0.2), "crosswalks": ((240, 200, 60), 0.15),
             "stop_lines": ((230, 40, 40), 0.3)}
PLAY_INTERVAL_S = 0.5
UNIT_BOX_VERTICES = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5)
                              for z in (-0.5, 0.5)], dtype=np.float32)
UNIT_BOX_FACES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                           [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]],
                          dtype=np.uint32)


def is_loopback(host: str) -> bool:
    return host in LOOPBACK or host.startswith("127.")


def list_files(root: Path | None, suffixes: tuple[str, ...]) -> list[str]:
    """Files under ``root`` (two levels deep) ending with ``suffixes``, relative, sorted."""
    if root is None or not root.is_dir():
        return []
    out = []
    for pattern in ("*", "*/*"):
        out += [p for p in root.glob(pattern) if p.is_file() and p.name.endswith(suffixes)
                and not p.name.startswith(".")]
    return sorted(str(p.relative_to(root)) for p in out)


def _quat(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _yaw_of(wxyz: Any) -> float:
    w, x, y, z = (float(v) for v in wxyz)
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class WorkbenchApp:
    """The server: shared models and directories, one :class:`ClientView` per client.

    ``models`` name -> :class:`LoadedModel` (the first is the default setups' model);
    ``scenes_dir`` the scene browser's folder (also where edited scenes are saved);
    ``recordings_dir`` the recordings picker's folder (also where comparisons are exported);
    ``recording`` a recording to offer first; ``scene`` the first scene of every client (None:
    the first file of ``scenes_dir``, else a generated one).
    """

    def __init__(self, models: Mapping[str, LoadedModel], *, scenes_dir: str | Path,
                 recordings_dir: str | Path, recording: str | Path | None = None,
                 scene: Scene | None = None, host: str = "127.0.0.1", port: int = 8080,
                 verbose: bool = False):
        if not models:
            raise ValueError("the workbench needs at least one model")
        self.models = dict(models)
        self.scenes_dir = Path(scenes_dir).resolve()
        self.recordings_dir = Path(recordings_dir).resolve()
        self.scenes_dir.mkdir(parents=True, exist_ok=True)
        self.recordings_dir.mkdir(parents=True, exist_ok=True)
        self.recording = None if recording is None else Path(recording).resolve()
        self.host, self.warning = host, None
        if not is_loopback(host):
            self.warning = (f"bound to {host}: the workbench is reachable from other machines "
                            "and anyone who reaches it can run the model and write scenes")
            log.warning(self.warning)
        self.first_scene = scene or self._initial_scene()
        self.lock = threading.Lock()
        self.clients: dict[int, ClientView] = {}
        self.connected = threading.Condition(self.lock)
        self.server = viser.ViserServer(host=host, port=port, label="MAPLE workbench",
                                        verbose=verbose)
        self.port = self.server.get_port()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _initial_scene(self) -> Scene:
        for name in list_files(self.scenes_dir, SCENE_SUFFIXES):
            try:
                return load_scene(self.scenes_dir / name)
            except MapleError as err:
                log.warning("skipping %s: %s", name, err)
        return generate_scene(*DEFAULT_SCENE)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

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


class ClientView:
    """One browser tab: a session, its GUI, its scene handles and its rerun worker."""

    def __init__(self, app: WorkbenchApp, client: viser.ClientHandle):
        self.app, self.client = app, client
        self.session = Session(app.models, app.first_scene)
        self.lock = threading.RLock()  # the handles and the drawn state
        self.wake = threading.Condition(threading.Lock())
        self.pending: float | None = None  # perf_counter of the oldest unserved request
        self.running = True
        self.drawn = threading.Event()
        self.latencies_ms: list[float] = []
        self.rerun_done = threading.Condition()  # notified after every rerun (benchmarks)
        self.timing: dict[str, float] = {}  # the last rerun's parts
        self.draws = 0
        self.traces: dict[str, Any] = {}
        self.views: dict[str, Any] = {}
        self.offsets = np.zeros((1, 2))
        self.box_handles: dict[int, Any] = {}  # copy k -> its batched boxes
        self.box_sets: dict[int, tuple] = {}  # copy k -> (ids, centres, yaws, sizes) drawn
        self.labels: dict[tuple[int, int], Any] = {}
        self.label_text: dict[tuple[int, int], str | None] = {}
        self.setup_labels: list[Any] = []
        self.map_key: tuple | None = None
        self.selected: str | None = None
        self.gizmo = None
        self.replay: Any = None  # a recordings.TraceData being replayed, or None
        self.replay_data: Any = None
        self._build_gui()
        self._sync_scene_widgets()
        self._set_camera()

    # -- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        self.worker = threading.Thread(target=self._work, name=f"rerun-{self.client.client_id}",
                                       daemon=True)
        self.worker.start()
        threading.Thread(target=self._play_loop, daemon=True).start()
        self.request()

    def stop(self) -> None:
        self.running = False
        with self.wake:
            self.wake.notify_all()

    def request(self) -> None:
        """Ask for a rerun and redraw of the current state (coalesced with pending ones)."""
        with self.wake:
            if self.pending is None:
                self.pending = time.perf_counter()
            self.wake.notify_all()

    def _work(self) -> None:
        while True:
            with self.wake:
                while self.running and self.pending is None:
                    self.wake.wait()
                if not self.running:
                    return
                t0, self.pending = self.pending, None
            try:
                self.rerun()
                with self.rerun_done:
                    self.latencies_ms.append(1000 * (time.perf_counter() - t0))
                    self.rerun_done.notify_all()
                self.drawn.set()
            except MapleError as err:
                self.error(str(err))
            except Exception as err:  # a bug must not kill the worker: show it, log it
                log.exception("rerun failed")
                self.error(f"internal error: {err!r}")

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

    # -- GUI -------------------------------------------------------------------------------

    def _model_note(self) -> str:
        parts = []
        for m in self.app.models.values():
            parts.append(f"`{m.name}`: " + ("trained, " + m.source if m.trained else
                                            "**untrained model (random weights)**"))
        note = "Models: " + "; ".join(parts)
        if not self.app.trained:
            note += (" - no `--checkpoint` given: rollouts come from an untrained model; the "
                     "`expert` setup replays the scene's logged (expert) tracks.")
        if self.app.warning:
            note += f"\n\n**Warning:** {self.app.warning}"
        return note

    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(control_width="large")
        self.model_md = gui.add_markdown(self._model_note())
        self.status = gui.add_markdown("Starting...")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Scene"):
            self.scene_md = gui.add_markdown("")
            self.scene_file = gui.add_dropdown(
                "Scene file", ["(none)", *list_files(self.app.scenes_dir, SCENE_SUFFIXES)])
            gui.add_button("Load scene").on_click(self.guarded(self.load_file))
            self.gen_type = gui.add_dropdown("Scenario type", list_scenario_types(),
                                             initial_value=DEFAULT_SCENE[0])
            self.gen_seed = gui.add_number("Seed", 0, min=0, step=1)
            gui.add_button("Generate").on_click(self.guarded(self.generate))
            self.window = gui.add_slider("Window start", 0, 1, 1, 0)
            self.window.on_update(self.guarded(self._window_changed))
            self.step_slider = gui.add_slider("Rollout step", 0, 1, 1, 0)
            self.step_slider.on_update(self.guarded(self.draw_frame))
            self.play = gui.add_checkbox("Play", False)
        with tabs.add_tab("Edit"):
            self.agent = gui.add_dropdown("Agent", ["(none)"])
            self.agent.on_update(self.guarded(self._agent_changed))
            self.agent_md = gui.add_markdown("Click an agent's box or pick it above.")
            self.f_x = gui.add_number("x (m)", 0.0, step=0.1)
            self.f_y = gui.add_number("y (m)", 0.0, step=0.1)
            self.f_yaw = gui.add_number("heading (deg)", 0.0, step=1.0)
            self.f_speed = gui.add_number("speed (m/s)", 0.0, step=0.5)
            self.f_type = gui.add_dropdown("type", [t.name for t in AgentType])
            self.f_length = gui.add_number("length (m)", 4.5, step=0.1)
            self.f_width = gui.add_number("width (m)", 2.0, step=0.1)
            self.f_role = gui.add_dropdown("role", [r.name for r in Role])
            self.f_behavior = gui.add_dropdown("behavior", [b.name for b in Behavior])
            self.f_planner = gui.add_dropdown("planner", ["by behavior"])
            gui.add_button("Apply edits").on_click(self.guarded(self.apply_fields))
            gui.add_button("Delete agent", color="red").on_click(self.guarded(self.delete))
            with gui.add_folder("Add an agent", expand_by_default=False):
                self.add_lane = gui.add_number("lane id", 0, step=1)
                self.add_arc = gui.add_number("arc length (m)", 0.0, min=0.0, step=1.0)
                self.add_speed = gui.add_number("speed (m/s) ", 5.0, step=0.5)
                gui.add_button("Add on lane").on_click(self.guarded(self.add_agent))
            gui.add_button("Undo").on_click(self.guarded(self.undo))
            gui.add_button("Reset to original").on_click(self.guarded(self.reset))
            self.save_name = gui.add_text("Save as", "edited.json")
            gui.add_button("Save scene JSON").on_click(self.guarded(self.save))
        self.compare_tab = tabs.add_tab("Compare")
        with self.compare_tab:
            self.n_setups = gui.add_slider("Setups", 1, MAX_SETUPS, 1, 2)
            self.setup_fields = []
            sources = ["expert", *self.app.models]
            nplan = max(m.num_planners for m in self.app.models.values())
            initial = default_setups(self.app.models)
            for i in range(MAX_SETUPS):
                s = initial[i] if i < len(initial) else Setup(
                    f"setup{i + 1}", model=next(iter(self.app.models)),
                    reactive=f"planner={i}")
                with gui.add_folder(f"Setup {i + 1}", expand_by_default=i < 2) as folder:
                    f = {"folder": folder,
                         "name": gui.add_text("name", s.name),
                         "source": gui.add_dropdown("model", sources, initial_value=s.model),
                         "ego": gui.add_dropdown("ego planner", list(EGO_CHOICES),
                                                 initial_value=s.ego),
                         "reactive": gui.add_dropdown("reactive", reactive_choices(nplan),
                                                      initial_value=s.reactive),
                         "background": gui.add_dropdown("background", list(BACKGROUND_CHOICES),
                                                        initial_value=s.background)}
                self.setup_fields.append(f)
            gui.add_button("Apply setups").on_click(self.guarded(self.apply_setups))
            self.n_setups.on_update(lambda _e: self._show_setups())
            self._show_setups()
            self.table_md = gui.add_markdown("")
            self.plots: list[Any] = []
        with tabs.add_tab("Recordings"):
            recs = list_files(self.app.recordings_dir, (".rrd",))
            if self.app.recording is not None:
                recs = [str(self.app.recording), *recs]
            self.rec_file = gui.add_dropdown("Recording", recs or ["(none)"])
            gui.add_button("Open recording").on_click(self.guarded(self.open_recording))
            self.rec_trace = gui.add_dropdown("Trace", ["(none)"])
            self.rec_trace.on_update(self.guarded(self._replay_trace))
            gui.add_button("Back to live scene").on_click(self.guarded(self.leave_replay))
            self.rec_md = gui.add_markdown("")
            self.export_name = gui.add_text("Export as", "comparison.rrd")
            gui.add_button("Export comparison (.rrd)").on_click(self.guarded(self.export))

    def _show_setups(self) -> None:
        for i, f in enumerate(self.setup_fields):
            f["folder"].visible = i < int(self.n_setups.value)

    def focus(self) -> tuple[float, float, float, float]:
        """The drawn part of the map: around the ego's logged path over the window."""
        sc, cfg = self.session.scene, self.session.sample_config
        steps = int(round(cfg.horizon * 10 / cfg.rate_hz))
        return views.focus_box(sc, self.session.t, steps)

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

    # -- actions (GUI callbacks) -----------------------------------------------------------

    def _changed(self, camera: bool = False) -> None:
        with self.lock:
            self.replay = None
        self._sync_scene_widgets()
        if camera:
            self._set_camera()
        self.request()

    def load_file(self) -> None:
        name = self.scene_file.value
        if name == "(none)":
            raise MapleInputError("pick a scene file first", field="scene file")
        path = safe_path(name, self.app.scenes_dir)
        self.session.load(load_scene(path))
        self.selected = None
        self.info(f"loaded `{name}`")
        self._changed(camera=True)

    def generate(self) -> None:
        kind, seed = self.gen_type.value, self.gen_seed.value
        if not (isinstance(seed, int | float) and math.isfinite(seed) and seed >= 0
                and float(seed).is_integer()):
            raise MapleInputError(f"the seed must be a non-negative integer, got {seed!r}",
                                  field="seed")
        self.session.load(generate_scene(kind, int(seed)))
        self.selected = None
        self.info(f"generated `{kind}` seed {int(seed)}")
        self._changed(camera=True)

    def _window_changed(self) -> None:
        wins = self.session.windows()
        i = int(np.clip(self.window.value, 0, len(wins) - 1))
        if wins[i] != self.session.t:
            self.session.set_t(wins[i])
            self._changed()

    def apply_edit(self, edit: E.Edit) -> None:
        """Apply one edit (raises :class:`MapleInputError`: nothing changes) and rerun."""
        self.session.apply(edit)
        self.info(f"applied {type(edit).__name__} to `{getattr(edit, 'agent_id', None)}`")
        self._changed()

    def apply_edits(self, edit_list: list[E.Edit]) -> None:
        """Several edits as one step: all or none (the applied ones are undone on an error)."""
        done = 0
        try:
            for e in edit_list:
                self.session.apply(e)
                done += 1
        except MapleError:
            for _ in range(done):
                self.session.undo()
            raise
        if edit_list:
            names = ", ".join(type(e).__name__ for e in edit_list)
            self.info(f"applied {names} to `{self.selected}`")
            self._changed()
        else:
            self.info("nothing changed")

    def _selected_index(self) -> int:
        sc = self.session.scene
        if self.selected is None or self.selected not in sc.agents.ids:
            raise MapleInputError("select an agent first (click its box or pick it in Agent)",
                                  field="agent")
        return sc.agents.ids.index(self.selected)

    def field_edits(self) -> list[E.Edit]:
        """The edits that the Edit tab's fields ask for (only the fields that differ)."""
        sc = self.session.scene
        i = self._selected_index()
        aid, ag, t = self.selected, sc.agents, self.session.t
        out: list[E.Edit] = []
        x, y = float(self.f_x.value), float(self.f_y.value)
        yaw = math.radians(float(self.f_yaw.value))
        st = ag.states[i, t]
        if (abs(x - st[0]) > 1e-3 or abs(y - st[1]) > 1e-3
                or abs(math.remainder(yaw - st[YAW], 2 * math.pi)) > 1e-3):
            out.append(self._move_to(i, x, y, yaw))
        speed = float(self.f_speed.value)
        if abs(speed - float(st[3])) > 1e-3 or not math.isfinite(speed):
            out.append(E.SetSpeed(aid, speed=speed))
        if AgentType[self.f_type.value] != ag.types[i]:
            out.append(E.SetType(aid, AgentType[self.f_type.value]))
        ln, wd = float(self.f_length.value), float(self.f_width.value)
        if (abs(ln - ag.length[i]) > 1e-4 or abs(wd - ag.width[i]) > 1e-4
                or not (math.isfinite(ln) and math.isfinite(wd))):
            out.append(E.SetSize(aid, ln, wd))
        if Role[self.f_role.value] != ag.role[i]:
            out.append(E.SetRole(aid, Role[self.f_role.value]))
        if Behavior[self.f_behavior.value] != ag.behavior[i]:
            out.append(E.SetBehavior(aid, Behavior[self.f_behavior.value]))
        p = self.f_planner.value
        pool = -1 if p == "by behavior" else int(p.rsplit("_", 1)[1])
        current = -1 if ag.planner[i] < 0 else int(ag.planner[i]) + 1
        if pool != current:
            out.append(E.SetPlanner(aid, pool))
        return out

    def _move_to(self, i: int, x: float, y: float, yaw: float) -> E.MoveAgent:
        """The MoveAgent that puts agent ``i``'s pose at the window start at (x, y, yaw): the
        edit is expressed on the reference (first valid) step, moved rigidly alongside."""
        ag, t = self.session.scene.agents, self.session.t
        ref = int(np.argmax(ag.valid[i]))
        px, py, pyaw = ag.states[i, t, :3]
        rx, ry, ryaw = ag.states[i, ref, :3]
        dyaw = yaw - pyaw
        c, s = math.cos(dyaw), math.sin(dyaw)
        vx, vy = rx - px, ry - py
        return E.MoveAgent(self.selected, x + c * vx - s * vy, y + s * vx + c * vy, ryaw + dyaw)

    def apply_fields(self) -> None:
        self.apply_edits(self.field_edits())

    def delete(self) -> None:
        self._selected_index()
        aid = self.selected
        self.session.apply(E.DeleteAgent(aid))
        self.selected = None
        self.info(f"deleted `{aid}`")
        self._changed()

    def add_agent(self) -> None:
        lane, arc, v = self.add_lane.value, self.add_arc.value, self.add_speed.value
        if not (isinstance(lane, int | float) and float(lane).is_integer()):
            raise MapleInputError(f"lane id must be an integer, got {lane!r}", field="lane id")
        scene = self.session.apply(E.AddAgent(int(lane), float(arc), speed=float(v)))
        self.selected = scene.agents.ids[-1]
        self.info(f"added `{self.selected}` on lane {int(lane)}")
        self._changed()

    def undo(self) -> None:
        if not self.session.history.can_undo:
            self.info("nothing to undo")
            return
        self.session.undo()
        self.info("undone")
        self._changed()

    def reset(self) -> None:
        self.session.reset()
        self.info("reset to the original scene")
        self._changed()

    def save(self) -> None:
        path = save_scene_json(self.session.scene, self.save_name.value, self.app.scenes_dir)
        rel = path.relative_to(self.app.scenes_dir)
        self.scene_file.options = ["(none)", *list_files(self.app.scenes_dir, SCENE_SUFFIXES)]
        self.info(f"saved `{rel}` in the scenes folder")

    def read_setups(self) -> list[Setup]:
        out = []
        for f in self.setup_fields[: int(self.n_setups.value)]:
            src = f["source"].value
            out.append(Setup(str(f["name"].value).strip(),
                             source="expert" if src == "expert" else "model",
                             model="" if src == "expert" else src, ego=f["ego"].value,
                             reactive=f["reactive"].value, background=f["background"].value))
        return out

    def apply_setups(self) -> None:
        self.session.set_setups(self.read_setups())
        self.info("setups: " + ", ".join(s.name for s in self.session.setups))
        self._changed(camera=True)

    # -- recordings ------------------------------------------------------------------------

    def _recording_path(self, name: str) -> Path:
        if self.app.recording is not None and name == str(self.app.recording):
            return self.app.recording
        return safe_path(name, self.app.recordings_dir, (".rrd",))

    def open_recording(self) -> None:
        from workbench.recordings import read_recording

        name = self.rec_file.value
        if name == "(none)":
            raise MapleInputError("no recording to open (none in the recordings folder)",
                                  field="recording")
        data = read_recording(self._recording_path(name))
        if not data.traces:
            raise MapleInputError("the recording holds no rollout trace", source=name)
        self.replay_data = data
        keys = [f"{i}: {t.prefix or 'trace'} @ step {t.train_step} ({t.scene})"
                for i, t in enumerate(data.traces)]
        self.rec_trace.options = keys
        self.rec_trace.value = keys[0]
        self._replay_trace()

    def _replay_trace(self) -> None:
        if self.replay_data is None or self.rec_trace.value == "(none)":
            return
        td = self.replay_data.traces[int(self.rec_trace.value.split(":", 1)[0])]
        with self.lock:
            self.replay = td
            self.map_key = None
        self.rec_md.content = (f"Replaying `{self.replay_data.path.name}`: trace `{td.key}` of "
                               f"scene `{td.scene}`, {td.group_size} group member(s), "
                               f"{td.num_frames} frames.")
        self.step_slider.max = max(1, td.num_frames - 1)
        self.step_slider.value = 0
        self.draw_replay()

    def leave_replay(self) -> None:
        with self.lock:
            self.replay = None
            self.map_key = None
        self.rec_md.content = ""
        self._changed(camera=True)

    def export(self) -> None:
        from workbench.rerun_log import RolloutLogger

        path = safe_path(self.export_name.value, self.app.recordings_dir, (".rrd",))
        traces = self.session.run()
        tmp = path.with_name(path.name + ".partial.rrd")
        try:
            with RolloutLogger(tmp) as rl:
                rl.log_map(self.session.scene)
                for name, tr in traces.items():
                    rl.log_trace(tr, train_step=0, prefix=_prefix(name))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        self.rec_file.options = [*([str(self.app.recording)] if self.app.recording else []),
                                 *list_files(self.app.recordings_dir, (".rrd",))]
        self.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
        self.info(f"exported `{path.name}` to the recordings folder")

    # -- selection -------------------------------------------------------------------------

    def select(self, agent_id: str | None) -> None:
        self.selected = agent_id
        if agent_id is not None and self.agent.value != agent_id:
            self.agent.value = agent_id  # fires _agent_changed
        else:
            self._fill_fields()

    def _agent_changed(self) -> None:
        v = self.agent.value
        self.selected = None if v == "(none)" else v
        self._fill_fields()

    def _fill_fields(self) -> None:
        sc = self.session.scene
        with self.lock:
            if self.selected is None or self.selected not in sc.agents.ids:
                self.agent_md.content = "Click an agent's box or pick it above."
                if self.gizmo is not None:
                    self.gizmo.visible = False
                return
            i = sc.agents.ids.index(self.selected)
            ag, t = sc.agents, self.session.t
            st = ag.states[i, t]
            self.f_x.value, self.f_y.value = round(float(st[0]), 3), round(float(st[1]), 3)
            self.f_yaw.value = round(math.degrees(float(st[YAW])), 2)
            self.f_speed.value = round(float(st[3]), 3)
            self.f_type.value = AgentType(int(ag.types[i])).name
            self.f_length.value = round(float(ag.length[i]), 3)
            self.f_width.value = round(float(ag.width[i]), 3)
            self.f_role.value = Role(int(ag.role[i])).name
            self.f_behavior.value = Behavior(int(ag.behavior[i])).name
            p = int(ag.planner[i])
            self.f_planner.value = "by behavior" if p < 0 else f"planner_{p + 1}"
            self.agent_md.content = self._agent_text(self.selected)
            self._place_gizmo(float(st[0]), float(st[1]), float(st[YAW]), bool(ag.valid[i, t]))

    def _agent_text(self, agent_id: str) -> str:
        """id, type, role, planner, speed and TTC of ``agent_id`` at the current rollout
        frame, per setup."""
        sc = self.session.scene
        i = sc.agents.ids.index(agent_id)
        lines = [f"**{agent_id}** ({AgentType(int(sc.agents.types[i])).name.lower()}, "
                 f"{'ego' if i == sc.ego_index else Role(int(sc.agents.role[i])).name.lower()}"
                 " override)" if i != sc.ego_index else f"**{agent_id}** (ego)"]
        d = int(self.step_slider.value)
        for name, v in self.views.items():
            if agent_id not in v.agent_ids:
                lines.append(f"- {name}: not in the window")
                continue
            a = v.agent_ids.index(agent_id)
            k = min(d, v.num_frames - 1)
            if not v.valid[0, k, a]:
                lines.append(f"- {name}: not valid at step {d}")
                continue
            role = ROLES[int(v.roles[a])]
            plan = (v.planner_names[int(v.planner[0, a])] if a < v.num_controlled
                    and v.planner[0, a] >= 0 else ("log" if a < v.num_controlled else
                                                   "motion head"))
            if k > 0:
                speed = float(np.linalg.norm(v.positions[0, k, a] - v.positions[0, k - 1, a])
                              / v.dt)
            else:
                speed = float(sc.agents.states[i, self.session.t, 3])
            ttc = float(v.ttc[0, k, a])
            lines.append(f"- {name}: {role}, planner `{plan}`, speed {speed:.1f} m/s, TTC "
                         + ("none" if not math.isfinite(ttc) else f"{ttc:.1f} s")
                         + (" - **collision**" if v.collision[0, k, a] else ""))
        return "\n".join(lines)

    def _place_gizmo(self, x: float, y: float, yaw: float, visible: bool) -> None:
        if self.gizmo is None:
            self.gizmo = self.client.scene.add_transform_controls(
                "/gizmo", scale=4.0, active_axes=(True, True, False), disable_sliders=True,
                depth_test=False)
            self.gizmo.on_update(lambda ev: self.guarded(self._gizmo_moved)()
                                 if ev.phase == "end" else None)
        self.gizmo.position = (x, y, 0.8)
        self.gizmo.wxyz = _quat(yaw)
        self.gizmo.visible = visible and self.replay is None

    def _gizmo_moved(self) -> None:
        i = self._selected_index()
        x, y, _ = (float(v) for v in self.gizmo.position)
        edit = self._move_to(i, x, y, _yaw_of(self.gizmo.wxyz))
        try:
            self.apply_edit(edit)
        except MapleError:
            self._fill_fields()  # the gizmo goes back to where the agent is
            raise

    # -- drawing ---------------------------------------------------------------------------

    def _sync_scene_widgets(self) -> None:
        sc = self.session.scene
        ids = list(sc.agents.ids)
        self.agent.options = ["(none)", *ids]
        if self.selected not in ids:
            self.selected = None
        self.agent.value = self.selected or "(none)"
        wins = self.session.windows()
        self.window.max = max(1, len(wins) - 1)
        self.window.value = wins.index(self.session.t)
        nplan = max(m.num_planners for m in self.app.models.values())
        self.f_planner.options = ["by behavior", *(f"planner_{k}" for k in range(1, nplan + 1))]
        m = sc.meta
        self.scene_md.content = (
            f"**{m.scene_id}** ({m.scenario_type or m.source}): {sc.agents.num_agents} agents, "
            f"{len(sc.map.lanes)} lanes, {sc.num_steps} steps; window t = {self.session.t}; "
            f"{len(self.session.history.edits)} edit(s).")

    def rerun(self) -> None:
        """Roll out the current state under every setup and redraw everything."""
        t0 = time.perf_counter()
        traces = self.session.run()
        t1 = time.perf_counter()
        with self.lock:
            if self.replay is not None or not self.running:  # replaying, or the tab closed
                return
            self.traces = traces
            self.views = {n: sample_view(tr) for n, tr in traces.items()}
            n = len(self.views)
            box = self.focus()
            self.offsets = views.setup_offsets(n, views.box_extent(box))
            frames = min(v.num_frames for v in self.views.values())
            with self.client.atomic():
                self._draw_map(self.session.scene, box)
                self.step_slider.max = max(1, frames - 1)
                if self.step_slider.value > frames - 1:
                    self.step_slider.value = frames - 1
                self._draw_frame_locked()
                self._draw_table()
            self.draws += 1
            self.timing = {"rollout_ms": 1000 * (t1 - t0),
                           "draw_ms": 1000 * (time.perf_counter() - t1)}
            if self.status.content == "Starting...":
                self.status.content = "Ready: click an agent, edit it in the Edit tab."
        self.client.flush()

    def _draw_map(self, scene: Scene, box: tuple[float, float, float, float]) -> None:
        key = (id(scene.map), len(self.offsets), box, tuple(self.views))
        if key == self.map_key:
            return
        self.map_key = key
        arrays = views.map_arrays(scene)
        for kind, (rgb, width) in MAP_STYLE.items():
            segs, cols = views.strips_to_segments(views.clip_strips(arrays[kind], box), rgb)
            allsegs = np.concatenate([segs + np.r_[o, 0.0].astype(np.float32)
                                      for o in self.offsets]) if len(segs) else segs
            allcols = np.concatenate([cols] * len(self.offsets)) if len(cols) else cols
            if len(allsegs):
                self.client.scene.add_line_segments(f"/map/{kind}", allsegs, allcols,
                                                    thickness=width)
            else:
                self.client.scene.add_line_segments(f"/map/{kind}", np.zeros((1, 2, 3)),
                                                    rgb, visible=False)
        for lab in self.setup_labels:
            lab.remove()
        self.setup_labels = []
        x0, _, _, y1 = box
        for k, (name, o) in enumerate(zip(self.views, self.offsets, strict=True)):
            self.setup_labels.append(self.client.scene.add_label(
                f"/setup_label/{k}", f"{k + 1}: {name}", position=(x0 + o[0], y1 + o[1] + 3, 0),
                font_screen_scale=1.6))

    def draw_frame(self) -> None:
        with self.lock:
            if self.replay is not None:
                self.draw_replay()
                return
            if not self.views:
                return
            with self.client.atomic():
                self._draw_frame_locked()

    def _draw_frame_locked(self) -> None:
        d = int(self.step_slider.value)
        scene = self.session.scene
        used: set[tuple[int, int]] = set()
        for k, v in enumerate(self.views.values()):
            off = np.r_[self.offsets[k], 0.0]
            boxes = views.agent_boxes(v, d)
            rgb = boxes["rgb"].copy()
            rgb[boxes["collision"]] = (255, 0, 255)
            rgb[[i == self.selected for i in boxes["ids"]]] = (255, 200, 0)
            centers = boxes["centers"] + off.astype(np.float32)
            self._boxes(k, boxes["ids"], centers, boxes["yaws"], boxes["sizes"], rgb)
            for j, slot in enumerate(boxes["slots"]):
                if slot < v.num_controlled:
                    used.add((k, int(slot)))
                    self._label((k, int(slot)), boxes["labels"][j], centers[j] + (0, 0, 1.5))
            segs = views.trajectory_segments(v, d)
            for kind in ("plans", "motion", "driven"):
                s, c = segs[kind]
                name_ = f"/traj/{k}/{kind}"
                if len(s):
                    self.client.scene.add_line_segments(
                        name_, s + off.astype(np.float32), c,
                        thickness=0.25 if kind == "plans" else 0.12)
                else:
                    self.client.scene.add_line_segments(name_, np.zeros((1, 2, 3)),
                                                        (0, 0, 0), visible=False)
            step = int(self.session.t + d * round(v.dt / scene.meta.dt))
            lp, lc = views.light_colors(scene, step)
            if len(lp):
                self.client.scene.add_point_cloud(f"/lights/{k}", lp + off.astype(np.float32),
                                                  lc, point_size=2.0, point_shape="circle")
        self._hide_unused(len(self.views), used)
        if self.selected is not None and self.selected in scene.agents.ids:
            self.agent_md.content = self._agent_text(self.selected)

    def _hide_unused(self, n_sets: int, labels_used: set[tuple[int, int]]) -> None:
        for k in [k for k in self.box_sets if k >= n_sets]:
            self.box_handles.pop(k).remove()
            self.box_sets.pop(k)
        for key, h in self.labels.items():
            if key not in labels_used and self.label_text.get(key) is not None:
                h.visible = False
                self.label_text[key] = None

    def _boxes(self, k: int, ids: list[str], centers: np.ndarray, yaws: np.ndarray,
               sizes: np.ndarray, rgb: np.ndarray) -> None:
        """The agents of copy ``k`` as one batched mesh of unit boxes (one message)."""
        old = self.box_handles.pop(k, None)
        if old is not None:
            old.remove()
        self.box_sets[k] = (list(ids), centers[:, :2].astype(np.float64), yaws.astype(
            np.float64), sizes[:, :2].astype(np.float64))
        if not len(ids):
            return
        wxyz = np.stack([np.cos(yaws / 2), np.zeros_like(yaws), np.zeros_like(yaws),
                         np.sin(yaws / 2)], 1).astype(np.float32)
        h = self.client.scene.add_batched_meshes_simple(
            f"/agents/{k}", UNIT_BOX_VERTICES, UNIT_BOX_FACES, batched_wxyzs=wxyz,
            batched_positions=centers.astype(np.float32), batched_scales=sizes.astype(
                np.float32), batched_colors=rgb.astype(np.uint8), lod="off", flat_shading=True,
            side="double", cast_shadow=False, receive_shadow=False)
        h.on_click(lambda ev, k=k: self.guarded(lambda: self._clicked(k, ev))())
        self.box_handles[k] = h

    def _label(self, key: tuple[int, int], text: str, pos: np.ndarray) -> None:
        h = self.labels.get(key)
        if h is None:
            h = self.client.scene.add_label(f"/labels/{key[0]}/{key[1]}", text,
                                            font_screen_scale=0.7, anchor="bottom-center")
            self.labels[key] = h
        if self.label_text.get(key) != text:
            h.text = text
            if self.label_text.get(key) is None:
                h.visible = True
            self.label_text[key] = text
        h.position = tuple(float(x) for x in pos)

    def _clicked(self, k: int, event: Any) -> None:
        """A click on copy ``k``'s boxes: the ray meets the boxes' mid-height plane; the agent
        whose footprint holds that point (else the nearest within 2 m) is selected."""
        if k not in self.box_sets:
            return
        o, r = np.asarray(event.ray_origin), np.asarray(event.ray_direction)
        if abs(r[2]) < 1e-9:
            return
        hit = o + r * ((BOX_HEIGHT / 2 - o[2]) / r[2])
        ids, centers, yaws, sizes = self.box_sets[k]
        j = views.pick_box(centers, yaws, sizes, hit[:2])
        if j is not None:
            self.select(ids[j])

    def _draw_table(self) -> None:
        rows = views.comparison_table(self.traces, reward_config=self.session.reward_config)
        for r in rows:
            if not self.views[r["setup"]].planner_names[1:]:
                r["planners_used"] = "log"
        text = views.table_markdown(rows)
        lat = (f" Last rerun {self.latencies_ms[-1]:.0f} ms." if self.latencies_ms else "")
        self.table_md.content = (f"**Comparison** (window t = {self.session.t}; "
                                 f"edits: {len(self.session.history.edits)}; "
                                 f"rerun #{self.draws + 1}).{lat}\n\n{text}")
        series = views.comparison_series(self.traces)
        for p in self.plots:
            p.remove()
        self.plots = []
        names = list(series["frames"])
        x = series["frames"][names[0]].astype(np.float64)
        ttc = tuple(np.resize(series["ttc_min"][n], len(x)).astype(np.float64) for n in names)
        sers = (uplot.Series(label="rollout step"), *(
            uplot.Series(label=n, stroke=_css(SETUP_RGB[k % 4]), width=2)
            for k, n in enumerate(names)))
        scales = {"x": {"time": False}}
        with self.compare_tab:
            self.plots.append(self.client.gui.add_uplot(
                (x, *ttc), sers, title="min TTC over agents (s, clipped at 3)", aspect=2.0,
                scales=scales))
            rew = [series["reward_step"][n] for n in names]
            if all(len(r) for r in rew):
                xr = np.arange(1, len(rew[0]) + 1, dtype=np.float64)
                self.plots.append(self.client.gui.add_uplot(
                    (xr, *(np.resize(r, len(xr)).astype(np.float64) for r in rew)), sers,
                    title="vehicle reward per step (controlled agents)", aspect=2.0,
                    scales=scales))

    def draw_replay(self) -> None:
        """Draw frame ``step`` of the recording's trace being replayed (at no offset)."""
        td = self.replay
        if td is None:
            return
        d = int(np.clip(self.step_slider.value, 0, td.num_frames - 1))
        with self.client.atomic():
            if self.map_key != ("replay", id(td)):
                self.map_key = ("replay", id(td))
                m = self.replay_data.maps.get(td.scene)
                for kind, (rgb, width) in MAP_STYLE.items():
                    strips = [] if m is None else [np.c_[p, np.zeros(len(p))]
                                                   for p in m.polylines.get(kind, [])]
                    segs, cols = views.strips_to_segments(strips, rgb)
                    self.client.scene.add_line_segments(
                        f"/map/{kind}", segs if len(segs) else np.zeros((1, 2, 3)),
                        cols if len(cols) else rgb, thickness=width, visible=bool(len(segs)))
                for lab in self.setup_labels:
                    lab.remove()
                self.setup_labels = []
                for k in list(self.box_handles):
                    self.box_handles.pop(k).remove()
                    self.box_sets.pop(k, None)
                self._hide_unused(0, set())
                for k in range(MAX_SETUPS):
                    for kind in ("plans", "motion", "driven"):
                        self.client.scene.add_line_segments(
                            f"/traj/{k}/{kind}", np.zeros((1, 2, 3)), (0, 0, 0), visible=False)
                if self.gizmo is not None:
                    self.gizmo.visible = False
                ok = np.isfinite(td.positions[0, 0, :, 0])
                if ok.any():
                    c = td.positions[0, 0, ok].mean(0)
                    cam = self.client.camera
                    cam.position = (float(c[0]), float(c[1]) - 0.1, 120.0)
                    cam.look_at = (float(c[0]), float(c[1]), 0.0)
            for q in range(td.group_size):
                ok = np.flatnonzero(np.isfinite(td.positions[q, d, :, 0]))
                size = np.full((len(ok), 3), 1.5)
                size[:, :2] = (4.5, 2.0)
                if td.size is not None:
                    known = np.isfinite(td.size[ok]).all(1)
                    size[known, :2] = td.size[ok][known]
                centers = np.c_[td.positions[q, d, ok], np.full(len(ok), BOX_HEIGHT / 2)]
                self._boxes(q, [td.agent_ids[a] for a in ok], centers, td.yaw[q, d, ok],
                            size, ROLE_COLORS[td.roles[ok]])
            self._hide_unused(td.group_size, set())


def _css(rgb: tuple[int, int, int]) -> str:
    return "rgb({}, {}, {})".format(*rgb)


def _prefix(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "setup"


__all__ = ["ClientView", "WorkbenchApp", "is_loopback", "list_files"]
