"""Time to collision (TTC) of oriented boxes under constant-velocity projection.

nuPlan's definition (DESIGN.md, Losses and rewards): every box keeps its heading and moves with
constant speed along it; the boxes are projected at times ``0, dt, 2 dt, ..., horizon`` (31 steps
for the defaults 0.1 s and 3 s) and the TTC of a pair is the first projected time at which they
overlap (positive-area intersection, the convention of :mod:`maple.geometry.boxes`). The TTC is
0 for boxes overlapping now and ``inf`` where they do not overlap at any projected step.

Under this motion model the centre offset of a pair is linear in time, so on each separating
axis the overlap condition ``|p0 + t pv| < radius`` holds on one open interval of t. The default
``method="intervals"`` intersects the four intervals in closed form and picks the first time step
inside, costing O(N^2) instead of O(K N^2); ``method="steps"`` evaluates every step (the literal
definition, :func:`projected_overlap`). Both agree except for pairs within rounding of touching
at a step.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from maple.geometry._common import as_float, default_tol
from maple.geometry.boxes import pair_mask, sat_terms

HORIZON = 3.0  # seconds
DT = 0.1  # seconds between projected steps
TTC_INFRACTION = 0.95  # seconds: nuPlan's threshold for a TTC infraction


def num_steps(horizon: float, dt: float) -> int:
    """Number of projected steps ``0, dt, ..., horizon`` (31 for 3 s at 0.1 s)."""
    return int(math.floor(horizon / dt + 1e-9)) + 1


def _axis_motion(
    center_a: Tensor, yaw_a: Tensor, speed_a: Tensor, length_a: Tensor, width_a: Tensor,
    center_b: Tensor, yaw_b: Tensor, speed_b: Tensor, length_b: Tensor, width_b: Tensor,
    tol: float | None,
) -> list[tuple[Tensor, Tensor, Tensor]]:
    """Per separating axis: centre offset ``p0``, its rate ``pv`` and the radius minus tol."""
    sat = sat_terms(yaw_a, length_a, width_a, yaw_b, length_b, width_b)
    d = center_b - center_a
    dvx = speed_b * sat.cb - speed_a * sat.ca
    dvy = speed_b * sat.sb - speed_a * sat.sa
    tol = default_tol(tol, d.dtype)
    return [(p0, pv, r - tol) for p0, pv, r in zip(
        sat.project(d[..., 0], d[..., 1]), sat.project(dvx, dvy), sat.radius, strict=True)]


def boxes_ttc(
    center_a: Tensor, yaw_a: Tensor, speed_a: Tensor, length_a: Tensor, width_a: Tensor,
    center_b: Tensor, yaw_b: Tensor, speed_b: Tensor, length_b: Tensor, width_b: Tensor,
    *, horizon: float = HORIZON, dt: float | None = DT, tol: float | None = None,
) -> Tensor:
    """TTC (seconds) between boxes a and b, broadcasting, shape (...); ``inf`` for never.

    ``center`` (..., 2); ``yaw``, ``speed`` (signed, m/s along the heading), ``length``,
    ``width`` (...). ``dt=None`` gives the continuous first-overlap time in [0, horizon] instead
    of the first projected step (differentiable where finite).
    """
    (center_a, yaw_a, speed_a, length_a, width_a,
     center_b, yaw_b, speed_b, length_b, width_b) = as_float(
        center_a, yaw_a, speed_a, length_a, width_a,
        center_b, yaw_b, speed_b, length_b, width_b)
    return _first_overlap(_axis_motion(center_a, yaw_a, speed_a, length_a, width_a,
                                       center_b, yaw_b, speed_b, length_b, width_b, tol),
                          horizon, dt)


def _first_overlap(axes: list[tuple[Tensor, Tensor, Tensor]], horizon: float,
                   dt: float | None) -> Tensor:
    """The TTC of pairs from their per-axis ``(p0, pv, radius - tol)`` (:func:`boxes_ttc`)."""
    lo = hi = None  # the pair overlaps exactly for t in (lo, hi)
    for p0, pv, r in axes:
        # |p0 + t pv| < r on the open interval centred at -p0 / pv of half-width r / |pv|
        # (empty when r <= 0); a pair at rest on this axis overlaps always or never.
        moving = pv != 0
        inv = 1.0 / torch.where(moving, pv, torch.ones_like(pv))
        mid, half = -p0 * inv, r * inv.abs()
        inside = p0.abs() < r
        lo_k = torch.where(moving, mid - half, torch.where(inside, -math.inf, math.inf))
        hi_k = torch.where(moving, mid + half, torch.where(inside, math.inf, -math.inf))
        lo = lo_k if lo is None else torch.maximum(lo, lo_k)
        hi = hi_k if hi is None else torch.minimum(hi, hi_k)
    never = torch.full_like(lo, math.inf)
    if dt is None:
        start = lo.clamp(min=0.0)
        return torch.where((start < hi) & (start <= horizon), start, never)
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    k_max = num_steps(horizon, dt) - 1
    lo_c = lo.detach().clamp(min=-1.0, max=(k_max + 2) * dt)
    k = (torch.floor(lo_c / dt) + 1).clamp(min=0.0)
    # Make k the smallest step with k * dt > lo in floating point, as `steps` would see it.
    k = torch.where(k * dt <= lo, k + 1, k)
    k = torch.where((k > 0) & ((k - 1) * dt > lo), k - 1, k)
    t = k * dt
    return torch.where((k <= k_max) & (t < hi), t, never)


def pairwise_overlap_and_ttc(
    center: Tensor, yaw: Tensor, speed: Tensor, length: Tensor, width: Tensor,
    valid: Tensor | None = None, *, horizon: float = HORIZON, dt: float | None = DT,
    tol: float | None = None,
) -> tuple[Tensor, Tensor]:
    """:func:`~maple.geometry.boxes.pairwise_overlap` and :func:`time_to_collision` of the
    same N boxes in one pass (their separating-axis terms computed once): bool (..., N, N)
    and seconds (..., N, N), the very values of the two calls. Arguments as in
    :func:`time_to_collision`."""
    center, yaw, speed, length, width = as_float(center, yaw, speed, length, width)
    yaw, speed, length, width, _ = torch.broadcast_tensors(yaw, speed, length, width,
                                                           center[..., 0])
    i, j = (..., slice(None), None), (..., None, slice(None))
    sat = sat_terms(yaw[i], length[i], width[i], yaw[j], length[j], width[j])
    d = center[..., None, :, :] - center[..., :, None, :]  # b - a
    p0 = sat.project(d[..., 0], d[..., 1])
    gap = p0[0].abs() - sat.radius[0]  # boxes_overlap's separation
    for p, r in zip(p0[1:], sat.radius[1:], strict=True):
        gap = torch.maximum(gap, p.abs() - r)
    mask = pair_mask(valid, gap)
    overlap = (gap < -default_tol(tol, gap.dtype)) & mask
    dvx = speed[j] * sat.cb - speed[i] * sat.ca
    dvy = speed[j] * sat.sb - speed[i] * sat.sa
    t_ = default_tol(tol, d.dtype)
    axes = [(a, v, r - t_) for a, v, r in zip(p0, sat.project(dvx, dvy), sat.radius,
                                               strict=True)]
    ttc = _first_overlap(axes, horizon, dt)
    return overlap, torch.where(mask, ttc, torch.full_like(ttc, math.inf))


def projected_overlap(
    center: Tensor, yaw: Tensor, speed: Tensor, length: Tensor, width: Tensor,
    valid: Tensor | None = None, *, times: Tensor, tol: float | None = None,
) -> Tensor:
    """Pairwise overlap of N boxes projected to each of K times: bool (..., K, N, N).

    ``center`` (..., N, 2); ``yaw``, ``speed``, ``length``, ``width``, ``valid`` (..., N);
    ``times`` (K,) seconds. Diagonal and pairs with an invalid box are False. Memory grows as
    K N^2; :func:`time_to_collision` does not need it.
    """
    center, yaw, speed, length, width, times = as_float(center, yaw, speed, length, width, times)
    yaw, speed, length, width, _ = torch.broadcast_tensors(yaw, speed, length, width,
                                                           center[..., 0])
    i, j = (..., slice(None), None), (..., None, slice(None))
    t = times.reshape(-1, 1, 1)  # (K, 1, 1)
    overlap = None
    for p0, pv, r in _axis_motion(
            center[..., :, None, :], yaw[i], speed[i], length[i], width[i],
            center[..., None, :, :], yaw[j], speed[j], length[j], width[j], tol):  # (..., N, N)
        on_axis = (p0[..., None, :, :] + t * pv[..., None, :, :]).abs() < r[..., None, :, :]
        overlap = on_axis if overlap is None else overlap & on_axis  # (..., K, N, N)
    mask = pair_mask(None if valid is None else torch.as_tensor(valid)[..., None, :], overlap)
    return overlap & mask


def time_to_collision(
    center: Tensor, yaw: Tensor, speed: Tensor, length: Tensor, width: Tensor,
    valid: Tensor | None = None, *, horizon: float = HORIZON, dt: float | None = DT,
    tol: float | None = None, method: Literal["intervals", "steps"] = "intervals",
) -> Tensor:
    """Pairwise TTC (seconds) of N boxes, (..., N, N), symmetric; ``inf`` where they never overlap
    within ``horizon``, on the diagonal and for pairs with an invalid box; 0 if overlapping now.

    ``center`` (..., N, 2); ``yaw`` (...,N) radians; ``speed`` (..., N) m/s along the heading
    (signed); ``length``, ``width`` (..., N) metres (broadcasting, e.g. scalars); ``valid``
    (..., N) bool. ``dt=None`` (intervals only): continuous first-overlap time. See the module
    docstring for the definition and the two methods.
    """
    center, yaw, speed, length, width = as_float(center, yaw, speed, length, width)
    yaw, speed, length, width, _ = torch.broadcast_tensors(yaw, speed, length, width,
                                                           center[..., 0])
    if method == "steps":
        if dt is None:
            raise ValueError("method='steps' needs a time step dt")
        times = torch.arange(num_steps(horizon, dt), dtype=center.dtype, device=center.device)
        times = times * dt
        hit = projected_overlap(center, yaw, speed, length, width, valid, times=times, tol=tol)
        first = hit.to(torch.uint8).argmax(-3)  # first True along K (0 where none)
        ttc = torch.where(hit.any(-3), times[first], torch.full_like(times[first], math.inf))
        return ttc
    if method != "intervals":
        raise ValueError(f"unknown TTC method {method!r} (expected 'intervals' or 'steps')")
    i, j = (..., slice(None), None), (..., None, slice(None))
    ttc = boxes_ttc(
        center[..., :, None, :], yaw[i], speed[i], length[i], width[i],
        center[..., None, :, :], yaw[j], speed[j], length[j], width[j],
        horizon=horizon, dt=dt, tol=tol)
    return torch.where(pair_mask(valid, ttc), ttc, torch.full_like(ttc, math.inf))


def min_ttc(
    center: Tensor, yaw: Tensor, speed: Tensor, length: Tensor, width: Tensor,
    valid: Tensor | None = None, *, horizon: float = HORIZON, dt: float | None = DT,
    tol: float | None = None,
) -> Tensor:
    """Each agent's smallest TTC over all other agents, (..., N); ``inf`` where none collides.

    Same arguments as :func:`time_to_collision`; for the partner take
    ``time_to_collision(...).argmin(-1)``.
    """
    ttc = time_to_collision(center, yaw, speed, length, width, valid,
                            horizon=horizon, dt=dt, tol=tol)
    if ttc.shape[-1] == 0:
        return ttc.sum(-1)
    return ttc.amin(-1)
