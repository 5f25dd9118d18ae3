"""The Compare tab of a workbench tab: the setups compared side by side, the comparison
table (with each value's delta to setup 1), the controlled agents at the shown rollout step and
the plots.

:class:`ComparePanel` holds the tab's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to. :class:`ComparePlots` keeps the uPlot
charts and updates their data in place on a rerun, a step change or a new term choice (they
are made again only when the compared setups' names change or a chart appears or goes).
The numbers come from :mod:`workbench.views` and :mod:`workbench.diagnostics`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import viser
import viser.uplot as uplot

from maple.rewards import RewardConfig
from workbench import diagnostics, views
from workbench.app.widgets import css
from workbench.layout import SETUP_COLORS as SETUP_RGB
from workbench.rerun.schema import STEP_TERMS
from workbench.sample_view import SampleView
from workbench.session import (
    BACKGROUND_CHOICES,
    EGO_CHOICES,
    MAX_SETUPS,
    Setup,
    default_setups,
    reactive_choices,
    setup_label,
)

HINTS = {
    "setups": "How many setups are rolled out and compared side by side (1 to 4); "
              "Apply setups runs them.",
    "name": "The setup's name: its table column, plot legend and scene title. It follows the "
            "settings until you type one.",
    "source": "The model that rolls the scene out, or expert: every agent follows the scene's "
              "logged track (no model; the others do not react to an edit).",
    "ego": "How the ego picks its planner mode: the navigation command, or the mode scorer.",
    "reactive": "The reactive agents' planners: default (from the scene or their behaviour "
                "category), selector (the RL selector head's choice) or planner=K for all.",
    "background": "The background agents: the model's motion head, or their logged tracks.",
    "apply": "Roll the scene out under the shown setups and compare them (the fields above "
             "take effect only here).",
    "term": "The per-step reward term plotted over the rollout: rc (route progress / rc_norm), "
            "ttc_penalty, prog_loss (no progress, lane deviation) or vehicle_step (the "
            "weighted vehicle reward of the step).",
    "over": "Plot the term summed over the controlled agents (the ego and its reactive "
            "agents), or the ego's alone.",
}
"""The tooltip of every control of the tab."""


def setup_from_fields(f: dict) -> Setup:
    """The :class:`Setup` of one setup folder's widgets (``name``, ``source``, ``ego``,
    ``reactive``, ``background``)."""
    src = f["source"].value
    return Setup(str(f["name"].value).strip(), source="expert" if src == "expert" else "model",
                 model="" if src == "expert" else src, ego=f["ego"].value,
                 reactive=f["reactive"].value, background=f["background"].value)


class ComparePanel:
    """The Compare tab (``tab``: its container, where the plots are added later).

    ``live_controls``: the widgets that change the live state (the setups, their fields, Apply
    setups), to be disabled while a recording is replayed; the plot choices stay usable.
    :meth:`show` shows a redraw (live or built from a recording), :meth:`show_step` the shown
    rollout step of the last one (the agent table and the plots' cursor, no rerun)."""

    def __init__(self, view: Any, tab: Any):
        self.v = view
        gui, app = view.client.gui, view.app
        self.n_setups = gui.add_slider("Setups", 1, MAX_SETUPS, 1, 2, hint=HINTS["setups"])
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
                     "name": gui.add_text("name", s.name, hint=HINTS["name"]),
                     "source": gui.add_dropdown("model", sources, initial_value=s.model,
                                                hint=HINTS["source"]),
                     "ego": gui.add_dropdown("ego planner", list(EGO_CHOICES),
                                             initial_value=s.ego, hint=HINTS["ego"]),
                     "reactive": gui.add_dropdown("reactive", reactive_choices(nplan),
                                                  initial_value=s.reactive,
                                                  hint=HINTS["reactive"]),
                     "background": gui.add_dropdown("background", list(BACKGROUND_CHOICES),
                                                    initial_value=s.background,
                                                    hint=HINTS["background"]),
                     "auto": s.name}
            for key in ("source", "ego", "reactive", "background"):
                f[key].on_update(self._auto_name(f, multi))
            self.setup_fields.append(f)
        self.apply = gui.add_button("Apply setups", hint=HINTS["apply"])
        self.apply.on_click(view.queued(self.apply_setups, "setups"))
        self.n_setups.on_update(lambda _e: self._show_setups())
        self._show_setups()
        self.live_controls: list[Any] = [
            self.n_setups, *(f[k] for f in self.setup_fields
                             for k in ("name", "source", "ego", "reactive", "background")),
            self.apply]
        self.table_md = gui.add_markdown("")
        self.agents_html = gui.add_html("")
        self.term = gui.add_dropdown("Step reward", list(STEP_TERMS),
                                     initial_value="vehicle_step", hint=HINTS["term"])
        self.over = gui.add_dropdown("summed over", list(diagnostics.STEP_OVER),
                                     hint=HINTS["over"])
        for h in (self.term, self.over):
            h.on_update(view.guarded(self._plot_choice))
        self.plots = ComparePlots(gui, tab)
        self.job: Any = None  # the redraw shown (under the view's lock)
        self.diag: dict[str, Any] = {}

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

    @staticmethod
    def prepare(vs: dict[str, SampleView], reward_config: RewardConfig | None = None
                ) -> dict[str, Any]:
        """The diagnostics' series of a redraw's views (pure: the compute worker calls it)."""
        cfg = reward_config or RewardConfig()
        return diagnostics.diagnostic_series(vs, rc_norm=cfg.rc_norm)

    def show(self, job: Any) -> None:
        """The table, the agents and the plots of a computed redraw
        (:class:`~workbench.app.pipeline.Redraw`, or one built from a recording: it needs
        ``views``, ``rows``, ``series`` and ``t``; ``diagnostics`` is computed when empty),
        at the step slider's step."""
        v = self.v
        self.job = job
        self.diag = getattr(job, "diagnostics", None) or self.prepare(job.views)
        text = views.table_markdown(job.rows, deltas=True)
        lat = (f" Last rerun {v.latencies_ms[-1]:.0f} ms." if v.latencies_ms else "")
        self.table_md.content = (f"**Comparison** (window t = {job.t}; "
                                 f"edits: {len(v.session.history.edits)}; "
                                 f"rerun #{v.draws + 1}).{lat} In brackets: the difference "
                                 f"to setup 1.\n\n{text}")
        self.show_step(int(v.scene_panel.step_slider.value))

    def show_step(self, step: int) -> None:
        """The agent table and the plots (their cursor) of the shown redraw at rollout step
        ``step`` (clipped to its frames); nothing before the first :meth:`show`."""
        job = self.job
        if job is None or not job.views:
            return
        vs = job.views
        d = int(np.clip(step, 0, min(x.num_frames for x in vs.values()) - 1))
        rows = diagnostics.agent_rows(vs, d)
        dt = next(iter(vs.values())).dt
        table = diagnostics.agent_table_html(rows, d, dt, [css(c) for c in SETUP_RGB])
        self.agents_html.content = f"<div style='padding:0 12px 6px'>{table}</div>"
        self.plots.update(job.series, self.diag, d, self.term.value, self.over.value)

    def _plot_choice(self) -> None:
        """The step reward term or its sum changed: the reward chart follows (no rerun)."""
        with self.v.lock:
            if self.job is not None:
                self.show_step(int(self.v.scene_panel.step_slider.value))
        self.v.client.flush()


