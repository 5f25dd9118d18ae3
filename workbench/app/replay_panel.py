"""The Recordings tab of a workbench tab: open a ``.rrd``, replay its rollout traces in the
scene view as the live view draws a rollout, export the current comparison as a recording.

:class:`ReplayPanel` holds the tab's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to. A replay turns the recorded traces
into :class:`~workbench.sample_view.SampleView` s (:func:`workbench.replay_view.trace_view`)
and makes them the view's drawn state, so the frame, the labels, the plans, the collisions,
the Compare table and its plots come from the same functions as live (the view's
``_frame``: :func:`workbench.layout.copy_drawables`; :func:`workbench.views.comparison_table`
and :func:`~workbench.views.comparison_series`; ``ComparePanel.show``). Several traces of one
scene and train step (an exported comparison's setups) replay side by side like setups.

While a recording is replayed (``view.replay``, a :class:`Replay`) the live redraws are not
sent, a banner tops the side panel and the live-only controls are disabled; leaving the replay
(:meth:`ReplayPanel.leave`, or any live change: ``view.changed`` calls :meth:`ReplayPanel.ended`)
enables them again and requests a live redraw.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from maple.scene.types import Scene
from workbench import layout, views
from workbench.app.drawing import MAP_COLORS
from workbench.app.files import list_files
from workbench.app.pipeline import Redraw
from workbench.app.widgets import set_options
from workbench.edits import safe_path
from workbench.replay_view import (
    NO_LIGHTS,
    NOT_RECORDED,
    map_segments,
    replay_box,
    setup_names,
    trace_choices,
    trace_view,
)
from workbench.sample_view import SampleView

HINTS = {
    "file": "A .rrd recording: the one given with --recording, or one of the --recordings "
            "folder (exported comparisons are written there).",
    "open": "Read the picked recording and replay it (all traces of its first scene side by "
            "side when it holds a comparison).",
    "trace": "What to replay: one recorded trace, or all traces of a scene at one train step "
             "side by side (the setups of an exported comparison).",
    "back": "Leave the replay: the live scene, its rollouts and its controls again.",
    "export_name": "File name of the export in the recordings folder (.rrd).",
    "export": "Roll the live scene out under the Compare tab's setups and write the traces "
              "as one recording (one trace per setup); the browser gets a copy.",
}


@dataclass
class Replay:
    """A replay being shown (``ClientView.replay``): ``file`` the recording's name, ``label``
    the trace picker's choice, ``traces`` the :class:`~workbench.recordings.TraceData`
    replayed (one copy each), ``views`` setup name -> their :class:`SampleView`, ``box`` the
    part of the world framed (:func:`~workbench.replay_view.replay_box`), ``map`` the
    recorded map of their scene (None: not in the recording)."""

    file: str
    label: str
    traces: list[Any]
    views: dict[str, SampleView]
    box: tuple[float, float, float, float]
    map: Any
    scene: Scene | None = None
    """A live scene whose map and lights are drawn instead of a recorded map (the Edit tab's
    sweep variants, the Closed loop tab's drives)."""
    t: int = 0
    """The scene step of frame 0 (the lights of ``scene`` at frame d: ``t + d * stride``)."""
    banner: str | None = None
    """The banner's text (None: "Replaying FILE: LABEL")."""
    title_suffix: str = " (replay)"
    table_note: str | None = None
    """Markdown above the Compare table (None: "Replayed from FILE")."""
    overlay: Callable[[int], list[dict[str, tuple[np.ndarray, np.ndarray]]]] | None = None
    """Frame d -> extra line kinds per copy (world coordinates, before the copy's offset),
    e.g. the Closed loop tab's imagined paths; every frame gives the same kinds."""
    on_frame: Callable[[int], None] | None = None
    """Called with the frame drawn (under the view's lock, in its atomic batch)."""
    time_label: Callable[[int], str] | None = None
    """Frame d -> the text under the sliders (None: "replay · rollout step d / N")."""

    @property
    def frames(self) -> int:
        return min(v.num_frames for v in self.views.values())


class ReplayPanel:
    """The Recordings tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui = view.client.gui
        self.data: Any = None  # the recordings.RecordingData opened
        self.choices: dict[str, list[int]] = {}  # trace picker option -> trace indices
        self._filling = False  # the picker's options are being assigned: no replay yet
        self._disabled: list[Any] = []  # the live controls this replay disabled
        self.rec_file = gui.add_dropdown("Recording", self._recordings() or ["(none)"],
                                         hint=HINTS["file"])
        gui.add_button("Open recording", hint=HINTS["open"]).on_click(
            view.queued(self.open_recording, "recording"))
        self.rec_trace = gui.add_dropdown("Trace", ["(none)"], hint=HINTS["trace"])
        replay = view.queued(self.replay_trace, "replay")
        self.rec_trace.on_update(lambda e: None if self._filling else replay(e))
        self.back = gui.add_button("Back to live scene", hint=HINTS["back"])
        self.back.on_click(view.queued(self.leave, "live"))
        self.rec_md = gui.add_markdown("")
        self.export_name = gui.add_text("Export as", "comparison.rrd",
                                        hint=HINTS["export_name"])
        gui.add_button("Export comparison (.rrd)", hint=HINTS["export"]).on_click(
            view.queued(self.export, "export"))

    def _recordings(self) -> list[str]:
        app = self.v.app
        return [*([str(app.recording)] if app.recording is not None else []),
                *list_files(app.recordings_dir, (".rrd",))]

    def _recording_path(self, name: str) -> Path:
        app = self.v.app
        if app.recording is not None and name == str(app.recording):
            return app.recording
        return safe_path(name, app.recordings_dir, (".rrd",))

    # -- actions ---------------------------------------------------------------------------

    def open_recording(self) -> None:
        from workbench.recordings import read_recording

        name = self.rec_file.value
        if name == "(none)":
            raise MapleInputError("no recording to open (none in the recordings folder)",
                                  field="recording")
        data = read_recording(self._recording_path(name))
        if not data.traces:
            raise MapleInputError("the recording holds no rollout trace", source=name)
        self.data, self.choices = data, trace_choices(data)
        keys = list(self.choices)
        self._filling = True
        try:
            self.rec_trace.options = keys
            self.rec_trace.value = keys[0]
        finally:
            self._filling = False
        self.replay_trace()

    def replay_trace(self) -> None:
        """Replay the trace picker's choice: the view's drawn state becomes the recorded
        traces (drawn, tabled and plotted as live), the camera frames them."""
        idx = self.choices.get(self.rec_trace.value)
        if self.data is None or not idx:
            return
        tds = [self.data.traces[i] for i in idx]
        vs = dict(zip(setup_names(tds), (trace_view(t) for t in tds), strict=True))
        rep = Replay(file=self.data.path.name, label=str(self.rec_trace.value), traces=tds,
                     views=vs, box=replay_box(list(vs.values())),
                     map=self.data.maps.get(tds[0].scene))
        with self.v.lock:
            self.v.replay = rep
        self.show(rep)
        self._entered(rep)

    def leave(self) -> None:
        """Back to the live scene: the live controls again, a live redraw, the camera."""
        self.v.changed(camera=True)  # ends the replay (calls ended())
        self.ended()
        self.v.info("Back to the live scene.")

    def ended(self) -> None:
        """The replay is over (``view.replay`` is None again): enable the controls it
        disabled, hide the banner."""
        for h in self._disabled:
            h.disabled = False
        self._disabled = []
        banner = getattr(self.v, "banner", None)
        if banner is not None:
            banner.visible = False
        if self.data is not None:
            self.rec_md.content = (f"Opened `{self.data.path.name}` "
                                   f"({len(self.data.traces)} trace(s)): pick one to replay.")

    def export(self) -> None:
        """Write the current comparison to the recordings folder (through a new temporary
        file beside it, :mod:`workbench.tempfiles`) and send the browser a copy."""
        from workbench.rerun.rollout_logger import recording_file

        v = self.v
        path = safe_path(self.export_name.value, v.app.recordings_dir, (".rrd",))
        if path.is_dir():
            raise MapleInputError(f"{path.name!r} is a folder", field="export as")
        traces = v.session.run()
        with recording_file(path, "export as") as rl:
            rl.log_map(v.session.scene)
            for name, tr in traces.items():
                rl.log_trace(tr, train_step=0, prefix=_prefix(name))
        data = path.read_bytes()
        set_options(self.rec_file, self._recordings())
        v.client.send_file_download(path.name, data, save_immediately=True)
        v.info(f"exported `{path.name}` to the recordings folder")

    # -- what it shows ---------------------------------------------------------------------

    def _entered(self, rep: Replay) -> None:
        """The banner, the status, the tab's text; the live-only controls disabled."""
        v = self.v
        names = ", ".join(f"`{n}`" for n in rep.views)
        text = rep.banner or (f"**Replaying `{rep.file}`: {rep.label}** — live controls "
                              "disabled; **Back to live scene** (Recordings tab) returns to "
                              "the live scene.")
        banner = getattr(v, "banner", None)
        if banner is not None:
            banner.content = text
            banner.visible = True
        if rep.banner is None:
            v.info(f"Replaying `{rep.file}`: {rep.label} (live controls disabled).")
        if rep.traces:
            td = rep.traces[0]
            self.rec_md.content = (
                f"Replaying `{rep.file}`: {names} of scene `{td.scene}` (train step "
                f"{td.train_step}), {td.group_size} group member(s) (member 0 drawn), "
                f"{rep.frames} frames. Not in the recording, left empty: "
                + ", ".join(NOT_RECORDED) + ".")
        handles = [*getattr(v.edit, "live_controls", []),
                   *getattr(v.compare, "live_controls", []),
                   *getattr(v.scene_panel, "live_controls", []), v.scene_panel.window]
        for h in handles:
            if not h.disabled and all(h is not d for d in self._disabled):
                h.disabled = True
                self._disabled.append(h)

    def _show_time(self, rep: Replay, d: int) -> None:
        if rep.time_label is not None:
            self.v.scene_panel.time_md.content = rep.time_label(d)
            return
        dt = next(iter(rep.views.values())).dt
        self.v.scene_panel.time_md.content = (f"replay · rollout step {d} / {rep.frames - 1} "
                                              f"(+{d * dt:.1f} s)")

    def show(self, rep: Replay, fit: bool = True) -> None:
        """Draw ``rep`` as a live redraw is drawn: its copies laid out as setups (the map,
        titles and frames), the frame at the step slider, the Compare table and plots; then
        fit the camera (unless not ``fit``: the next variant of a sweep keeps the user's
        view)."""
        v = self.v
        vs = rep.views
        t0 = time.perf_counter()
        lay = layout.copy_layout(rep.box, len(vs), v._fov_aspect()[1])
        lines = (map_segments(rep.map, rep.box, lay.offsets, MAP_COLORS) if rep.scene is None
                 else views.map_drawables(rep.scene, rep.box, lay.offsets, MAP_COLORS))
        drawn = NO_LIGHTS if rep.scene is None else rep.scene
        rows = views.comparison_table(vs, reward_config=v.session.reward_config)
        for r in rows:
            if not vs[r["setup"]].planner_names[1:]:
                r["planners_used"] = "log"
        series = views.comparison_series(vs)
        prepare = getattr(v.compare, "prepare", None)
        diag = prepare(vs, v.session.reward_config) if prepare is not None else None
        titles = lay.titles([f"{n}{rep.title_suffix}" for n in vs])
        with v.lock:
            if v.replay is not rep:
                return
            v.traces, v.views, v.offsets, v.box = {}, vs, lay.offsets, rep.box
            v.drawn_scene, v.drawn_t = drawn, rep.t
            v.map_key = ("replay", id(rep))
            step = v.scene_panel.step_slider
            with v.client.atomic():
                v.drawer.draw_map(lines, titles, lay.frame_segments())
                v._in_send = True  # the slider's callback must not draw the frame twice
                try:
                    step.max = max(1, rep.frames - 1)
                    if step.value > rep.frames - 1:
                        step.value = rep.frames - 1
                finally:
                    v._in_send = False
                d = int(step.value)
                frame = v._frame(d)
                v.drawer.draw_frame(frame)
                v.edit.hide_gizmo()
                t1 = time.perf_counter()
                job = Redraw(t_request=t0, t_computed=t1, rollout_ms=0.0,
                             arrays_ms=1000 * (t1 - t0), scene=drawn, t=rep.t, traces={},
                             views=vs, offsets=lay.offsets, box=rep.box, map_key=v.map_key,
                             map_lines=lines, titles=titles, step=d, selected=v.selected,
                             frame=frame, rows=rows, series=series)
                if diag is not None:
                    job.diagnostics = diag
                v.compare.show(job)
                note = rep.table_note if rep.table_note is not None else (
                    f"**Replayed from `{rep.file}`** ({rep.label}): the recorded values; "
                    "TTC clipped at 3 s as recorded.")
                v.compare.table_md.content = note + "\n\n" + v.compare.table_md.content
                self._show_time(rep, d)
                if rep.on_frame is not None:
                    rep.on_frame(d)
        v.client.flush()
        if fit:
            v.fit_camera(rep.box, lay.offsets)

    def draw(self) -> None:
        """Draw the replay at the step slider's frame (the slider's callback while
        replaying), as the live view draws a frame."""
        v = self.v
        with v.lock:
            rep = v.replay
            if rep is None or v.views is not rep.views:
                return
            d = int(np.clip(v.scene_panel.step_slider.value, 0, rep.frames - 1))
            with v.client.atomic():
                v.drawer.draw_frame(v._frame(d))
                v.edit.show_agent()
                show_step = getattr(v.compare, "show_step", None)
                if show_step is not None:
                    show_step(d)
                self._show_time(rep, d)
                if rep.on_frame is not None:
                    rep.on_frame(d)
        v.client.flush()


def _prefix(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "setup"


__all__ = ["HINTS", "Replay", "ReplayPanel"]
