"""The Compare tab of a workbench tab: the setups compared side by side, the comparison
table and its plots.

:class:`ComparePanel` holds the tab's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to. :class:`ComparePlots` keeps the uPlot
charts and updates their data in place on a rerun (they are made again only when the
compared setups' names change).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from workbench import views
from workbench.app.widgets import css
from workbench.session import (
    BACKGROUND_CHOICES,
    EGO_CHOICES,
    MAX_SETUPS,
    Setup,
    default_setups,
    reactive_choices,
    setup_label,
)

SETUP_RGB = [(230, 60, 60), (31, 119, 180), (44, 160, 44), (148, 103, 189)]


def setup_from_fields(f: dict) -> Setup:
    """The :class:`Setup` of one setup folder's widgets (``name``, ``source``, ``ego``,
    ``reactive``, ``background``)."""
    src = f["source"].value
    return Setup(str(f["name"].value).strip(), source="expert" if src == "expert" else "model",
                 model="" if src == "expert" else src, ego=f["ego"].value,
                 reactive=f["reactive"].value, background=f["background"].value)


class ComparePanel:
    """The Compare tab (``tab``: its container, where the plots are added later)."""

    def __init__(self, view: Any, tab: Any):
        self.v = view
        gui, app = view.client.gui, view.app
        self.n_setups = gui.add_slider("Setups", 1, MAX_SETUPS, 1, 2)
        self.setup_fields: list[dict] = []
        sources = ["expert", *app.models]
        nplan = max(m.num_planners for m in app.models.values())
        initial = default_setups(app.models)
        multi = len(app.models) > 1
        for i in range(MAX_SETUPS):
            s = initial[i] if i < len(initial) else Setup(
                "", model=next(iter(app.models)), reactive=f"planner={i}")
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
        gui.add_button("Apply setups").on_click(view.queued(self.apply_setups, "setups"))
        self.n_setups.on_update(lambda _e: self._show_setups())
        self._show_setups()
        self.table_md = gui.add_markdown("")
        self.plots = ComparePlots(gui, tab)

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

    def read_setups(self) -> list[Setup]:
        return [setup_from_fields(f) for f in self.setup_fields[: int(self.n_setups.value)]]

    def apply_setups(self) -> None:
        ses = self.v.session
        ses.set_setups(self.read_setups())
        self.v.info("setups: " + ", ".join(s.name for s in ses.setups))
        self.v.changed(camera=True)

    def show(self, job: Any) -> None:
        """The table and the plots of a computed redraw (:class:`~workbench.app.client.Redraw`)."""
        v = self.v
        text = views.table_markdown(job.rows)
        lat = (f" Last rerun {v.latencies_ms[-1]:.0f} ms." if v.latencies_ms else "")
        self.table_md.content = (f"**Comparison** (window t = {job.t}; "
                                 f"edits: {len(v.session.history.edits)}; "
                                 f"rerun #{v.draws + 1}).{lat}\n\n{text}")
        self.plots.update(job.series)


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
            uplot.Series(label=n, stroke=css(SETUP_RGB[k % 4]), width=2)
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


__all__ = ["ComparePanel", "ComparePlots", "SETUP_RGB", "setup_from_fields"]
