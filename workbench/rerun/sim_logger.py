"""Closed-loop simulator recordings: :class:`SimLogger` (the routes of
:func:`maple.eval.sim.run_route`) and :class:`SimRecordingObserver`, the observer
``maple eval --log-rerun`` loads by its spec ``"workbench.rerun.sim_logger:SimRecordingObserver"``
(:mod:`maple.eval.observers`)."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from workbench.rerun.blueprints import TraceTab, framing, sim_blueprint
from workbench.rerun.rollout_logger import (
    RolloutLogger,
    _quat_z,
    _send_blueprint,
    _xyz,
)
from workbench.rerun.schema import (
    APPLICATION_ID,
    BOX_HEIGHT,
    ROLE_COLORS,
    SIM_EVENT_LEVELS,
    sim_route_key,
    world_root,
)

logger = logging.getLogger(__name__)

IMAGINED_ALPHA = 110
"""Opacity (of 255) of the imagined paths: faded beside the simulated boxes."""
_REPLAYED_TYPES = (2, 4)  # AgentType.PEDESTRIAN, AgentType.STATIC: replayed by the simulator


@dataclass
class _SimRoute:
    """The route being recorded: its identity and the steps buffered so far."""

    key: str
    route_id: str
    index: int
    scene_id: str
    root: str
    roles: np.ndarray | None = None
    ids: list[str] | None = None
    sizes: np.ndarray | None = None
    ego: int = 0
    steps: list[tuple[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None,
                      float]] = field(default_factory=list)
    """(step, time, positions (A, 2), yaws (A,), valid (A,), plan (W + 1, 2) or None,
    progress) per buffered step."""


class SimLogger(RolloutLogger):
    """Closed-loop recordings (:func:`maple.eval.sim.run_route`) with the training logger's
    stream handling, map logging, layout and colours.

    Use: ``begin_route(scene, route_id)``; ``run_route(..., on_step=logger.step)``;
    ``end_route(result)``. Steps are buffered per route and sent at ``end_route`` with one
    ``send_columns`` per entity, then the file is flushed, so a killed run leaves every ended
    route complete (and nothing of the route in progress).

    Timelines: ``sim_time`` (duration, ``step * DT`` seconds) and ``route`` (the route's index
    in the file, 0, 1, ...) on all per-step data; ``route`` alone on the route metrics.

    Entity paths (``<S>`` the escaped scene id, ``<r>`` :func:`sim_route_key` of the route id,
    made unique with ``_<n>`` when an id repeats):

    - ``world/<S>/map/...``: the map, static, once per scene (:meth:`log_map`).
    - ``world/<S>/<r>/route``: the route polyline, static.
    - ``world/<S>/<r>/agents``: Boxes3D of the valid agents per step, coloured by role (ego
      red; with ``agents="reactive"`` the vehicles and cyclists the simulator moves blue;
      replayed agents grey), labelled by agent id; components ``slot`` (agent index per box)
      and ``step``.
    - ``world/<S>/<r>/plan``: the plan the ego follows (world, its first point where it was
      made), one strip per step (none before the first plan).
    - ``plots/ego_speed/<r>``, ``plots/progress/<r>``: Scalars per step (m/s, m).
    - ``events/sim``: one TextLog per :class:`~maple.eval.sim.SimEvent` at its time, level
      from :data:`SIM_EVENT_LEVELS`, components ``route_key``, ``kind``, ``step``,
      ``other``.
    - ``world/<S>/<r>/imagined`` (``maple eval --imagine``): at each replan's time the MAPLE
      policy's latent rollout from there, one faded strip per slot (role colour, alpha
      :data:`IMAGINED_ALPHA`) over its T rollout steps, beside the simulated boxes (it stays
      shown until the next replan); component ``step`` (the replan's step).
    - ``plots/imagine/<r>/{ade_ego, ade_reactive, ttc_imagined, ttc_actual}``: Scalars per
      replan: imagined vs simulated ADE (m) of the ego and the reactive agents' mean, the
      ego's minimum TTC (s) imagined and actual (:mod:`maple.eval.imagine`).
    - ``routes/<r>``: static markdown summary (TextDocument) and the values the reader starts
      from (AnyValues: ids, roles, sizes, termination and :data:`ROUTE_METRICS`).
    - ``plots/route_metrics/<name>``: Scalars on the ``route`` timeline, one per route.
    """

    def __init__(self, path: str | Path, *, recording_id: str | None = None,
                 application_id: str = APPLICATION_ID, blueprint: bool = True,
                 scene_spacing: float = 400.0):
        super().__init__(path, recording_id=recording_id, application_id=application_id,
                         blueprint=False, scene_spacing=scene_spacing)
        self._sim_blueprint = bool(blueprint)
        if blueprint:
            _send_blueprint(self.stream, sim_blueprint())
            self.flush()
        self._route: _SimRoute | None = None
        self._routes: set[str] = set()
        self._ended: list[TraceTab] = []
        self._count = 0

    def begin_route(self, scene: Any, route_id: object, *, agents: str = "reactive",
                    index: int | None = None) -> str:
        """Start recording a route of ``scene`` (a :class:`~maple.scene.types.Scene`): logs
        the map (once per scene) and the route polyline. ``agents``: the simulator's agent mode
        (``"reactive"`` or ``"log"``; only the box colours depend on it). ``index``: the
        ``route`` timeline value (default: routes begun so far). A route begun and not ended
        is dropped. Returns the route key ``<r>``."""
        if agents not in ("reactive", "log"):
            raise ValueError(f"agents must be 'reactive' or 'log', got {agents!r}")
        if self._route is not None:
            logger.warning("route %s was not ended; its steps are dropped", self._route.key)
        self.log_map(scene)
        scene_id = str(scene.meta.scene_id)
        key = base = sim_route_key(route_id)
        n = 1
        while key in self._routes:
            n += 1
            key = f"{base}_{n}"
        self._routes.add(key)
        idx = self._count if index is None else int(index)
        self._count += 1
        self._route = r = _SimRoute(key, str(route_id), idx, scene_id, world_root(scene_id, key))
        ag = scene.agents
        types = np.asarray(ag.types, dtype=np.int64)
        r.ego = int(scene.ego_index)
        r.roles = np.where(np.isin(types, _REPLAYED_TYPES) | (agents == "log"), 2, 1)
        r.roles[r.ego] = 0
        route = np.asarray(scene.route, dtype=np.float64)
        if len(route) >= 2:
            self.stream.log(f"{r.root}/route", rr.LineStrips3D(
                [_xyz(route, 0.05)], colors=(60, 200, 90), radii=0.25,
                labels=[f"route {r.route_id}"]), static=True)
        return key

    def step(self, step: int, state: Mapping[str, Any]) -> None:
        """Buffer one simulator step (the ``on_step`` callback of
        :func:`~maple.eval.sim.run_route`)."""
        r = self._route
        if r is None:
            raise RuntimeError("SimLogger.step before begin_route")
        if r.ids is None:
            r.ids = [str(a) for a in state["ids"]]
            r.sizes = np.asarray(state["sizes"], dtype=np.float64).reshape(len(r.ids), 2)
            r.ego = int(state["ego_index"])
            if len(r.roles) != len(r.ids):
                raise ValueError(f"{len(r.ids)} agents in the step, {len(r.roles)} in the scene")
        plan = state.get("plan")
        r.steps.append((int(step), float(state["time"]),
                        np.asarray(state["positions"], dtype=np.float64),
                        np.asarray(state["yaws"], dtype=np.float64),
                        np.asarray(state["valid"], dtype=bool),
                        None if plan is None else np.asarray(plan, dtype=np.float64),
                        float(state["progress"])))

    def end_route(self, result: Any, imagined: Sequence[Any] | None = None,
                  divergence: Any = None) -> str:
        """Send the buffered steps of the route, its events and final metrics (``result`` a
        :class:`~maple.eval.sim.SimResult`), and flush. ``imagined`` / ``divergence``: the
        policy's latent rollouts at its replans and their
        :class:`~maple.eval.imagine.RouteDivergence` (``--imagine``). Returns the route key."""
        r = self._route
        if r is None:
            raise RuntimeError("SimLogger.end_route before begin_route")
        self._route = None
        if r.steps:
            self._log_steps(r, np.asarray(result.speed, dtype=np.float64))
        if imagined:
            self._log_imagined(r, imagined, divergence)
        self._log_events(r, list(result.events))
        self._log_summary(r, result)
        if self._sim_blueprint:
            ego = np.array([s[2][r.ego] if s[4][r.ego] else (np.nan, np.nan)
                            for s in r.steps]).reshape(-1, 2)  # (T, 2) world
            tab = framing(r.key, r.root, world_root(r.scene_id), ego,
                          self._scenes[r.scene_id])
            self._ended.append(dataclasses.replace(tab, imagined=bool(imagined)))
            _send_blueprint(self.stream, sim_blueprint(self._ended))
        self.flush()
        return r.key

    # -- the parts of a route --------------------------------------------------------------

    def _send_sim(self, path: str, index: int, times: np.ndarray, columns: list) -> None:
        times = np.asarray(times, dtype=np.float64)
        idx = [rr.TimeColumn("route", sequence=np.full(len(times), index, dtype=np.int64)),
               rr.TimeColumn("sim_time", duration=times)]
        self.stream.send_columns(path, indexes=idx, columns=columns)

    def _log_steps(self, r: _SimRoute, speed: np.ndarray) -> None:
        step, time, pos, yaw, valid, plans, progress = zip(*r.steps, strict=True)
        steps = np.asarray(step, dtype=np.int64)
        times = np.asarray(time)
        pos, yaw, valid = np.stack(pos), np.stack(yaw), np.stack(valid)  # (T, A, ...)
        assert r.ids is not None and r.sizes is not None and r.roles is not None
        d, a = np.nonzero(valid)
        lengths = valid.sum(1).tolist()
        half = np.concatenate([r.sizes[a] / 2, np.full((len(a), 1), BOX_HEIGHT / 2)], -1)
        labels = np.asarray(r.ids, dtype=object)
        cols = [*rr.Boxes3D.columns(centers=_xyz(pos[d, a], BOX_HEIGHT / 2), half_sizes=half,
                                    quaternions=_quat_z(yaw[d, a]),
                                    colors=ROLE_COLORS[r.roles[a]], labels=labels[a].tolist(),
                                    class_ids=r.roles[a]).partition(lengths),
                *rr.AnyValues.columns(slot=a).partition(lengths),
                *rr.AnyValues.columns(step=steps)]
        self._send_sim(f"{r.root}/agents", r.index, times, cols)
        has = [p is not None and len(p) >= 2 for p in plans]
        if any(has):
            strips = [_xyz(p, 0.2) for p, h in zip(plans, has, strict=True) if h]
            cols = [*rr.LineStrips3D.columns(strips=strips,
                                             colors=ROLE_COLORS[np.zeros(len(strips), int)],
                                             radii=np.full(len(strips), 0.15)).partition(
                        [int(h) for h in has])]
            self._send_sim(f"{r.root}/plan", r.index, times, cols)
        v = np.full(len(steps), np.nan)  # the result's speed at each buffered step
        ok = (steps >= 0) & (steps < len(speed))
        v[ok] = speed[steps[ok]]
        self._send_sim(f"plots/ego_speed/{r.key}", r.index, times,
                       rr.Scalars.columns(scalars=v))
        self._send_sim(f"plots/progress/{r.key}", r.index, times,
                       rr.Scalars.columns(scalars=np.asarray(progress, dtype=np.float64)))

    def _log_imagined(self, r: _SimRoute, imagined: Sequence[Any], div: Any) -> None:
        strips, lengths, colors = [], [], []
        for im in imagined:
            n = 0
            for a in range(im.valid.shape[1]):
                ok = im.valid[:, a]
                if im.agent_ids[a] and ok.sum() >= 2:
                    strips.append(_xyz(im.states[ok, a, :2], 0.15))
                    colors.append((*ROLE_COLORS[int(im.roles[a])], IMAGINED_ALPHA))
                    n += 1
            lengths.append(n)
        times = np.array([float(im.time) for im in imagined])
        steps = np.array([int(im.step) for im in imagined], np.int64)
        cols = [*rr.LineStrips3D.columns(strips=strips, colors=np.asarray(colors, np.uint8)
                                         .reshape(-1, 4), radii=np.full(len(strips), 0.1)
                                         ).partition(lengths),
                *rr.AnyValues.columns(step=steps)]
        self._send_sim(f"{r.root}/imagined", r.index, times, cols)
        if div is None or not div.per_replan:
            return
        per = div.per_replan
        roles = [np.asarray(im.roles) for im in imagined]
        series = {
            "ade_ego": [float(p.ade[0]) for p in per],
            "ade_reactive": [float(np.nanmean(p.ade[ro == 1])) if np.isfinite(p.ade[ro == 1])
                             .any() else np.nan for p, ro in zip(per, roles, strict=True)],
            "ttc_imagined": [p.ttc_imagined for p in per],
            "ttc_actual": [p.ttc_actual for p in per]}
        for name, vals in series.items():
            self._send_sim(f"plots/imagine/{r.key}/{name}", r.index, times,
                           rr.Scalars.columns(scalars=np.asarray(vals, np.float64)))

    def _log_events(self, r: _SimRoute, events: list) -> None:
        if not events:
            return
        text = [f"{e.kind}" + (f": {e.other}" if e.other else "") + f" at {e.time:.1f} s "
                f"(step {e.step}) [{r.key}, scene {r.scene_id}]" for e in events]
        cols = [*rr.TextLog.columns(text=text,
                                    level=[SIM_EVENT_LEVELS.get(e.kind, "WARN") for e in events]),
                *rr.AnyValues.columns(route_key=[r.key] * len(events),
                                      kind=[str(e.kind) for e in events],
                                      step=[int(e.step) for e in events],
                                      other=[e.other or "" for e in events])]
        self._send_sim("events/sim", r.index, np.array([float(e.time) for e in events]), cols)

    def _log_summary(self, r: _SimRoute, result: Any) -> None:
        metrics = {"route_completion": float(result.route_completion),
                   "progress": float(result.progress), "route_length": float(result.route_length),
                   "driven": float(result.driven),
                   "off_route_share": float(result.off_route_share),
                   "time_budget": float(result.time_budget),
                   "num_events": float(len(result.events))}
        kinds: dict[str, int] = {}
        for e in result.events:
            kinds[str(e.kind)] = kinds.get(str(e.kind), 0) + 1
        ids = r.ids if r.ids is not None else []
        sizes = r.sizes if r.sizes is not None else np.zeros((0, 2))
        rows = "\n".join(f"| {k} | {v:.3f} |" for k, v in metrics.items())
        md = (f"**{r.key}** (route {r.index}), scene `{r.scene_id}`: **{result.termination}**"
              f", {len(r.steps)} steps\n\n| metric | value |\n|---|---|\n{rows}\n\n"
              + ("events: " + ", ".join(f"{k} x{v}" for k, v in sorted(kinds.items()))
                 if kinds else "no events"))
        self.stream.log(f"routes/{r.key}", rr.TextDocument(md, media_type=rr.MediaType.MARKDOWN),
                        rr.AnyValues(key=r.key, route_id=r.route_id, index=r.index,
                                     scene=r.scene_id, world=r.root, ego_index=r.ego,
                                     agent_ids=ids, roles=np.asarray(r.roles, np.int64),
                                     sizes=np.asarray(sizes, np.float64).reshape(-1),
                                     steps=len(r.steps), termination=str(result.termination),
                                     **metrics), static=True)
        for name, value in metrics.items():
            self.stream.send_columns(
                f"plots/route_metrics/{name}",
                indexes=[rr.TimeColumn("route", sequence=[r.index])],
                columns=rr.Scalars.columns(scalars=[value]))


class SimRecordingObserver:
    """The eval observer (:class:`maple.eval.observers.EvalObserver`) of ``maple eval
    --log-rerun``: records every route outcome (its scene, kept steps and result) to ``path``
    through a :class:`SimLogger`. The recording is written to a temporary file beside ``path``
    (:func:`maple.fileio.new_temp`) and renamed over it at :meth:`on_end`, so ``path`` is only
    ever a complete recording; :meth:`on_abort` drops the temporary file."""

    def __init__(self, path: str | Path):
        from maple.fileio import new_temp

        self.path = Path(path)
        self._tmp: Path | None = new_temp(self.path)
        self._log: SimLogger | None = SimLogger(self._tmp)
        self._count = 0

    def on_route(self, outcome: Any) -> None:
        """One route's outcome (:class:`~maple.eval.runner.RouteOutcome`, with its steps)."""
        if self._log is None:
            raise RuntimeError("SimRecordingObserver.on_route after on_end")
        self._log.begin_route(outcome.scene, outcome.record.route_id, index=self._count)
        self._count += 1
        for k, state in enumerate(outcome.steps or []):
            self._log.step(k, state)
        self._log.end_route(outcome.result, getattr(outcome, "imagined", None),
                            getattr(outcome, "divergence", None))

    def on_end(self) -> None:
        """Close the recording and move it to ``path``."""
        from maple.fileio import replace_temp

        log, tmp, self._log, self._tmp = self._log, self._tmp, None, None
        if log is None or tmp is None:
            return
        try:
            log.close()
            replace_temp(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)

    def on_abort(self) -> None:
        """Drop the unfinished recording (``path`` is left as it was)."""
        log, tmp, self._log, self._tmp = self._log, self._tmp, None, None
        if log is not None:
            log.close()
        if tmp is not None:
            tmp.unlink(missing_ok=True)


__all__ = ["IMAGINED_ALPHA", "SimLogger", "SimRecordingObserver"]
