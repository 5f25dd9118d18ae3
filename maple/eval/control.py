"""The simulated ego: kinematic bicycle dynamics and the plan-tracking controller (pure pursuit
steering, PI speed loop). World frame, metres, seconds, radians."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maple.eval.simconfig import SimConfig
from maple.geometry.planar import arc_length, from_frame, point_at, project, to_frame, wrap_angle
from maple.scene.types import DT


def bicycle_step(state: np.ndarray, steer: float, accel: float, cfg: SimConfig,
                 dt: float = DT) -> np.ndarray:
    """Kinematic bicycle (centre of the box at mid-wheelbase): ``state`` ``[x, y, yaw, speed,
    accel]`` -> next state; ``steer`` (rad, already limited) and ``accel`` (m/s^2, clipped here,
    speed kept >= 0)."""
    x, y, yaw, v = state[:4]
    a = float(np.clip(accel, -cfg.max_decel, cfg.max_accel))
    v1 = max(v + a * dt, 0.0)
    vm = 0.5 * (v + v1)
    beta = np.arctan(0.5 * np.tan(steer))
    yaw1 = yaw + vm / (0.5 * cfg.wheelbase) * np.sin(beta) * dt
    ym = yaw + 0.5 * (yaw1 - yaw) + beta
    out = np.array([x + vm * np.cos(ym) * dt, y + vm * np.sin(ym) * dt,
                    float(wrap_angle(yaw1)), v1, (v1 - v) / dt])
    return out


@dataclass
class WorldPlan:
    """A plan in world coordinates: ``points`` (W + 1, 2) starting at the ego's position when it
    was made, ``times`` (W + 1,) seconds after ``t0``, ``cum`` arc length (W + 1,).

    What the controller reads at every step is derived once, when the plan is made: the
    segment speeds and their mid times (:meth:`speed_at`) and the pure-pursuit polyline
    (:meth:`pursuit_path`). Treat a plan as immutable."""

    points: np.ndarray
    times: np.ndarray
    cum: np.ndarray
    t0: float
    _seg_speed: np.ndarray = field(init=False, repr=False)
    _seg_mid: np.ndarray = field(init=False, repr=False)
    _pursuit: tuple[np.ndarray, np.ndarray] | None = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._seg_speed = np.diff(self.cum) / np.diff(self.times)
        self._seg_mid = 0.5 * (self.times[1:] + self.times[:-1])
        self._pursuit = None
        if len(self.points) >= 2:
            d_end = self.points[-1] - self.points[-2]
            n_end = np.linalg.norm(d_end)
            if n_end > 1e-6:
                self._pursuit = self._extended(d_end / n_end)

    @staticmethod
    def from_ego(waypoints: np.ndarray, pose: np.ndarray, waypoint_dt: float, t0: float):
        wp = np.asarray(waypoints, float).reshape(-1, 2)
        pts = np.concatenate([pose[None, :2], from_frame(wp, pose)], 0)
        times = np.arange(len(pts)) * waypoint_dt
        return WorldPlan(pts, times, arc_length(pts), t0)

    def speed_at(self, tau: float) -> float:
        """The plan's speed (m/s) ``tau`` s after it was made (segment means, interpolated)."""
        return float(np.interp(tau, self._seg_mid, self._seg_speed))

    def _extended(self, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate([self.points, self.points[-1:] + 50.0 * direction], 0)
        return pts, arc_length(pts)

    def pursuit_path(self, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(points (W + 2, 2), arc length (W + 2,))``: the plan extended 50 m along its last
        segment (along ``heading`` (2,), the ego's unit heading, where that segment has no
        length), for pure pursuit past the plan's end."""
        return self._pursuit if self._pursuit is not None else self._extended(heading)


@dataclass
class ControllerState:
    steer: float = 0.0
    integral: float = 0.0


def track_plan(state: np.ndarray, plan: WorldPlan, t: float, ctrl: ControllerState,
               cfg: SimConfig, dt: float = DT) -> tuple[float, float]:
    """Pure pursuit + PI speed control: ``(steer rad, accel m/s^2)``; updates ``ctrl``."""
    x, y, yaw, v = state[:4]
    h = np.array([np.cos(yaw), np.sin(yaw)])
    pos = np.array([x, y])
    tau = t - plan.t0
    total = float(plan.cum[-1])
    # speed: the plan's speed now, corrected by where the plan says we should be
    s_ego = project(pos, plan.points, plan.cum)[0] if total > 1e-3 else 0.0
    s_ref = float(np.interp(tau, plan.times, plan.cum))
    v_plan = plan.speed_at(tau + 0.5 * dt)
    v_ref = max(v_plan + np.clip(cfg.position_gain * (s_ref - s_ego), -2.0, 2.0), 0.0)
    err = v_ref - v
    if v_ref < 0.05 and v < 0.5:
        accel, ctrl.integral = -v / dt, 0.0  # hold at standstill
    else:
        ctrl.integral = float(np.clip(ctrl.integral + err * dt, -5.0, 5.0))
        a_ff = (plan.speed_at(tau + dt) - plan.speed_at(tau)) / dt
        accel = cfg.speed_kp * err + cfg.speed_ki * ctrl.integral + a_ff
    # steering: pure pursuit from the rear axle on the plan (extended along its last segment)
    steer = ctrl.steer
    if total > 0.5:
        pts, cum = plan.pursuit_path(h)
        rear = pos - 0.5 * cfg.wheelbase * h
        s_rear = project(rear, pts, cum)[0]
        ld = cfg.lookahead_min + cfg.lookahead_gain * v
        target = point_at(cum, pts, s_rear + ld)
        loc = to_frame(target[None], np.array([*rear, yaw]))[0]
        dist = max(float(np.hypot(*loc)), 1e-3)
        alpha = np.arctan2(loc[1], loc[0])
        steer = float(np.arctan(2.0 * cfg.wheelbase * np.sin(alpha) / dist))
    steer = float(np.clip(steer, ctrl.steer - cfg.max_steer_rate * dt,
                          ctrl.steer + cfg.max_steer_rate * dt))
    ctrl.steer = float(np.clip(steer, -cfg.max_steer, cfg.max_steer))
    return ctrl.steer, float(accel)
