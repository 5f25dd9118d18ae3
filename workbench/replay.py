"""The Recordings tab of a workbench tab: open a ``.rrd`` and replay its rollout traces in the
scene view, export the current comparison as a recording.

:class:`RecordingActions` is a mixin of :class:`workbench.app.ClientView` (``self`` has
``app``, ``client``, ``session``, ``lock``, ``drawer`` and the widgets of
:class:`workbench.panels.GuiPanels`). While a trace is replayed (``self.replay``) the live
redraws are not sent; leaving the replay requests one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from workbench import views
from workbench.edits import safe_path
from workbench.panels import list_files
from workbench.rerun.schema import BOX_HEIGHT, ROLE_COLORS
from workbench.scene_draw import MAP_STYLE
from workbench.tempfiles import new_temp, replace_temp, write_error

MAP_COLORS = {kind: rgb for kind, (rgb, _width) in MAP_STYLE.items()}


class RecordingActions:
    """Open, replay and export recordings (a mixin, see the module's docstring)."""

    app: Any
    client: Any
    session: Any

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
        """Write the current comparison to the recordings folder (through a new temporary
        file beside it, :mod:`workbench.tempfiles`) and send the browser a copy."""
        from workbench.rerun.rollout_logger import RolloutLogger

        path = safe_path(self.export_name.value, self.app.recordings_dir, (".rrd",))
        if path.is_dir():
            raise MapleInputError(f"{path.name!r} is a folder", field="export as")
        traces = self.session.run()
        tmp = None
        try:
            tmp = new_temp(path)
            with RolloutLogger(tmp) as rl:
                rl.log_map(self.session.scene)
                for name, tr in traces.items():
                    rl.log_trace(tr, train_step=0, prefix=_prefix(name))
            data = tmp.read_bytes()
            replace_temp(tmp, path)
        except OSError as err:
            raise write_error(err, path, "export as") from None
        finally:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
        self.rec_file.options = [*([str(self.app.recording)] if self.app.recording else []),
                                 *list_files(self.app.recordings_dir, (".rrd",))]
        self.client.send_file_download(path.name, data, save_immediately=True)
        self.info(f"exported `{path.name}` to the recordings folder")

    def draw_replay(self) -> None:
        """Draw frame ``step`` of the recording's trace being replayed (at no offset)."""
        with self.lock:
            td = self.replay
            if td is None:
                return
            d = int(np.clip(self.step_slider.value, 0, td.num_frames - 1))
            with self.client.atomic():
                if self.map_key != ("replay", id(td)):
                    self.map_key = ("replay", id(td))
                    m = self.replay_data.maps.get(td.scene)
                    lines = {}
                    for kind, rgb in MAP_COLORS.items():
                        strips = [] if m is None else [np.c_[p, np.zeros(len(p))]
                                                       for p in m.polylines.get(kind, [])]
                        lines[kind] = views.strips_to_segments(strips, rgb)
                    self.drawer.draw_map(lines, [])
                    self.drawer.hide_copies(0)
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
                    self.drawer.draw_boxes(q, [td.agent_ids[a] for a in ok], centers,
                                           td.yaw[q, d, ok], size, ROLE_COLORS[td.roles[ok]])
                self.drawer.hide_copies(td.group_size)
        self.client.flush()


def _prefix(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "setup"


__all__ = ["MAP_COLORS", "RecordingActions"]
