"""The ego planner's route-following anchor (``ModelConfig.ego_anchor = "route"``).

Every planner decodes a *residual* to an anchor trajectory, so that an untrained decoder (its
output layer starts near zero, :data:`maple.model.planner.OUTPUT_INIT_SCALE`) already drives
the anchor. The paper states no anchor; the rollout's default for reactive agents and the
background is constant velocity (their reference is their logged path, which would leak their
future). For the ego the input route (the route lanes' centreline, what a route planner gives)
and its lanes' speed limits are inputs, so its anchor can follow them:

- the allowed speed along the route is the lane's limit, lowered in curves to
  ``sqrt(lateral_accel / curvature)`` and ahead of slower parts to what a comfortable
  deceleration ``decel`` reaches (a backward pass over the route points);
- from the ego's current speed the anchor speeds up at ``accel`` or slows down at ``decel``
  towards the allowed speed at its position, waypoint by waypoint;
- its points lie on the route at the arc lengths reached, with the ego's current lateral
  offset from the route fading out over ``lateral_s`` seconds (a smoothstep).

At rest it moves off (the constant-velocity anchor stays put), and on a curve it follows the
route (the constant-velocity anchor goes straight on): the residual the planner has to learn
is what the scene asks for beyond the route (braking for a leader, a red light, giving way;
passing an obstacle), not the route itself.

Shapes: N rows (samples x group members), Q route points, W waypoints. Everything in the
sample's ego frame at t unless said otherwise; metres, seconds, m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from maple.geometry import project_to_polyline


@dataclass
class RouteProfile:
    """A route prepared once per rollout: ``points`` (N, Q, 2), ``cum`` (N, Q) arc length,
    ``tangent`` / ``normal`` (N, Q, 2) unit vectors at each point (of the segment after it; the
    last point repeats the last segment's), ``v_safe`` (N, Q) the allowed speed (limit, curve
    and look-ahead braking)."""

    points: Tensor
    cum: Tensor
    tangent: Tensor
    normal: Tensor
    v_safe: Tensor


def route_profile(route: Tensor, limit: Tensor, *, lateral_accel: float, decel: float
                  ) -> RouteProfile:
    """:class:`RouteProfile` of routes (N, Q, 2) with their speed limits (N, Q) (m/s)."""
    route = route.detach().float()
    seg = route[:, 1:] - route[:, :-1]  # (N, Q - 1, 2)
    seg_len = seg.norm(dim=-1)
    ok = seg_len > 1e-6
    cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(-1)], -1)
    head = torch.atan2(seg[..., 1], seg[..., 0])
    # carry the last usable heading over zero-length segments (a route clamped at its end)
    for k in range(1, head.shape[1]):
        head[:, k] = torch.where(ok[:, k], head[:, k], head[:, k - 1])
    dh = torch.remainder(head[:, 1:] - head[:, :-1] + torch.pi, 2 * torch.pi) - torch.pi
    ds = 0.5 * (seg_len[:, 1:] + seg_len[:, :-1])
    kappa = torch.where(ds > 1e-3, dh.abs() / ds.clamp(min=1e-3), torch.zeros_like(dh))
    kappa = torch.cat([kappa[:, :1], kappa, kappa[:, -1:]], 1)  # (N, Q): the ends repeated
    kappa = torch.nn.functional.avg_pool1d(kappa[:, None], 3, 1, 1, count_include_pad=False)[:, 0]
    v = torch.minimum(limit.float(), (lateral_accel / kappa.clamp(min=1e-4)).sqrt())
    out = [v[:, -1]]
    for k in range(v.shape[1] - 2, -1, -1):  # comfortable braking ahead of slower parts
        reach = (out[-1] ** 2 + 2 * decel * seg_len[:, k]).sqrt()
        out.append(torch.minimum(v[:, k], reach))
    v_safe = torch.stack(out[::-1], 1)
    t = torch.stack([torch.cos(head), torch.sin(head)], -1)
    tangent = torch.cat([t, t[:, -1:]], 1)
    normal = torch.stack([-tangent[..., 1], tangent[..., 0]], -1)
    return RouteProfile(route, cum, tangent, normal, v_safe)


def _interp(cum: Tensor, values: Tensor, s: Tensor) -> Tensor:
    """Values (N, Q, ...) at arc lengths ``s`` (N, W) on each row's ``cum`` (N, Q): linear
    between points, the end values held beyond the ends."""
    Q = cum.shape[1]
    s = s.clamp(min=0.0)
    hi = torch.searchsorted(cum.contiguous(), s.contiguous(), right=True).clamp(1, Q - 1)
    lo = hi - 1
    c0, c1 = cum.gather(1, lo), cum.gather(1, hi)
    u = ((s - c0) / (c1 - c0).clamp(min=1e-6)).clamp(0.0, 1.0)
    if values.dim() == 2:
        v0, v1 = values.gather(1, lo), values.gather(1, hi)
        return v0 + u * (v1 - v0)
    idx = lambda i: i[..., None].expand(*i.shape, values.shape[-1])  # noqa: E731
    v0, v1 = values.gather(1, idx(lo)), values.gather(1, idx(hi))
    return v0 + u[..., None] * (v1 - v0)


def route_anchor(profile: RouteProfile, pose: Tensor, speed: Tensor, times: Tensor, *,
                 accel: float, decel: float, lateral_s: float) -> Tensor:
    """The anchor waypoints (N, W, 2) in the sample's ego frame of egos at ``pose`` (N, 3)
    ``[x, y, yaw]`` with ``speed`` (N,), at waypoint ``times`` (N, W) seconds ahead (module
    docstring). Beyond the route's end the points go on along its last direction."""
    pose, speed, times = pose.detach().float(), speed.detach().float(), times.float()
    proj = project_to_polyline(pose[:, :2], profile.points)
    s0, lat0 = proj.arc_length, proj.lateral
    end = profile.cum[:, -1]
    v, s = speed.clamp(min=0.0), s0
    t_prev = torch.zeros_like(s0)
    ss = []
    for k in range(times.shape[1]):
        dt = times[:, k] - t_prev
        target = _interp(profile.cum, profile.v_safe, s[:, None])[:, 0]
        v_new = torch.minimum(torch.maximum(target, v - decel * dt), v + accel * dt)
        v_new = v_new.clamp(min=0.0)
        s = s + 0.5 * (v + v_new) * dt
        v, t_prev = v_new, times[:, k]
        ss.append(s)
    s_all = torch.stack(ss, 1)  # (N, W)
    on = s_all.clamp(max=end[:, None])
    base = _interp(profile.cum, profile.points, on)
    tangent = _interp(profile.cum, profile.tangent, on)
    normal = torch.stack([-tangent[..., 1], tangent[..., 0]], -1)
    tangent = tangent / tangent.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    normal = normal / normal.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    base = base + (s_all - on)[..., None] * tangent  # beyond the end: straight on
    u = (times / max(lateral_s, 1e-3)).clamp(0.0, 1.0)
    fade = 1.0 - u * u * (3.0 - 2.0 * u)
    return base + (lat0[:, None] * fade)[..., None] * normal


__all__ = ["RouteProfile", "route_anchor", "route_profile"]