def _fit(y: np.ndarray, n: int, default: float = 0.0) -> np.ndarray:
    """``y`` as (n,) float64 for a chart: cut, or padded with its last value; gaps (NaN)
    bridged (:func:`workbench.diagnostics.fill_gaps`: uPlot's autoscale takes no NaN)."""
    out = np.full(n, np.nan)
    y = np.asarray(y, np.float64)[:n]
    out[: len(y)] = y
    return diagnostics.fill_gaps(out, default)


CHARTS = ("ttc", "reward", "speed", "progress")
"""The Compare tab's charts, in the order shown (attributes of :class:`ComparePlots`)."""


class ComparePlots:
    """The Compare tab's charts (:data:`CHARTS`), one series per setup and a dashed vertical
    line at the shown rollout step (:func:`workbench.diagnostics.with_cursor`): the minimum TTC
    over agents, a per-step reward term (summed over the controlled agents or the ego's), the
    ego's speed and its progress. Hovering one chart shows the cursor on all (uPlot's cursor
    sync). Gaps in a series (NaN) are bridged. Made on the first :meth:`update` and again only
    when the setups' names change or a chart appears or goes (the reward chart without
    rewards); otherwise their ``data`` (and the reward chart's title) is assigned: one message
    per chart."""

    def __init__(self, gui: viser.GuiApi, container: Any):
        self.gui, self.container = gui, container
        self.ttc: Any = None
        self.reward: Any = None
        self.speed: Any = None
        self.progress: Any = None
        self.names: tuple[str, ...] = ()
        self.shown: tuple[str, ...] = ()  # the charts made
        self.created = 0

    def handles(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in CHARTS if getattr(self, k) is not None}

    def update(self, series: dict[str, Any], diag: dict[str, Any], step: int,
               term: str = "vehicle_step", over: str = diagnostics.STEP_OVER[0]) -> None:
        """Show :func:`workbench.views.comparison_series` and
        :func:`workbench.diagnostics.diagnostic_series` output (setup name -> arrays) with the
        cursor at rollout step ``step``; the reward chart shows ``(term, over)``."""
        names = tuple(series["frames"])
        x = series["frames"][names[0]].astype(np.float64)
        n = len(x)
        charts: dict[str, tuple[np.ndarray, list[np.ndarray]]] = {
            "ttc": (x, [_fit(series["ttc_min"][k], n, 3.0) for k in names])}
        rew = [diag["step"][(term, over)][k] for k in names]
        if all(len(r) for r in rew):
            xr = np.arange(1, len(rew[0]) + 1, dtype=np.float64)
            charts["reward"] = (xr, [_fit(r, len(xr)) for r in rew])
        charts["speed"] = (x, [_fit(diag["speed"][k], n) for k in names])
        charts["progress"] = (x, [_fit(diag["progress"][k], n) for k in names])
        data = {k: diagnostics.with_cursor(xv, ys, step) for k, (xv, ys) in charts.items()}
        route = all(diag["route"][k] for k in names)
        titles = {
            "ttc": "min TTC over agents (s, clipped at 3)",
            "reward": f"{term} (" + ("sum over controlled agents)" if over != "ego"
                                     else "the ego's)"),
            "speed": "ego speed (m/s, from its displacement)",
            "progress": "ego progress along its route (m)" if route else
                        "ego progress (m; driven distance where no rewards)"}
        if names == self.names and tuple(data) == self.shown:
            for k, d in data.items():
                h = getattr(self, k)
                h.data = d
                if h.title != titles[k]:
                    h.title = titles[k]
            return
        for h in self.handles().values():
            h.remove()
        self.ttc = self.reward = self.speed = self.progress = None
        self.names, self.shown = names, tuple(data)
        # setup 1 widest: a setup drawn over another's equal values leaves its colour visible
        setups = tuple(uplot.Series(label=k, stroke=css(SETUP_RGB[i % 4]), width=3.5 - 0.75 * i)
                       for i, k in enumerate(names))
        cursor = uplot.Series(label="shown step", stroke="rgba(40, 40, 40, 0.7)", width=1.5,
                              dash=(5, 3), scale=diagnostics.CURSOR_SCALE,
                              points={"show": False})
        scales = {"x": {"time": False}, diagnostics.CURSOR_SCALE: {"range": (0.0, 1.0)}}
        with self.container:
            for k, d in data.items():
                xlabel = "rollout step" if k == "reward" else "rollout frame"
                h = self.gui.add_uplot(
                    d, (uplot.Series(label=xlabel), *setups, cursor), title=titles[k],
                    aspect=2.0, scales=scales, padding=(12, 16, 0, 0),
                    cursor={"sync": {"key": "compare", "scales": ("x", None)}})
                setattr(self, k, h)
                self.created += 1


__all__ = ["CHARTS", "ComparePanel", "ComparePlots", "HINTS", "SETUP_RGB",
           "setup_from_fields"]
