"""The Sweep folder of a workbench tab's Edit tab: a counterfactual sweep of the selected
agent's parameter (:mod:`workbench.sweep`), every variant in one batched rollout, its outcome
metrics plotted against the parameter with the critical value marked, one variant drawn in the
3D view (as a replay: :class:`~workbench.app.replay_panel.Replay`), the sweep exported as CSV
and as a Rerun recording.

:class:`SweepPanel` holds the folder's widgets; ``view`` is the
:class:`~workbench.app.client.ClientView` it belongs to. viser 1.1's uPlot sends no hover
events, so the **Variant** slider is the cursor: its value is a dashed line in the charts
(:func:`chart_data`) and its variant's rollout is drawn in the view.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser.uplot as uplot

from maple.errors import MapleInputError
from maple.fileio import atomic_write_text
from workbench.app.replay_panel import Replay
from workbench.app.widgets import set_options
from workbench.diagnostics import CURSOR_SCALE, with_cursor
from workbench.diagnostics import fill_gaps as _fill_gaps
from workbench.edits import safe_path
from workbench.sample_view import sample_view
from workbench.session import MODEL_COMPUTE
from workbench.sweep import (
    MAX_VARIANTS,
    SWEEP_PARAMS,
    TTC_THRESHOLD_S,
    SweepResult,
    SweepSpec,
    run_sweep,
    sweep_recording,
)
from workbench.tempfiles import write_error

PARAM_LABELS = {f"{p} ({u})": p for p, u in SWEEP_PARAMS.items()}
"""The Parameter dropdown's option -> :data:`~workbench.sweep.SWEEP_PARAMS` key."""
CHARTS = ("collision", "ttc", "progress", "reward")
"""The charts, in the order shown."""
HINTS = {
    "param": "What varies: speed (constant, along its logged path), lon (moved along its "
             "path, + ahead), lat (to its left), heading (rotated about its start pose), delay "
             "(starts later), planner (pool ids From..To) or behavior (category ids From..To).",
    "lo": "The first value of the range (planner: a pool id, -1 by behaviour; behavior: a "
          "category id).",
    "hi": "The last value of the range (included).",
    "n": f"How many values from From to To (1 to {MAX_VARIANTS}; planner and behavior take "
         "every id between them).",
    "threshold": "A variant is critical when the ego collides or its minimum TTC drops under "
                 "this many seconds.",
    "run": "Roll out every variant of the live scene at its window start in one batched "
           "rollout (the first model setup of the Compare tab).",
    "variant": "The cursor: this variant is marked in the charts and drawn in the 3D view.",
    "show": "Draw the Variant slider's variant in the 3D view (its rollout; the Scene tab's "
            "step slider steps through it).",
    "back": "Leave the variant: the live scene, its rollouts and its controls again.",
    "csv_name": "File name of the CSV export in the recordings folder.",
    "csv": "Write one row per variant (value, ego collision, min TTC, progress, reward, "
           "critical) and send the browser a copy.",
    "rrd_name": "File name of the recording export in the recordings folder (.rrd).",
    "rrd": "Write every variant's rollout as one trace (train step = variant index) with the "
           "map; it opens in the Recordings tab.",
}


def chart_data(values: Any, ys: list[Any], critical: int | None, variant: int | None,
               default: float = 0.0) -> tuple[np.ndarray, ...]:
    """uPlot data ``(x, *ys, critical marker, variant marker)``: the samples sorted by value
    (uPlot wants x ascending), gaps (NaN) bridged, a vertical line (:func:`with_cursor`) at
    variant ``critical`` and one at ``variant`` (None: no line)."""
    x = np.asarray(values, np.float64)
    order = np.argsort(x, kind="stable")
    cols = [_fill_gaps(np.asarray(y, np.float64)[order], default) for y in ys]
    at = [math.nan if k is None else float(x[k]) for k in (critical, variant)]
    data = with_cursor(x[order], cols, at[0])
    return with_cursor(data[0], list(data[1:]), at[1])


