"""The Recordings tab of a workbench tab: open a ``.rrd`` and replay its rollout traces in the
scene view, export the current comparison as a recording.

:class:`ReplayPanel` holds the tab's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to. While a trace is replayed
(``view.replay``) the live redraws are not sent; leaving the replay requests one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from workbench import views
from workbench.app.drawing import MAP_COLORS
from workbench.app.files import list_files
from workbench.app.widgets import set_options
from workbench.edits import safe_path
from workbench.rerun.schema import BOX_HEIGHT, ROLE_COLORS
from workbench.tempfiles import new_temp, replace_temp, write_error


class ReplayPanel:
    """The Recordings tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui, app = view.client.gui, view.app
        self.data: Any = None  # the recordings.RecordingData opened
        self.rec_file = gui.add_dropdown("Recording", self._recordings() or ["(none)"])
        gui.add_button("Open recording").on_click(view.queued(self.open_recording,
                                                                 "recording"))
        self.rec_trace = gui.add_dropdown("Trace", ["(none)"])
        self.rec_trace.on_update(view.queued(self.replay_trace, "replay"))
        gui.add_button("Back to live scene").on_click(view.queued(self.leave, "live"))
        self.rec_md = gui.add_markdown("")
        self.export_name = gui.add_text("Export as", "comparison.rrd")
        gui.add_button("Export comparison (.rrd)").on_click(view.queued(self.export, "export"))
        del app

    def _recordings(self) -> list[str]:
        app = self.v.app
        return [*([str(app.recording)] if app.recording is not None else []),
                *list_files(app.recordings_dir, (".rrd",))]

    def _recording_path(self, name: str) -> Path:
        app = self.v.app
        if app.recording is not None and name == str(app.recording):
            return app.recording
        return safe_path(name, app.recordings_dir, (".rrd",))

    def open_recording(self) -> None:
        from workbench.recordings import read_recording

        name = self.rec_file.value
        if name == "(none)":
            raise MapleInputError("no recording to open (none in the recordings folder)",
                                  field="recording")
        data = read_recording(self._recording_path(name))
        if not data.traces:
            raise MapleInputError("the recording holds no rollout trace", source=name)
        self.data = data
        keys = [f"{i}: {t.prefix or 'trace'} @ step {t.train_step} ({t.scene})"
                for i, t in enumerate(data.traces)]
        self.rec_trace.options = keys
        self.rec_trace.value = keys[0]
        self.replay_trace()

    def replay_trace(self) -> None:
        if self.data is None or self.rec_trace.value == "(none)":
            return
        td = self.data.traces[int(self.rec_trace.value.split(":", 1)[0])]
        v = self.v
        with v.lock:
            v.replay = td
            v.map_key = None
        self.rec_md.content = (f"Replaying `{self.data.path.name}`: trace `{td.key}` of "
                               f"scene `{td.scene}`, {td.group_size} group member(s), "
                               f"{td.num_frames} frames.")
        step = v.scene_panel.step_slider
        step.max = max(1, td.num_frames - 1)
        step.value = 0
        self.draw()

    def leave(self) -> None:
        v = self.v
        with v.lock:
            v.replay = None
            v.map_key = None
        self.rec_md.content = ""
        v.changed(camera=True)

    def export(self) -> None:
        """Write the current comparison to the recordings folder (through a new temporary
        file beside it, :mod:`workbench.tempfiles`) and send the browser a copy."""
        from workbench.rerun.rollout_logger import RolloutLogger

        v = self.v
        path = safe_path(self.export_name.value, v.app.recordings_dir, (".rrd",))
        if path.is_dir():
            raise MapleInputError(f"{path.name!r} is a folder", field="export as")
        traces = v.session.run()
        tmp = None
        try:
            tmp = new_temp(path)
            with RolloutLogger(tmp) as rl:
                rl.log_map(v.session.scene)
                for name, tr in traces.items():
                    rl.log_trace(tr, train_step=0, prefix=_prefix(name))
            data = tmp.read_bytes()
            replace_temp(tmp, path)
        except OSError as err:
            raise write_error(err, path, "export as") from None
        finally:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
        set_options(self.rec_file, self._recordings())
        v.client.send_file_download(path.name, data, save_immediately=True)
        v.info(f"exported `{path.name}` to the recordings folder")

    def draw(self) -> None:
        """Draw the shown frame of the recording's trace being replayed (at no offset)."""
        v = self.v
        with v.lock:
            td = v.replay
            if td is None:
                return
            d = int(np.clip(v.scene_panel.step_slider.value, 0, td.num_frames - 1))
            with v.client.atomic():
                if v.map_key != ("replay", id(td)):
                    v.map_key = ("replay", id(td))
                    m = self.data.maps.get(td.scene)
                    lines = {}
                    for kind, rgb in MAP_COLORS.items():
                        strips = [] if m is None else [np.c_[p, np.zeros(len(p))]
                                                       for p in m.polylines.get(kind, [])]
                        lines[kind] = views.strips_to_segments(strips, rgb)
                    v.drawer.draw_map(lines, [])
                    v.drawer.hide_copies(0)
                    v.edit.hide_gizmo()
                    ok = np.isfinite(td.positions[0, 0, :, 0])
                    if ok.any():
                        c = td.positions[0, 0, ok].mean(0)
                        cam = v.client.camera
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
                    v.drawer.draw_boxes(q, [td.agent_ids[a] for a in ok], centers,
                                        td.yaw[q, d, ok], size, ROLE_COLORS[td.roles[ok]])
                v.drawer.hide_copies(td.group_size)
        v.client.flush()


def _prefix(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "setup"


__all__ = ["ReplayPanel"]
