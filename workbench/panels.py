"""The side panel of a workbench tab: its widgets (the Scene, Edit, Compare and Recordings
tabs) and the Compare tab's plots.

:class:`GuiPanels` is a mixin of :class:`workbench.app.ClientView`: it lays the widgets out and
wires them to the view's actions (``load_file``, ``apply_fields``, ...), which live in
:mod:`workbench.app`. :class:`ComparePlots` keeps the two uPlot charts and updates their data in
place on a rerun (they are made again only when the compared setups' names change).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from maple.scene.generator import list_scenario_types
from maple.scene.io import is_scene_file_name
from maple.scene.types import AgentType, Behavior, Role
from workbench.edits import SCENE_SUFFIXES
from workbench.session import (
    BACKGROUND_CHOICES,
    EGO_CHOICES,
    MAX_SETUPS,
    Setup,
    default_setups,
    reactive_choices,
    setup_label,
)

DEFAULT_SCENE = ("HighwayCutIn", 0)
SETUP_RGB = [(230, 60, 60), (31, 119, 180), (44, 160, 44), (148, 103, 189)]


def list_files(root: Path | None, suffixes: tuple[str, ...]) -> list[str]:
    """Files under ``root`` (two levels deep) ending with ``suffixes``, relative, sorted."""
    if root is None or not root.is_dir():
        return []
    out = []
    for pattern in ("*", "*/*"):
        out += [p for p in root.glob(pattern) if p.is_file() and p.name.endswith(suffixes)
                and not p.name.startswith(".")]
    return sorted(str(p.relative_to(root)) for p in out)


def setup_from_fields(f: dict) -> Setup:
    """The :class:`Setup` of one setup folder's widgets (``name``, ``source``, ``ego``,
    ``reactive``, ``background``)."""
    src = f["source"].value
    return Setup(str(f["name"].value).strip(), source="expert" if src == "expert" else "model",
                 model="" if src == "expert" else src, ego=f["ego"].value,
                 reactive=f["reactive"].value, background=f["background"].value)


def list_scene_files(root: Path | None) -> list[str]:
    """The scene files of :func:`list_files` (``.json`` / ``.json.gz``), without the
    ``summary.json`` that ``maple scenes generate`` / ``import`` write beside them."""
    return [name for name in list_files(root, SCENE_SUFFIXES)
            if is_scene_file_name(Path(name).name)]


def _css(rgb: tuple[int, int, int]) -> str:
    return "rgb({}, {}, {})".format(*rgb)


class GuiPanels:
    """The widgets of one tab's side panel (a mixin: ``self`` is a
    :class:`workbench.app.ClientView`, which has ``app``, ``client``, ``guarded``, ``queued``
    and the actions the buttons call). Buttons that change the state or do heavy work go
    through the tab's :class:`~workbench.action_queue.ActionQueue` (``queued``: one at a time,
    bursts coalesced by key); the step slider, the agent picker and the gizmo stay direct."""

    app: Any
    client: viser.ClientHandle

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
                "Scene file", ["(none)", *list_scene_files(self.app.scenes_dir)])
            gui.add_button("Load scene").on_click(self.queued(self.load_file, "scene"))
            self.gen_type = gui.add_dropdown("Scenario type", list_scenario_types(),
                                             initial_value=DEFAULT_SCENE[0])
            self.gen_seed = gui.add_number("Seed", 0, min=0, step=1)
            gui.add_button("Generate").on_click(self.queued(self.generate, "scene"))
            self.window = gui.add_slider("Window start", 0, 1, 1, 0)
            self.window.on_update(self.queued(self._window_changed, "window"))
            self.step_slider = gui.add_slider("Rollout step", 0, 1, 1, 0)
            self.step_slider.on_update(self.guarded(self.draw_frame))
            self.play = gui.add_checkbox("Play", False)
            self.time_md = gui.add_markdown("")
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
            gui.add_button("Apply edits").on_click(self.queued(self.apply_fields, "fields"))
            gui.add_button("Delete agent", color="red").on_click(self.queued(self.delete))
            with gui.add_folder("Add an agent", expand_by_default=False):
                self.add_lane = gui.add_number("lane id", 0, step=1)
                self.add_arc = gui.add_number("arc length (m)", 0.0, min=0.0, step=1.0)
                self.add_speed = gui.add_number("speed (m/s) ", 5.0, step=0.5)
                gui.add_button("Add on lane").on_click(self.queued(self.add_agent))
            gui.add_button("Undo").on_click(self.queued(self.undo))
            gui.add_button("Reset to original").on_click(self.queued(self.reset, "reset"))
            self.save_name = gui.add_text("Save as", "edited.json")
            gui.add_button("Save scene JSON").on_click(self.queued(self.save, "save"))
        self.compare_tab = tabs.add_tab("Compare")
        with self.compare_tab:
            self.n_setups = gui.add_slider("Setups", 1, MAX_SETUPS, 1, 2)
            self.setup_fields = []
            sources = ["expert", *self.app.models]
            nplan = max(m.num_planners for m in self.app.models.values())
            initial = default_setups(self.app.models)
            multi = len(self.app.models) > 1
            for i in range(MAX_SETUPS):
                s = initial[i] if i < len(initial) else Setup(
                    "", model=next(iter(self.app.models)), reactive=f"planner={i}")
                s = dataclasses.replace(s, name=s.name or setup_label(s, multi))
                with gui.add_folder(f"Setup {i + 1}", expand_by_default=i < 2) as folder:
                    f = {"folder": folder,
                         "name": gui.add_text("name", s.name),
                         "source": gui.add_dropdown("model", sources, initial_value=s.model),
                         "ego": gui.add_dropdown("ego planner", list(EGO_CHOICES),
                                                 initial_value=s.ego),
                         "reactive": gui.add_dropdown("reactive", reactive_choices(nplan),
                                                      initial_value=s.reactive),
                         "background": gui.add_dropdown("background", list(BACKGROUND_CHOICES),
                                                        initial_value=s.background),
                         "auto": s.name}
                for key in ("source", "ego", "reactive", "background"):
                    f[key].on_update(self._auto_name(f, multi))
                self.setup_fields.append(f)
            gui.add_button("Apply setups").on_click(self.queued(self.apply_setups, "setups"))
            self.n_setups.on_update(lambda _e: self._show_setups())
            self._show_setups()
            self.table_md = gui.add_markdown("")
            self.plots = ComparePlots(self.client.gui, self.compare_tab)
        with tabs.add_tab("Recordings"):
            recs = list_files(self.app.recordings_dir, (".rrd",))
            if self.app.recording is not None:
                recs = [str(self.app.recording), *recs]
            self.rec_file = gui.add_dropdown("Recording", recs or ["(none)"])
            gui.add_button("Open recording").on_click(self.queued(self.open_recording,
                                                                     "recording"))
            self.rec_trace = gui.add_dropdown("Trace", ["(none)"])
            self.rec_trace.on_update(self.queued(self._replay_trace, "replay"))
            gui.add_button("Back to live scene").on_click(self.queued(self.leave_replay, "live"))
            self.rec_md = gui.add_markdown("")
            self.export_name = gui.add_text("Export as", "comparison.rrd")
            gui.add_button("Export comparison (.rrd)").on_click(self.queued(self.export,
                                                                             "export"))

    def _auto_name(self, f: dict, multi: bool):
        """A setup field's callback: a name still equal to the settings' default name follows
        the settings ("planner=2, scorer"); a name the user typed stays."""
        def cb(_event: Any = None) -> None:
            new = setup_label(setup_from_fields(f), multi)
            if str(f["name"].value).strip() == f["auto"]:
                f["name"].value = new
            f["auto"] = new
        return cb

    def _show_setups(self) -> None:
        for i, f in enumerate(self.setup_fields):
            f["folder"].visible = i < int(self.n_setups.value)


class ComparePlots:
    """The Compare tab's charts: the minimum TTC over agents and the controlled agents'
    vehicle reward per step, one series per setup. Made on the first :meth:`update` and
    again only when the setups' names (the series) change or the reward chart appears or
    goes; otherwise their ``data`` is assigned (one message per chart; the browser rescales
    the axes to the new data)."""

    def __init__(self, gui: viser.GuiApi, container: Any):
        self.gui, self.container = gui, container
        self.ttc: Any = None
        self.reward: Any = None
        self.names: tuple[str, ...] = ()
        self.created = 0

    def update(self, series: dict[str, Any]) -> None:
        """Show :func:`workbench.views.comparison_series` output (setup name -> arrays)."""
        names = tuple(series["frames"])
        x = series["frames"][names[0]].astype(np.float64)
        ttc = (x, *(np.resize(series["ttc_min"][n], len(x)).astype(np.float64)
                    for n in names))
        rew = [series["reward_step"][n] for n in names]
        reward = None
        if all(len(r) for r in rew):
            xr = np.arange(1, len(rew[0]) + 1, dtype=np.float64)
            reward = (xr, *(np.resize(r, len(xr)).astype(np.float64) for r in rew))
        if (self.ttc is not None and names == self.names
                and (reward is None) == (self.reward is None)):
            self.ttc.data = ttc
            if reward is not None:
                self.reward.data = reward
            return
        for h in (self.ttc, self.reward):
            if h is not None:
                h.remove()
        self.names, self.reward = names, None
        sers = (uplot.Series(label="rollout step"), *(
            uplot.Series(label=n, stroke=_css(SETUP_RGB[k % 4]), width=2)
            for k, n in enumerate(names)))
        scales = {"x": {"time": False}}
        with self.container:
            self.ttc = self.gui.add_uplot(ttc, sers, title="min TTC over agents (s, clipped at 3)",
                                          aspect=2.0, scales=scales)
            self.created += 1
            if reward is not None:
                self.reward = self.gui.add_uplot(
                    reward, sers, title="vehicle reward per step (controlled agents)",
                    aspect=2.0, scales=scales)
                self.created += 1


__all__ = ["ComparePlots", "DEFAULT_SCENE", "GuiPanels", "SETUP_RGB", "list_files",
           "list_scene_files"]
