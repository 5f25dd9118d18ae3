"""Viewer layouts stored in the recordings: one function per view set (rerun's habit).

Training and workbench recordings (:func:`default_blueprint`) open on the ``rollout_step``
timeline, simulator recordings (:func:`sim_blueprint`) on ``sim_time``. Every trace (every
route) has a tab of its own: a top-down view of its scene's map and its own agents only, the
camera on the ego's start, beside its plots, so that two traces (setups of one scene share
its map, and every trace shares the ``rollout_step`` axis) are never drawn over each other;
a text view shows one document (one trace's planner table, one route's summary), never a
folder of them. The writers send the layout again with a new tab as each trace (route) ends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rerun.blueprint as rrb

from workbench.rerun.schema import DEFAULT_TIMELINE, SIM_TIMELINE, planner_table_path

MAX_TRACE_TABS = 8
"""The newest traces (routes) that get a tab; older ones stay in the data."""
MIN_CAMERA_HEIGHT = 60.0
"""Metres above the ground of a tab's top-down camera, at least."""


@dataclass(frozen=True)
class TraceTab:
    """What a tab shows: trace (route) ``key``, ``root`` the entity of its agents
    (``world/<S>/<k>``), ``scene`` its scene's entity (``world/<S>``, whose ``map`` it shows),
    ``focus`` (x, y) where the camera looks, in the view's coordinates (the scene layout's
    translation included) and ``span`` (m) the extent to keep in sight (see :func:`framing`)."""

    key: str
    root: str
    scene: str
    focus: tuple[float, float]
    span: float = 0.0
    imagined: bool = False
    """A simulator route with the policy's imagined rollouts (``maple eval --imagine``)."""


def framing(key: str, root: str, scene: str, path: np.ndarray, offset: np.ndarray
            ) -> TraceTab:
    """The tab of a trace (route) whose ego drives ``path`` (T, 2) world (NaN: invalid), in a
    scene placed at ``offset`` (2,): looking down on the middle of the ego's path, high
    enough to see all of it."""
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    path = path[np.isfinite(path).all(1)]
    if not len(path):
        return TraceTab(key, root, scene, (float(offset[0]), float(offset[1])))
    lo, hi = path.min(0), path.max(0)
    mid = (lo + hi) / 2 + np.asarray(offset, dtype=np.float64)
    return TraceTab(key, root, scene, (float(mid[0]), float(mid[1])),
                    float(np.max(hi - lo)))


def top_down_view(tab: TraceTab | None = None) -> rrb.Spatial3DView:
    """The world from above; with ``tab``: its scene's map and its agents only, looking down
    on ``tab.focus``."""
    x, y = tab.focus if tab is not None else (0.0, 0.0)
    height = max(MIN_CAMERA_HEIGHT, 1.2 * tab.span + 30.0) if tab is not None else 250.0
    eye = rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=[x, y - 1.0, height],
                            look_target=[x, y, 0.0], eye_up=[0.0, 0.0, 1.0])
    if tab is None:
        return rrb.Spatial3DView(name="Top-down", origin="world", eye_controls=eye)
    return rrb.Spatial3DView(name=f"Top-down {tab.key}", origin="world", eye_controls=eye,
                             contents=["+ world", f"+ {tab.scene}/map/**", f"+ {tab.root}/**"])


def trace_plots(key: str) -> rrb.Vertical:
    """One trace ``key``: TTC per agent, minimum TTC, per-step rewards and its planner table."""
    return rrb.Vertical(
        rrb.TimeSeriesView(name=f"TTC (s) {key}", origin=f"plots/ttc/{key}"),
        rrb.TimeSeriesView(name=f"Minimum TTC (s) {key}", origin=f"plots/ttc_min/{key}"),
        rrb.TimeSeriesView(name=f"Rewards per step {key}", origin=f"plots/reward_step/{key}"),
        rrb.TextDocumentView(name=f"Planners {key}", origin=planner_table_path(key)),
        row_shares=[3, 2, 2, 2])