def y_range(ys: list[Any]) -> tuple[float, float]:
    """A chart's y range: the finite values of ``ys`` widened by a tenth of their span, and by
    at least 5 % of their magnitude (at least 0.05) each way, so that values equal up to float
    noise draw a flat line, not uPlot's autoscale of the noise."""
    v = np.concatenate([np.asarray(y, np.float64).ravel() for y in ys])
    v = v[np.isfinite(v)]
    if not len(v):
        return (-1.0, 1.0)
    lo, hi = float(v.min()), float(v.max())
    pad = max(0.1 * (hi - lo), 0.05 * max(1.0, abs(lo), abs(hi)))
    return (lo - pad, hi + pad)


def sweep_charts(result: SweepResult, variant: int | None
                 ) -> dict[str, tuple[str, tuple, tuple[float, float]]]:
    """Chart name (:data:`CHARTS`) -> (title, :func:`chart_data`, :func:`y_range`) of
    ``result``."""
    s = result.spec
    vs = f" vs {s.param} ({s.unit})"
    thr = np.full(len(result.values), float(result.threshold))
    crit, x = result.critical, result.values
    return {
        "collision": ("ego collision (1: yes)" + vs, chart_data(
            x, [result.ego_collision.astype(np.float64)], crit, variant), (-0.1, 1.1)),
        "ttc": (f"ego min TTC (s; threshold {result.threshold:g} s)" + vs, chart_data(
            x, [result.min_ttc, thr], crit, variant, default=3.0),
            y_range([result.min_ttc, thr])),
        "progress": ("ego progress (m)" + vs, chart_data(x, [result.progress], crit, variant),
                     y_range([result.progress])),
        "reward": ("total reward" + vs, chart_data(x, [result.total_reward], crit, variant),
                   y_range([result.total_reward]))}


def critical_text(result: SweepResult) -> str:
    s, v = result.spec, result.critical_value
    if v is None:
        return f"none (no collision, min TTC >= {result.threshold:g} s)"
    return f"{s.param} = {s.label(v)} {s.unit} (variant {result.critical})"


