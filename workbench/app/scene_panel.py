"""The Scene tab of a workbench tab: the model note, the scene picker and generator, the
window start, the rollout step slider and its time line.

:class:`ScenePanel` holds the tab's widgets and what they do to the tab's session; ``view`` is
the :class:`~workbench.app.client.ClientView` it belongs to.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from maple.rollout import planner_names
from maple.scene.generator import generate_scene, list_scenario_types
from maple.scene.io import load_scene
from workbench.app.files import list_scene_files
from workbench.app.legend import legend_html
from workbench.app.widgets import set_options
from workbench.edits import safe_path

DEFAULT_SCENE = ("HighwayCutIn", 0)


class ScenePanel:
    """The Scene tab (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui, app = view.client.gui, view.app
        self.scene_md = gui.add_markdown("")
        self.scene_file = gui.add_dropdown(
            "Scene file", ["(none)", *list_scene_files(app.scenes_dir)],
            hint="A scene file of the --scenes folder (generated, imported or saved here).")
        gui.add_button("Load scene", hint="Load the picked scene file (edits are dropped)."
                       ).on_click(view.queued(self.load_file, "scene"))
        self.gen_type = gui.add_dropdown("Scenario type", list_scenario_types(),
                                         initial_value=DEFAULT_SCENE[0],
                                         hint="A scenario of the built-in generator.")
        self.gen_seed = gui.add_number("Seed", 0, min=0, step=1,
                                       hint="The generator's seed (a non-negative integer).")
        gui.add_button("Generate", hint="Generate the scenario type with this seed."
                       ).on_click(view.queued(self.generate, "scene"))
        self.window = gui.add_slider(
            "Window start", 0, 1, 1, 0,
            hint="The scene step the rollout starts from (one of the scene's windows).")
        self.window.on_update(view.queued(self.window_changed, "window"))
        self.step_slider = gui.add_slider(
            "Rollout step", 0, 1, 1, 0,
            hint="The latent rollout step shown (0: the window start).")
        self.step_slider.on_update(view.guarded(view.draw_frame))
        self.play = gui.add_checkbox("Play", False, hint="Step through the rollout.")
        self.time_md = gui.add_markdown("")
        gui.add_button("Fit view", hint="Frame the ego's neighbourhood in every setup's copy "
                       "beside this panel (hotkey F)").on_click(view.guarded(view.fit_camera))
        self.all_labels = gui.add_checkbox(
            "All labels", False,
            hint="Label every controlled agent (id and planner); otherwise only the ego and "
                 "the selected agent are labelled (click an agent to label it).")
        self.all_labels.on_update(view.guarded(view.draw_frame))
        nplan = max(m.num_planners for m in app.models.values())
        self.planner_names = planner_names(nplan)
        with gui.add_folder("Legend", expand_by_default=True):
            self.legend = gui.add_html(legend_html(self.planner_names))

    # -- actions ---------------------------------------------------------------------------

    def load_file(self) -> None:
        name = self.scene_file.value
        if name == "(none)":
            raise MapleInputError("pick a scene file first", field="scene file")
        path = safe_path(name, self.v.app.scenes_dir)
        self.v.session.load(load_scene(path))
        self.v.selected = None
        self.v.info(f"loaded `{name}`")
        self.v.changed(camera=True)

    def generate(self) -> None:
        kind, seed = self.gen_type.value, self.gen_seed.value
        if not (isinstance(seed, int | float) and math.isfinite(seed) and seed >= 0
                and float(seed).is_integer()):
            raise MapleInputError(f"the seed must be a non-negative integer, got {seed!r}",
                                  field="seed")
        self.v.session.load(generate_scene(kind, int(seed)))
        self.refresh_files()
        self.scene_file.value = "(none)"  # the scene shown is no file of the folder
        self.v.selected = None
        self.v.info(f"generated `{kind}` seed {int(seed)}")
        self.v.changed(camera=True)

    def refresh_files(self) -> None:
        set_options(self.scene_file, ["(none)", *list_scene_files(self.v.app.scenes_dir)])

    def window_changed(self) -> None:
        ses = self.v.session
        wins = ses.windows()
        i = int(np.clip(self.window.value, 0, len(wins) - 1))
        if wins[i] != ses.t:
            ses.set_t(wins[i])
            self.v.changed()

    # -- what it shows ---------------------------------------------------------------------

    def sync(self) -> None:
        """The tab's widgets after a change of the state (only changed values are sent)."""
        ses = self.v.session
        sc = ses.scene
        wins = ses.windows()
        self.window.max = max(1, len(wins) - 1)
        self.window.value = wins.index(ses.t)
        self.show_time()
        self.legend.content = legend_html(self.planner_names, [s.name for s in ses.setups])
        m = sc.meta
        self.scene_md.content = (
            f"**{m.scene_id}** ({m.scenario_type or m.source}): {sc.agents.num_agents} agents, "
            f"{len(sc.map.lanes)} lanes, {sc.num_steps} steps; window t = {ses.t}; "
            f"{len(ses.history.edits)} edit(s).")

    def show_time(self) -> None:
        """The window start and the shown rollout step in steps and seconds, under the
        sliders ("window t = 35 (3.5 s) · rollout step 3 / 8 (+1.5 s)")."""
        t, dt = self.v.session.t, float(self.v.session.scene.meta.dt)
        text = f"window t = {t} ({t * dt:.1f} s)"
        view = next(iter(self.v.views.values()), None)
        if view is not None:
            d = int(self.step_slider.value)
            text += (f" · rollout step {d} / {max(int(self.step_slider.max), 0)} "
                     f"(+{d * view.dt:.1f} s)")
        self.time_md.content = text


__all__ = ["DEFAULT_SCENE", "ScenePanel"]
