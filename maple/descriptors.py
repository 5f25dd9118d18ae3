"""Behavior-descriptor components of controlled agents' rollout trajectories (paper, appendix
"Diversity Reward"): raw quantities, each with a valid mask.

Shapes: N rollouts, C controlled agents, R = T + 1 rollout frames (d = 0 is the current frame),
M map segments, P points per segment. Agent tensors are (N, C, R) (positions (N, C, R, 2)),
map tensors (N, M) or (N, M, P, 2), light states (N, M, R). Every function is batched in torch
with no Python loop over agents, frames or segments, and works under any grad mode.

Thresholds are required keyword arguments; their defaults live in one place,
:class:`maple.rewards.RewardConfig`, which also normalises these raw values into the descriptor
(:func:`maple.rewards.behavior_descriptor`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from maple.geometry import polyline_lengths, project_to_polyline, wrap_angle
from maple.scene.types import LightState

END_EPS = 1e-3  # metres: a projection this close to a lane's end point counts as "at the end"


class MapProjection(NamedTuple):
    """Every agent position projected onto every map centerline segment.

    ``arc_length``, ``lateral``, ``heading``, ``segment``, ``distance``: (N, C, R, M) as in
    :class:`~maple.geometry.PolylineProjection` (``distance`` is ``inf`` for padded segments,
    ``lateral`` positive left of the segment's direction, ``segment`` the nearest piece i between
    points i and i + 1). ``length``: (N, M) total length of each segment.
    """

    arc_length: Tensor
    lateral: Tensor
    heading: Tensor
    segment: Tensor
    distance: Tensor
    length: Tensor


class LaneEnds(NamedTuple):
    """Which segments start / end their lane, (N, M) bool each (False for padding).

    A lane is split into in-order segments sharing a lane id. ``is_last`` marks a segment whose
    end point is not the start point (within ``joint_tol``) of another segment with the same
    lane id; ``is_first`` one whose start point is no such segment's end point.
    """

    is_first: Tensor
    is_last: Tensor


def project_to_map(positions: Tensor, map_points: Tensor, map_mask: Tensor) -> MapProjection:
    """Project positions (N, C, R, 2) onto centerlines (N, M, P, 2) with ``map_mask`` (N, M).

    Memory grows as N C R M P (one broadcast projection).
    """
    P = map_points.shape[-2]
    seg_valid = map_mask[:, None, None, :, None].expand(-1, -1, -1, -1, P)  # (N, 1, 1, M, P)
    p = project_to_polyline(positions[..., None, :], map_points[:, None, None], seg_valid)
    length = polyline_lengths(map_points)[..., -1]  # (N, M)
    return MapProjection(p.arc_length, p.lateral, p.heading, p.segment, p.distance, length)


def lane_ends(map_points: Tensor, map_mask: Tensor, map_lane_id: Tensor,
              *, joint_tol: float) -> LaneEnds:
    """The :class:`LaneEnds` of segments (N, M, P, 2) grouped by ``map_lane_id`` (N, M)."""
    start, end = map_points[..., 0, :], map_points[..., -1, :]  # (N, M, 2)
    gap = (end[:, :, None, :] - start[:, None, :, :]).norm(dim=-1)  # (N, M, M): end m, start m'
    ok = map_mask & (map_lane_id >= 0)
    M = map_mask.shape[-1]
    not_self = ~torch.eye(M, dtype=torch.bool, device=map_mask.device)
    joint = ((gap < joint_tol) & (map_lane_id[:, :, None] == map_lane_id[:, None, :])
             & ok[:, :, None] & ok[:, None, :] & not_self)  # (N, M, M): m continues into m'
    return LaneEnds(is_first=ok & ~joint.any(-2), is_last=ok & ~joint.any(-1))


def half_widths(map_points: Tensor, map_left: Tensor, map_right: Tensor, map_has_bounds: Tensor,
                *, no_bounds: float) -> tuple[Tensor, Tensor]:
    """Left and right half widths at every centerline point, (N, M, P) each: the distance from
    the centerline point to the boundary point of the same index, or ``no_bounds`` metres where
    the segment has no boundaries."""
    left = (map_left - map_points).norm(dim=-1)
    right = (map_right - map_points).norm(dim=-1)
    fallback = torch.full_like(left, no_bounds)
    hb = map_has_bounds[..., None]
    return torch.where(hb, left, fallback), torch.where(hb, right, fallback)


def _gather_m(x: Tensor, index: Tensor) -> Tensor:
    """Pick ``x`` (N, C, R, M) at ``index`` (N, C, R) along M -> (N, C, R)."""
    return x.gather(-1, index[..., None])[..., 0]


def _per_frame(x: Tensor, like: Tensor) -> Tensor:
    """A per-segment tensor (N, M) broadcast to the projection shape (N, C, R, M)."""
    return x[:, None, None, :].expand_as(like)


def masked_mean(x: Tensor, mask: Tensor, fill: float) -> tuple[Tensor, Tensor]:
    """Mean of ``x`` over its last axis where ``mask``, and whether any was valid (...,);
    ``fill`` where nothing is valid."""
    count = mask.sum(-1)
    total = torch.where(mask, x, torch.zeros_like(x)).sum(-1)
    has = count > 0
    mean = torch.where(has, total / count.clamp(min=1), torch.full_like(total, fill))
    return mean, has


def frame_accelerations(speed: Tensor, valid: Tensor, dt: Tensor) -> tuple[Tensor, Tensor]:
    """Longitudinal acceleration per step d = 1..T, ``(v_d - v_{d-1}) / dt``, (N, C, T), and its
    mask (both frames valid). ``speed``, ``valid`` (N, C, R); ``dt`` (N,) seconds."""
    acc = (speed[..., 1:] - speed[..., :-1]) / dt[:, None, None]
    ok = valid[..., 1:] & valid[..., :-1]
    return torch.where(ok, acc, torch.zeros_like(acc)), ok


def mean_acceleration(speed: Tensor, valid: Tensor, dt: Tensor) -> tuple[Tensor, Tensor]:
    """(i) Mean of :func:`frame_accelerations` over the valid steps, (N, C) m/s^2 (0 if none)."""
    acc, ok = frame_accelerations(speed, valid, dt)
    return masked_mean(acc, ok, 0.0)


def mean_abs_jerk(speed: Tensor, valid: Tensor, dt: Tensor) -> tuple[Tensor, Tensor]:
    """(ii) Mean of ``|a_d - a_{d-1}| / dt`` over d = 2..T where both accelerations are valid
    (three consecutive valid frames), (N, C) m/s^3; 0 where there is no such d."""
    acc, ok = frame_accelerations(speed, valid, dt)
    jerk = (acc[..., 1:] - acc[..., :-1]).abs() / dt[:, None, None]
    return masked_mean(jerk, ok[..., 1:] & ok[..., :-1], 0.0)


def horizon_min_ttc(ttc: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """(iii) Smallest TTC over the valid frames d = 0..T, (N, C) seconds (``inf`` if none)."""
    return torch.where(valid, ttc, torch.full_like(ttc, math.inf)).amin(-1), valid.any(-1)


def lane_centering_error(proj: MapProjection, valid: Tensor,
                         *, clip: float) -> tuple[Tensor, Tensor]:
    """(iv) Mean over the valid frames of the distance to the nearest valid centerline, each
    frame clipped to ``clip`` metres (a frame with no map at all counts ``clip``), (N, C)."""
    nearest = proj.distance.amin(-1).clamp(max=clip)  # (N, C, R); inf -> clip
    return masked_mean(nearest, valid, 0.0)


def lane_change_frame(proj: MapProjection, valid: Tensor, map_lane_id: Tensor, ends: LaneEnds,
                      *, offset: float) -> tuple[Tensor, Tensor]:
    """(v) First frame d in 1..T at which the agent has left its start lane, (N, C) int64.

    The start lane is the lane id of the segment nearest to the agent at d = 0 (the agent must
    be valid there and within ``offset`` of it). The offset from that lane at frame d is the
    distance to its nearest point over all segments with that lane id. The agent has left the
    lane at the first valid frame where that offset exceeds ``offset`` while the nearest point
    is not the lane's first or last point (beyond a lane's end the agent drove on, it did not
    change lanes). Value T + 1 where it never does; mask False where there is no start lane.
    """
    d0 = proj.distance[:, :, 0]  # (N, C, M)
    start_id = map_lane_id.gather(-1, d0.argmin(-1))  # (N, C)
    has_start = valid[..., 0] & (d0.amin(-1) <= offset) & (start_id >= 0)
    same = map_lane_id[:, None, None, :] == start_id[:, :, None, None]  # (N, C, 1, M)
    dist = torch.where(same, proj.distance, torch.full_like(proj.distance, math.inf))
    k = dist.argmin(-1)  # (N, C, R): nearest segment of the start lane
    arc = _gather_m(proj.arc_length, k)
    length = _gather_m(_per_frame(proj.length, dist), k)
    first = _gather_m(_per_frame(ends.is_first, dist), k)
    last = _gather_m(_per_frame(ends.is_last, dist), k)
    at_end = (first & (arc <= END_EPS)) | (last & (arc >= length - END_EPS))
    left = valid & (_gather_m(dist, k) > offset) & ~at_end & has_start[..., None]
    left[..., 0] = False
    T = valid.shape[-1] - 1
    frame = left.to(torch.uint8).argmax(-1)
    return torch.where(left.any(-1), frame, torch.full_like(frame, T + 1)), has_start


def inside_lane(proj: MapProjection, half_left: Tensor, half_right: Tensor) -> Tensor:
    """Per frame, whether the agent is inside some segment's lane area, (N, C, R) bool.

    Inside segment m: the distance to its centerline is at most the half width on the agent's
    side (left if ``lateral >= 0``), taken as the mean of the half widths (N, M, P) at the two
    end points of the nearest piece. Just beyond a segment's ends this is a half disc, so
    consecutive segments leave no gap at their joint.
    """
    k = proj.segment.clamp(min=0)  # (N, C, R, M)
    side = torch.where(proj.lateral >= 0, 0, 1)

    def at_piece(hw: Tensor) -> Tensor:  # (N, M, P) -> (N, C, R, M)
        piece = 0.5 * (hw[..., :-1] + hw[..., 1:])  # (N, M, P - 1)
        expanded = piece[:, None, None].expand(*k.shape, piece.shape[-1])
        return expanded.gather(-1, k[..., None])[..., 0]

    hw = torch.where(side == 0, at_piece(half_left), at_piece(half_right))
    return (proj.distance <= hw).any(-1)


def drivable_fraction(proj: MapProjection, valid: Tensor, half_left: Tensor,
                      half_right: Tensor) -> tuple[Tensor, Tensor]:
    """(vi) Share of the valid frames d = 0..T that are :func:`inside_lane`, (N, C) in [0, 1]
    (1 where the agent has no valid frame)."""
    inside = inside_lane(proj, half_left, half_right).to(proj.distance.dtype)
    return masked_mean(inside, valid, 1.0)


def direction_fraction(proj: MapProjection, valid: Tensor, yaw: Tensor, speed: Tensor,
                       *, moving_speed: float, tolerance: float) -> tuple[Tensor, Tensor]:
    """(vii) Share of the moving frames whose direction of travel is within ``tolerance`` rad of
    the nearest lane's direction, (N, C) in [0, 1] (1 where the agent never moves).

    Moving: valid, ``|speed| > moving_speed`` and some valid centerline exists. The direction of
    travel is ``yaw`` (``yaw + pi`` when the speed is negative); the lane direction is the
    heading of the nearest piece of the nearest centerline segment.
    """
    nearest = proj.distance.argmin(-1)  # (N, C, R)
    lane_heading = _gather_m(proj.heading, nearest)
    travel = torch.where(speed < 0, yaw + math.pi, yaw)
    aligned = wrap_angle(travel - lane_heading).abs() <= tolerance
    moving = valid & (speed.abs() > moving_speed) & torch.isfinite(proj.distance.amin(-1))
    return masked_mean(aligned.to(proj.distance.dtype), moving, 1.0)


def red_light_crossings(positions: Tensor, valid: Tensor, map_points: Tensor,
                        map_light: Tensor, ends: LaneEnds, half_left: Tensor,
                        half_right: Tensor) -> tuple[Tensor, Tensor]:
    """Steps d = 1..T in which the agent crosses a stop line while its light is red, (N, C, T).

    A lane's stop line goes through the end point of its last segment (:class:`LaneEnds`),
    perpendicular to the direction of that segment's final piece, from ``half_right`` to
    ``half_left`` (at that point) either side. The agent crosses it in step d when its
    longitudinal coordinate along that direction goes from < 0 at frame d - 1 to >= 0 at frame
    d and the straight path between the two positions meets the line within its extent. It
    counts when the segment's light is :attr:`LightState.RED` at frame d. Returns the flags and
    the step mask (both frames valid).
    """
    end = map_points[..., -1, :]  # (N, M, 2)
    direction = map_points[..., -1, :] - map_points[..., -2, :]
    heading = torch.atan2(direction[..., 1], direction[..., 0])  # (N, M)
    c, s = torch.cos(heading)[:, None, None], torch.sin(heading)[:, None, None]  # (N, 1, 1, M)
    rel = positions[..., None, :] - end[:, None, None]  # (N, C, R, M, 2)
    lon = rel[..., 0] * c + rel[..., 1] * s
    lat = rel[..., 1] * c - rel[..., 0] * s
    before, after = lon[:, :, :-1], lon[:, :, 1:]  # (N, C, T, M)
    crosses = (before < 0) & (after >= 0)
    frac = -before / torch.where(crosses, after - before, torch.ones_like(before))
    lat_cross = lat[:, :, :-1] + frac * (lat[:, :, 1:] - lat[:, :, :-1])
    hl, hr = half_left[..., -1][:, None, None], half_right[..., -1][:, None, None]  # (N, 1, 1, M)
    within = (lat_cross <= hl) & (lat_cross >= -hr)
    red = (map_light[..., 1:] == int(LightState.RED)).transpose(1, 2)[:, None]  # (N, 1, T, M)
    stop = ends.is_last[:, None, None]  # (N, 1, 1, M)
    step_ok = valid[..., 1:] & valid[..., :-1]  # (N, C, T)
    ran = (crosses & within & red & stop).any(-1) & step_ok
    return ran, step_ok


def light_compliance(ran_red: Tensor, step_ok: Tensor,
                     *, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """(viii) 1 minus the share of valid steps with a red-light crossing, (N, C) in [0, 1]
    (1 where the agent has no valid step), in float ``dtype``."""
    share, has = masked_mean(ran_red.to(dtype), step_ok, 0.0)
    return 1.0 - share, has