class SweepPanel:
    """The Sweep folder (built inside the current GUI container)."""

    def __init__(self, view: Any):
        self.v = view
        gui = view.client.gui
        q = view.queued
        self.result: SweepResult | None = None
        self.scene: Any = None  # the live scene the result swept
        self._filling = False  # the Variant slider is being reset: draw nothing
        self.agent_md = gui.add_markdown(self._agent_text())
        view.edit.agent.on_update(lambda _e: setattr(self.agent_md, "content",
                                                     self._agent_text()))
        self.param = gui.add_dropdown("Parameter", list(PARAM_LABELS), hint=HINTS["param"])
        self.lo = gui.add_number("From", 0.0, step=0.1, hint=HINTS["lo"])
        self.hi = gui.add_number("To", 15.0, step=0.1, hint=HINTS["hi"])
        self.n = gui.add_slider("Count", 1, MAX_VARIANTS, 1, 16, hint=HINTS["n"])
        self.threshold = gui.add_number("TTC threshold (s)", TTC_THRESHOLD_S, min=0.0,
                                        step=0.1, hint=HINTS["threshold"])
        gui.add_button("Run sweep", hint=HINTS["run"]).on_click(q(self.run, "sweep"))
        self.summary = gui.add_markdown("")
        self.charts: dict[str, Any] = {}
        for name in CHARTS:
            self.charts[name] = gui.add_uplot(
                (np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), *(
                    (np.zeros(2),) if name == "ttc" else ())),
                self._series(name, "value"), title=name, aspect=2.0, visible=False,
                scales=self._scales((-0.1, 1.1)), padding=(12, 16, 0, 0))
        self.variant = gui.add_slider("Variant", 0, 1, 1, 0, hint=HINTS["variant"],
                                      disabled=True)
        self.variant.on_update(lambda e: None if self._filling
                               else q(self.show_variant, "sweep-variant")(e))
        self.variant_md = gui.add_markdown("")
        gui.add_button("Show variant", hint=HINTS["show"]).on_click(
            q(self.show_variant, "sweep-variant"))
        gui.add_button("Back to live scene", hint=HINTS["back"]).on_click(
            q(lambda: view.replay_panel.leave(), "live"))
        self.csv_name = gui.add_text("CSV name", "sweep.csv", hint=HINTS["csv_name"])
        gui.add_button("Export CSV", hint=HINTS["csv"]).on_click(q(self.export_csv, "sweep-csv"))
        self.rrd_name = gui.add_text("Recording name", "sweep.rrd", hint=HINTS["rrd_name"])
        gui.add_button("Export recording (.rrd)", hint=HINTS["rrd"]).on_click(
            q(self.export_rrd, "sweep-rrd"))

    def _agent_text(self) -> str:
        a = self.v.edit.agent.value
        return ("Sweeps the agent picked in **Agent** above: " +
                ("none yet (pick one or click its box)." if a == "(none)" else f"`{a}`."))

    @staticmethod
    def _scales(y: tuple[float, float]) -> dict[str, Any]:
        return {"x": {"time": False}, "y": {"range": y}, CURSOR_SCALE: {"range": (0.0, 1.0)}}

    @staticmethod
    def _series(name: str, xlabel: str) -> tuple[uplot.Series, ...]:
        main = {"collision": "ego collision", "ttc": "min TTC (s)",
                "progress": "progress (m)", "reward": "total reward"}[name]
        out = [uplot.Series(label=xlabel),
               uplot.Series(label=main, stroke="rgb(31, 119, 180)", width=2.5,
                            points={"show": True, "size": 6})]
        if name == "ttc":
            out.append(uplot.Series(label="threshold", stroke="rgb(230, 140, 20)", width=1.5,
                                    dash=(6, 4), points={"show": False}))
        out += [uplot.Series(label="critical", stroke="rgba(214, 39, 40, 0.9)", width=2.0,
                             scale=CURSOR_SCALE, points={"show": False}),
                uplot.Series(label="variant", stroke="rgba(40, 40, 40, 0.7)", width=1.5,
                             dash=(5, 3), scale=CURSOR_SCALE, points={"show": False})]
        return tuple(out)

    # -- actions ---------------------------------------------------------------------------

    def spec(self) -> SweepSpec:
        agent = self.v.selected
        if agent is None:
            raise MapleInputError("pick the agent to sweep first (Agent above, or click its "
                                  "box)", field="agent")
        param = PARAM_LABELS[self.param.value]
        return SweepSpec.make(agent, param, self.lo.value, self.hi.value, int(self.n.value))

    def _model(self) -> tuple[Any, str]:
        """The first model setup's model and ego mode (none: the first model, command)."""
        ses = self.v.session
        s = next((s for s in ses.setups if s.source == "model"), None)
        if s is None:
            return next(iter(ses.models.values())), "command"
        return ses.models[s.model], s.ego

    def run(self) -> None:
        v, ses = self.v, self.v.session
        spec = self.spec()
        thr = float(self.threshold.value)
        if not math.isfinite(thr) or thr < 0:
            raise MapleInputError(f"the TTC threshold must be >= 0 s, got {thr!r}",
                                  field="TTC threshold")
        lm, ego = self._model()
        with ses.lock:
            scene, t, rc = ses.scene, ses.t, ses.reward_config
        with MODEL_COMPUTE:
            result = run_sweep(lm.model, lm.sample, scene, spec, t, reward_config=rc,
                               threshold=thr, ego_mode=ego)
        n = len(result.values)
        k = result.critical if result.critical is not None else 0
        with v.lock:
            self.result, self.scene = result, scene
            with v.client.atomic():
                self._filling = True
                try:
                    self.variant.max = max(1, n - 1)
                    self.variant.value = k
                    self.variant.disabled = n < 2
                finally:
                    self._filling = False
                self.summary.content = (
                    f"**Sweep** of `{spec.agent_id}`'s {spec.param} ({spec.unit}), "
                    f"{spec.label(result.values[0])} to {spec.label(result.values[-1])}: "
                    f"**{n} variants** at window t = {result.t} in one batched rollout "
                    f"({result.rollout_s:.2f} s; model `{lm.name}`, ego {ego}).\n\n"
                    f"Critical value: **{critical_text(result)}**")
                for h in self.charts.values():
                    h.visible = True
                self.show_charts()
        v.client.flush()
        v.info(f"swept {spec.param} of `{spec.agent_id}` over {n} variants; critical: "
               f"{critical_text(result)}")
        rep = v.replay
        if rep is not None and rep.file == "sweep":  # a variant shown: the new one's
            self.show_variant()

    def index(self) -> int:
        assert self.result is not None
        return int(np.clip(int(self.variant.value), 0, len(self.result.values) - 1))

    def show_charts(self) -> None:
        """The charts and the variant's text at the Variant slider's variant."""
        r = self.result
        if r is None:
            return
        k, s = self.index(), r.spec
        for name, (title, data, y) in sweep_charts(r, k).items():
            h = self.charts[name]
            h.data = data
            if h.title != title:
                h.title = title
            if tuple(h.scales["y"]["range"]) != y:
                h.scales = self._scales(y)
            xlabel = f"{s.param} ({s.unit})"
            if h.series[0].get("label") != xlabel:
                h.series = self._series(name, xlabel)
        row = r.rows()[k]
        self.variant_md.content = (
            f"Variant {k} / {len(r.values) - 1}: {s.param} = {row[s.param]} {s.unit}; ego "
            f"collision {'**yes**' if row['ego_collision'] else 'no'}, min TTC "
            f"{row['min_ttc_s']:.2f} s, progress {row['ego_progress_m']:.1f} m, total reward "
            f"{row['total_reward']:.2f}" + (" — **critical**" if row["critical"] else ""))

    def show_variant(self) -> None:
        """Mark the Variant slider's variant in the charts and draw its rollout in the view
        (a replay of the sweep's trace; the camera is fitted the first time only)."""
        v, r = self.v, self.result
        if r is None:
            raise MapleInputError("run a sweep first", field="variant")
        k, s = self.index(), r.spec
        with v.lock:
            with v.client.atomic():
                self.show_charts()
            cur = v.replay
        v.client.flush()
        what = f"{s.param} = {s.label(float(r.values[k]))} {s.unit}"
        rep = Replay(
            file="sweep", label=f"variant {k}", traces=[],
            views={f"variant {k}: {what}": sample_view(r.trace, k)},
            box=v._focus(self.scene, r.t), map=None, scene=r.scenes[k], t=r.t,
            banner=(f"**Sweep variant {k} / {len(r.values) - 1}: `{s.agent_id}` {what}** — "
                    "live controls disabled; **Back to live scene** (Edit tab, Sweep) returns "
                    "to the live scene."),
            title_suffix="",
            table_note=(f"**Sweep variant {k}** (`{s.agent_id}` {what}): its rollout in the "
                        "sweep's batched rollout."))
        with v.lock:
            v.replay = rep
        v.replay_panel.show(rep, fit=cur is None or cur.file != "sweep")
        v.replay_panel._entered(rep)
        v.info(f"Sweep variant {k}: {what} (live controls disabled).")

    def _need(self) -> SweepResult:
        if self.result is None:
            raise MapleInputError("run a sweep first", field="export")
        return self.result

    def export_csv(self) -> None:
        r, app = self._need(), self.v.app
        path = safe_path(self.csv_name.value, app.recordings_dir, (".csv",))
        try:
            atomic_write_text(path, r.csv_text())
        except OSError as err:
            raise write_error(err, path, "CSV name") from None
        self._sent(path)

    def export_rrd(self) -> None:
        r, app = self._need(), self.v.app
        path = safe_path(self.rrd_name.value, app.recordings_dir, (".rrd",))
        if path.is_dir():
            raise MapleInputError(f"{path.name!r} is a folder", field="recording name")
        sweep_recording(r, self.scene, path, "recording name")
        rp = self.v.replay_panel
        set_options(rp.rec_file, rp._recordings())
        self._sent(path)

    def _sent(self, path: Any) -> None:
        self.v.client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
        self.v.info(f"exported `{path.name}` to the recordings folder")


__all__ = ["CHARTS", "HINTS", "PARAM_LABELS", "SweepPanel", "chart_data",
           "critical_text", "sweep_charts", "y_range"]
