"""The Compare tab's diagnostics as pure functions over :class:`~workbench.sample_view.SampleView`:
the controlled agents at one rollout step, the ego's speed and progress over the rollout, every
per-step reward term as a series, the deltas against setup 1 and the plot cursor.

Axis order as in :class:`~workbench.sample_view.SampleView`: R frames d = 0..T, A agent slots,
Nc controlled slots (slot 0 the ego), T = R - 1 steps; step d is the move from frame d - 1 to
frame d, so step reward arrays (G, Nc, T) hold step d at index d - 1. Speeds in m/s, distances
in m, TTC in s (inf: none), NaN where a value does not exist (an invalid agent, step 0, no
rewards). The tables are HTML strings with every name escaped (agent ids come from files).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from workbench.rerun.schema import ROLES, STEP_TERMS
from workbench.sample_view import SampleView

TERM_HEADS: dict[str, tuple[str, str]] = {
    "rc": ("RC", "route progress of the step / rc_norm"),
    "ttc_penalty": ("pen", "TTC penalty of the step: max(0, ttc_max - TTC)"),
    "prog_loss": ("prog", "progress loss of the step (no progress, lane deviation)"),
    "vehicle_step": ("veh", "vehicle reward of the step: rc - ttc - progress terms, weighted"),
}
"""Per-step reward term (:data:`~workbench.rerun.schema.STEP_TERMS`) -> (short column head,
tooltip) in :func:`agent_table_html`."""
STEP_OVER: tuple[str, ...] = ("controlled agents", "ego")
"""What a per-step term series sums over (:func:`step_term`)."""


# ------------------------------------------------------------------------------------------
# per frame and per step arrays


def displacement_speed(view: SampleView, member: int = 0) -> np.ndarray:
    """(R, A) float64 speed (m/s) of every slot from its displacement: frame d >= 1
    ``|p_d - p_{d-1}| / dt`` (NaN unless the slot is valid at d - 1 and d); frame 0 takes
    frame 1's value (all NaN when R == 1)."""
    p, ok = view.positions[member], view.valid[member] & view.mask  # (R, A, 2), (R, A)
    step = np.hypot(*(p[1:] - p[:-1]).transpose(2, 0, 1)) / view.dt  # (T, A)
    step = np.where(ok[1:] & ok[:-1], step, np.nan)
    first = step[:1] if len(step) else np.full((1, p.shape[1]), np.nan)
    return np.concatenate([first, step], 0)


def driven_distance(view: SampleView, member: int = 0, slot: int = 0) -> np.ndarray:
    """(R,) float64 distance (m) slot ``slot`` has driven by frame d: the summed displacement
    of its steps valid at both ends (0 at frame 0)."""
    p, ok = view.positions[member, :, slot], view.valid[member, :, slot]
    inc = np.where(ok[1:] & ok[:-1], np.hypot(*(p[1:] - p[:-1]).T), 0.0)
    return np.concatenate([[0.0], np.cumsum(inc)])


def route_progress(view: SampleView, member: int = 0, rc_norm: float = 10.0
                   ) -> np.ndarray | None:
    """(R,) float64 the ego's progress (m) along its reference route by frame d: its RC terms
    of steps 1..d times ``rc_norm`` (valid steps; 0 at frame 0; the last value is the
    comparison table's ``progress``). None without rewards."""
    if "rc" not in view.step_rewards or view.step_valid is None:
        return None
    rc = np.where(view.step_valid[member, 0], view.step_rewards["rc"][member, 0], 0.0)
    return np.concatenate([[0.0], np.cumsum(np.nan_to_num(rc)) * rc_norm])


def step_term(view: SampleView, term: str, member: int = 0, over: str = STEP_OVER[0]
              ) -> np.ndarray:
    """(T,) float64 the per-step reward term ``term`` of steps d = 1..T summed over the
    controlled agents valid at the step (``over`` = ``"controlled agents"``) or the ego's
    (``"ego"``, NaN where it is not valid); empty without that term."""
    if over not in STEP_OVER:
        raise ValueError(f"over must be one of {STEP_OVER}, got {over!r}")
    if term not in view.step_rewards or view.step_valid is None:
        return np.zeros(0)
    r, ok = view.step_rewards[term][member], view.step_valid[member]  # (Nc, T)
    if over == "ego":
        return np.where(ok[0], r[0], np.nan).astype(np.float64)
    return np.nansum(np.where(ok, r, 0.0), 0).astype(np.float64)