def trace_tab(tab: TraceTab) -> rrb.Horizontal:
    """A trace's tab: its top-down view and its plots."""
    return rrb.Horizontal(top_down_view(tab), trace_plots(tab.key), column_shares=[3, 2],
                          name=tab.key)


def run_views() -> rrb.Vertical:
    """Across traces: rewards per rollout, losses and metrics (``train_step``), events."""
    return rrb.Vertical(
        rrb.Tabs(rrb.TimeSeriesView(name="Rewards per rollout", origin="plots/reward"),
                 rrb.TimeSeriesView(name="Losses (train_step)", origin="losses"),
                 rrb.TimeSeriesView(name="Metrics (train_step)", origin="metrics")),
        rrb.TextLogView(name="Events", origin="events"))


def _tabs(views: list[rrb.Horizontal]) -> rrb.Tabs | rrb.Spatial3DView:
    if not views:  # nothing logged yet: the maps
        return top_down_view()
    return rrb.Tabs(*views, active_tab=len(views) - 1)


def default_blueprint(tabs: Sequence[TraceTab] = ()) -> rrb.Blueprint:
    """A tab per trace of ``tabs`` (the newest :data:`MAX_TRACE_TABS`; none: the top-down view
    of everything); rewards, losses and events; the time panel on ``rollout_step``."""
    main = _tabs([trace_tab(t) for t in list(tabs)[-MAX_TRACE_TABS:]])
    return rrb.Blueprint(rrb.Horizontal(main, run_views(), column_shares=[5, 2]),
                         rrb.TimePanel(timeline=DEFAULT_TIMELINE, state="expanded"),
                         collapse_panels=False)


def route_plots(key: str, imagined: bool = False) -> rrb.Vertical:
    """One route ``key`` (:func:`~workbench.rerun.schema.sim_route_key`): ego speed, progress,
    with ``imagined`` the imagination vs reality plots, and its summary."""
    views = [
        rrb.TimeSeriesView(name=f"Ego speed (m/s) {key}", origin=f"plots/ego_speed/{key}"),
        rrb.TimeSeriesView(name=f"Route progress (m) {key}", origin=f"plots/progress/{key}")]
    if imagined:
        views.append(rrb.TimeSeriesView(name=f"Imagined vs simulated {key}",
                                        origin=f"plots/imagine/{key}"))
    views.append(rrb.TextDocumentView(name=f"Summary {key}", origin=f"routes/{key}"))
    return rrb.Vertical(*views, row_shares=[2, 2, *([2] if imagined else []), 3])


def route_tab(tab: TraceTab) -> rrb.Horizontal:
    """A route's tab: its top-down view and its plots."""
    return rrb.Horizontal(top_down_view(tab), route_plots(tab.key, tab.imagined),
                          column_shares=[3, 2], name=tab.key)


def sim_views() -> rrb.Vertical:
    """Across routes: the final route metrics (``route`` timeline) and the event log."""
    return rrb.Vertical(rrb.TimeSeriesView(name="Route metrics (route)",
                                           origin="plots/route_metrics"),
                        rrb.TextLogView(name="Events", origin="events"))


def sim_blueprint(tabs: Sequence[TraceTab] = ()) -> rrb.Blueprint:
    """A tab per route of ``tabs`` (the newest :data:`MAX_TRACE_TABS`); route metrics and
    events; the time panel on ``sim_time``."""
    main = _tabs([route_tab(t) for t in list(tabs)[-MAX_TRACE_TABS:]])
    return rrb.Blueprint(rrb.Horizontal(main, sim_views(), column_shares=[5, 2]),
                         rrb.TimePanel(timeline=SIM_TIMELINE, state="expanded"),
                         collapse_panels=False)


__all__ = ["MAX_TRACE_TABS", "MIN_CAMERA_HEIGHT", "TraceTab", "default_blueprint", "framing",
           "route_plots",
           "route_tab", "run_views", "sim_blueprint", "sim_views", "top_down_view",
           "trace_plots", "trace_tab"]
