"""Physical bounds of a scene (:mod:`maple.limits`): finite but absurd values are refused.

:func:`check_scene_bounds` is called by :func:`~maple.scene.types.validate_scene`, so it holds
for scene files, imported real data, generated scenes and edited ones alike. Each failure is a
:class:`~maple.errors.SceneFormatError` naming the field (down to agent and step), the value,
the limit and the variable that raises it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from maple.errors import SceneFormatError
from maple.limits import Limits, current, how_to_raise

if TYPE_CHECKING:
    from maple.scene.types import Scene

def _fail(field: str, what: str, value: float, bound: str, limit: str) -> SceneFormatError:
    """``<field>: <value> is beyond the limit <what> <= <bound> (raise it with ...)``."""
    return SceneFormatError(f"{value:.6g} is beyond the limit {what} <= {bound} "
                            f"({how_to_raise(limit)})", field=field)


def check_count(field: str, n: int, limit: str, lim: Limits | None = None) -> None:
    """Refuses a count ``n`` (agents, steps, agents x steps) above limit ``limit``; cheap, so
    loaders call it before building arrays."""
    lim = lim or current()
    cap = getattr(lim, limit)
    if n > cap:
        raise SceneFormatError(f"{n:,} is more than the limit of {cap:,} "
                               f"({how_to_raise(limit)})", field=field)


def check_dt(dt: float, lim: Limits | None = None) -> None:
    """Refuses a time step outside ``min_dt_s .. max_dt_s`` (field ``meta.dt``)."""
    lim = lim or current()
    if not (lim.min_dt_s <= dt <= lim.max_dt_s):
        raise SceneFormatError(f"time step {dt:.6g} s is outside {lim.min_dt_s:g} .. "
                               f"{lim.max_dt_s:g} s (raise the bounds with "
                               "MAPLE_MIN_DT_S / MAPLE_MAX_DT_S)", field="meta.dt")


def check_steps(n: int, lim: Limits | None = None) -> None:
    """Refuses a step count outside ``1 .. max_steps`` (field ``num_steps``)."""
    lim = lim or current()
    if n < 1:
        raise SceneFormatError(f"must be at least 1, got {n}", field="num_steps")
    check_count("num_steps", n, "max_steps", lim)


def _points(arr: np.ndarray, field: str, lim: Limits) -> None:
    a = np.asarray(arr, dtype=np.float64)
    if a.size == 0:
        return
    over = np.abs(a) > lim.max_abs_position_m
    if np.any(over):
        idx = np.argwhere(over)[0].tolist()
        where = "".join(f"[{i}]" for i in idx[:-1]) if a.ndim > 1 else ""
        axis = "xy"[idx[-1]] if a.shape[-1] == 2 else ""
        raise _fail(f"{field}{where}", f"|{axis}|", float(a[tuple(idx)]),
                    f"{lim.max_abs_position_m:g} m", "max_abs_position_m")


def check_scene_bounds(scene: Scene, lim: Limits | None = None) -> None:
    """Every physical field of ``scene`` within :class:`~maple.limits.Limits` (shapes and
    finiteness are checked before, by ``validate_scene``)."""
    lim = lim or current()
    m, ag = scene.map, scene.agents
    check_dt(float(scene.meta.dt), lim)
    check_steps(ag.num_steps, lim)
    check_count("agents", ag.num_agents, "max_agents", lim)
    check_count("agents x num_steps", ag.num_agents * ag.num_steps, "max_agent_steps", lim)

    for i, lane in enumerate(m.lanes):
        f = f"map.lanes[{i}]"
        for name in ("centerline", "left_boundary", "right_boundary"):
            _points(getattr(lane, name), f"{f}.{name}", lim)
        if lane.speed_limit > lim.max_speed_mps:
            raise _fail(f + ".speed_limit", "speed limit", float(lane.speed_limit),
                        f"{lim.max_speed_mps:g} m/s", "max_speed_mps")
    for name in ("road_edges", "drivable_areas", "crosswalks"):
        for i, p in enumerate(getattr(m, name)):
            _points(p, f"map.{name}[{i}]", lim)
    for i, sl in enumerate(m.stop_lines):
        _points(sl.points, f"map.stop_lines[{i}].points", lim)
    for i, tl in enumerate(m.traffic_lights):
        _points(tl.position, f"map.traffic_lights[{i}].position", lim)
        _points(tl.stop_point, f"map.traffic_lights[{i}].stop_point", lim)
    for i, ss in enumerate(m.stop_signs):
        _points(ss.position, f"map.stop_signs[{i}].position", lim)
    _points(scene.route, "ego.route", lim)
    if scene.goal is not None:
        for i, p in enumerate(scene.goal.polygons):
            _points(p, f"goal.polygons[{i}]", lim)
        for name in ("step_start", "step_end"):
            if getattr(scene.goal, name) > lim.max_steps:
                raise _fail(f"goal.{name}", "step", getattr(scene.goal, name),
                            f"{lim.max_steps:,}", "max_steps")

    for name, arr in (("length", ag.length), ("width", ag.width)):
        over = np.asarray(arr) > lim.max_size_m
        if np.any(over):
            i = int(np.argwhere(over)[0][0])
            raise _fail(f"agents[{i}].{name}", name, float(arr[i]), f"{lim.max_size_m:g} m",
                        "max_size_m")
    if np.any(ag.planner >= lim.max_planners):
        i = int(np.argwhere(ag.planner >= lim.max_planners)[0][0])
        raise SceneFormatError(f"planner id {int(ag.planner[i])} is outside the pool "
                               f"(0 .. {lim.max_planners - 1}, or -1 by behavior; "
                               f"{how_to_raise('max_planners')})", field=f"agents[{i}].planner")
    st = ag.states  # invalid steps too: a consumer that interpolates may read them
    for k, name, cap, limit, unit in (
            (0, "x", lim.max_abs_position_m, "max_abs_position_m", "m"),
            (1, "y", lim.max_abs_position_m, "max_abs_position_m", "m"),
            (2, "yaw", lim.max_abs_yaw_rad, "max_abs_yaw_rad", "rad"),
            (3, "speed", lim.max_speed_mps, "max_speed_mps", "m/s"),
            (4, "accel", lim.max_accel_mps2, "max_accel_mps2", "m/s^2")):
        over = np.abs(st[:, :, k]) > cap
        if np.any(over):
            i, s = (int(v) for v in np.argwhere(over)[0])
            raise _fail(f"agents[{i}].{name}[{s}]", f"|{name}|", float(st[i, s, k]),
                        f"{cap:g} {unit}", limit)