def diagnostic_series(views: Mapping[str, SampleView], member: int = 0,
                      rc_norm: float = 10.0) -> dict[str, Any]:
    """The Compare tab's extra plot series, per setup name (``views`` in setup order):
    ``speed`` -> (R,) the ego's :func:`displacement_speed`; ``progress`` -> (R,) its
    :func:`route_progress`, else its :func:`driven_distance`; ``route`` -> bool (progress is
    route progress); ``step`` -> (term, over) -> name -> (T,) :func:`step_term` for every
    :data:`~workbench.rerun.schema.STEP_TERMS` term and :data:`STEP_OVER` choice."""
    out: dict[str, Any] = {"speed": {}, "progress": {}, "route": {}, "step": {}}
    for name, v in views.items():
        out["speed"][name] = displacement_speed(v, member)[:, 0]
        prog = route_progress(v, member, rc_norm)
        out["route"][name] = prog is not None
        out["progress"][name] = driven_distance(v, member) if prog is None else prog
        for term in STEP_TERMS:
            for over in STEP_OVER:
                out["step"].setdefault((term, over), {})[name] = step_term(v, term, member,
                                                                            over)
    return out


# ------------------------------------------------------------------------------------------
# the controlled agents at one step


def controlled_ids(views: Mapping[str, SampleView]) -> list[str]:
    """The ids of the agents some setup controls (slots 0..Nc-1 in use), in order of first
    appearance over the setups (the ego first)."""
    ids: list[str] = []
    for v in views.values():
        for j in range(v.num_controlled):
            if v.mask[j] and v.agent_ids[j] not in ids:
                ids.append(v.agent_ids[j])
    return ids


def agent_rows(views: Mapping[str, SampleView], step: int, member: int = 0
               ) -> list[dict[str, Any]]:
    """One row per controlled agent (:func:`controlled_ids`) and setup (``views`` in setup
    order) at rollout frame ``step`` (clipped to each setup's 0..R-1), the agent's rows
    together. Keys: ``agent`` id; ``setup`` name; ``index`` setup 0..n-1; ``present`` the
    setup has the agent; ``role`` (:data:`~workbench.rerun.schema.ROLES`, "" when absent);
    ``valid`` at the frame; ``planner`` its planner's name, ``"log"`` (a controlled slot no
    planner drives) or ``"motion"`` (a background slot in that setup); ``speed`` m/s
    (:func:`displacement_speed`); ``ttc`` s (inf: none); ``collision``; ``step/<term>`` for
    every :data:`~workbench.rerun.schema.STEP_TERMS` term: its value for step d = ``step``
    (NaN at frame 0, for an invalid step, a background slot or without rewards)."""
    rows = []
    for aid in controlled_ids(views):
        for k, (name, v) in enumerate(views.items()):
            rows.append(_agent_row(aid, k, str(name), v, step, member))
    return rows


def _agent_row(aid: str, k: int, name: str, v: SampleView, step: int, member: int
               ) -> dict[str, Any]:
    row: dict[str, Any] = {"agent": aid, "setup": name, "index": k, "present": False,
                           "role": "", "valid": False, "planner": "", "speed": math.nan,
                           "ttc": math.nan, "collision": False}
    row.update({f"step/{t}": math.nan for t in STEP_TERMS})
    slots = [j for j, a in enumerate(v.agent_ids) if a == aid and v.mask[j]]
    if not slots:
        return row
    j, d = slots[0], int(np.clip(step, 0, v.num_frames - 1))
    ok = bool(v.valid[member, d, j])
    nc = v.num_controlled
    p = int(v.planner[member, j]) if j < nc else -2
    row.update(present=True, role=ROLES[int(v.roles[j])], valid=ok,
               planner="motion" if p == -2 else ("log" if p < 0 else v.planner_names[p]))
    if not ok:
        return row
    row.update(speed=float(displacement_speed(v, member)[d, j]),
               ttc=float(v.ttc[member, d, j]), collision=bool(v.collision[member, d, j]))
    if j < nc and d >= 1 and v.step_valid is not None and v.step_valid[member, j, d - 1]:
        for t in STEP_TERMS:
            if t in v.step_rewards:
                row[f"step/{t}"] = float(v.step_rewards[t][member, j, d - 1])
    return row


def _num(x: float) -> str:
    return "–" if math.isnan(x) else f"{x:.2f}"


def agent_table_html(rows: Sequence[dict[str, Any]], step: int, dt: float,
                     colors: Sequence[str] = ()) -> str:
    """:func:`agent_rows` as a compact HTML table for the side panel: a caption with the step
    (``step`` frames of ``dt`` s), one header row per agent (id, role) and one row per setup
    under it: setup number (coloured by ``colors[index]``, CSS colours), planner, speed, TTC
    (``hit`` in a collision, ``none`` for no TTC), the :data:`TERM_HEADS` terms; ``–``: no
    value. Column heads carry tooltips (``title``)."""
    e = html.escape
    heads = [("#", "setup (its number in the scene view)"), ("planner", "who drives it"),
             ("v", "speed (m/s) from the displacement over the step"),
             ("TTC", "time to collision (s) at this frame; hit: in a collision"),
             *(TERM_HEADS[t] for t in STEP_TERMS)]
    cell = "padding:1px 3px;text-align:right;white-space:nowrap"
    out = [f"<div style='font-size:12px'><b>Agents at rollout step {int(step)}</b> "
           f"(+{step * dt:.1f} s; reward terms of step {int(step)}: frame {int(step) - 1} "
           f"&rarr; {int(step)})</div>" if step >= 1 else
           f"<div style='font-size:12px'><b>Agents at rollout step {int(step)}</b> "
           "(the window start: no step reward yet)</div>",
           "<table style='border-collapse:collapse;width:100%;font-size:12px'>",
           "<tr>" + "".join(f"<th title='{e(tip)}' style='{cell};border-bottom:1px solid "
                            f"#ccc'>{e(h)}</th>" for h, tip in heads) + "</tr>"]
    for r in rows:
        if r["index"] == 0:
            role = next((x["role"] for x in rows if x["agent"] == r["agent"] and x["role"]),
                        "")
            out.append(f"<tr><td colspan='{len(heads)}' style='padding:3px 3px 0;"
                       f"border-top:1px solid #e5e5e5'><b>{e(r['agent'])}</b> "
                       f"<span style='color:#777'>{e(role)}</span></td></tr>")
        k = int(r["index"])
        color = colors[k % len(colors)] if colors else "inherit"
        num = f"<td style='{cell};color:{e(color)};font-weight:bold'>{k + 1}</td>"
        if not r["present"]:
            out.append(f"<tr>{num}<td colspan='{len(heads) - 1}' style='{cell};"
                       "text-align:left;color:#777'>not in this setup</td></tr>")
            continue
        if not r["valid"]:
            vals = ["–"] * (len(heads) - 2)
        else:
            ttc = ("<span style='color:#c0c'>hit</span>" if r["collision"] else
                   "none" if math.isinf(r["ttc"]) else _num(r["ttc"]))
            vals = [_num(r["speed"]), ttc, *(_num(r[f"step/{t}"]) for t in STEP_TERMS)]
        out.append(f"<tr>{num}<td style='{cell};text-align:left'>{e(r['planner'])}</td>"
                   + "".join(f"<td style='{cell}'>{x}</td>" for x in vals) + "</tr>")
    out.append("</table>")
    return "".join(out)


# ------------------------------------------------------------------------------------------
# deltas and the plot cursor


def delta_text(value: Any, ref: Any) -> str:
    """``value - ref`` as signed text ("+0.12", "-3", "±0"): "" unless both are finite
    numbers (booleans and strings have no delta); integers without decimals."""
    ok = [isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool)
          and math.isfinite(float(x)) for x in (value, ref)]
    if not all(ok):
        return ""
    if all(isinstance(x, int | np.integer) for x in (value, ref)):
        d = int(value) - int(ref)
        return "±0" if d == 0 else f"{d:+d}"
    d = float(value) - float(ref)
    return "±0" if round(d, 2) == 0 else f"{d:+.2f}"


CURSOR_SCALE = "cursor"
"""The uPlot scale of the cursor series of :func:`with_cursor`: give it the fixed range
(0, 1) (``{"cursor": {"range": (0, 1)}}``) so that the line spans the chart's height."""


def fill_gaps(y: np.ndarray, default: float = 0.0) -> np.ndarray:
    """(n,) float64 ``y`` with its non-finite values replaced by the linear interpolation of
    the finite ones (the first and last finite values held towards the ends; ``default``
    everywhere when none is finite): uPlot's auto-ranged scales take no NaN (a NaN breaks the
    whole chart's y range) and a float64 array holds no null."""
    y = np.asarray(y, np.float64)
    ok = np.isfinite(y)
    if ok.all():
        return y.copy()
    if not ok.any():
        return np.full(len(y), float(default))
    idx = np.arange(len(y))
    return np.interp(idx, idx[ok], y[ok])


def with_cursor(x: np.ndarray, ys: Sequence[np.ndarray], step: float
                ) -> tuple[np.ndarray, ...]:
    """uPlot data ``(x', *ys', marker)`` with a vertical line at ``x = step`` (uPlot's aligned
    mode has one x column for all series and takes no vertical lines): the sample where
    ``x == step`` (``x`` (n,) sorted, ``ys`` each (n,)) appears three times and the
    ``marker`` series (on :data:`CURSOR_SCALE`, range (0, 1)) is -1 (below the chart, not
    drawn) except 2 at the middle copy: its line runs up and down the chart's whole height
    there. Without a sample at ``step`` the first one is tripled and the marker stays at -1.
    Every array is (n + 2,) float64."""
    x = np.asarray(x, np.float64)
    if not len(x):
        raise ValueError("with_cursor needs at least one sample")
    hit = np.flatnonzero(x == step)
    j = int(hit[0]) if len(hit) else 0
    idx = np.insert(np.arange(len(x)), j, [j, j])
    marker = np.full(len(idx), -1.0)
    if len(hit):
        marker[j + 1] = 2.0
    return (x[idx], *(np.asarray(y, np.float64)[idx] for y in ys), marker)


__all__ = ["CURSOR_SCALE", "STEP_OVER", "TERM_HEADS", "agent_rows", "agent_table_html",
           "controlled_ids", "delta_text", "diagnostic_series", "displacement_speed",
           "driven_distance", "fill_gaps", "route_progress", "step_term", "with_cursor"]
