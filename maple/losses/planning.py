"""Planning loss of the action planners (paper appendix, Eq. plan_loss) and its terms.

L_plan = lambda_vae KL(q || p) + lambda_mse L_mse + lambda_col L_col + lambda_bd L_bd, with
ORION's weights and VAD's constraint forms (collision hinge on the nearest agent per waypoint,
boundary term 1 - d near a road boundary). Trajectories are waypoint positions (N, W, 2) in
one shared frame (the ego frame at t in :mod:`maple.data.samples`); flatten any leading axes
(scenes, agents, rollout steps) into N.
"""

from __future__ import annotations

import torch
from torch import Tensor

from maple.geometry import project_to_polyline
from maple.losses.config import DEFAULT_LOSS_CONFIG, LossConfig
from maple.losses.focal import masked_mean

_MIN_STEP = 1e-3  # metres: a waypoint step shorter than this carries the previous heading


def gaussian_kl(mu_q: Tensor, logsig_q: Tensor, mu_p: Tensor, logsig_p: Tensor) -> Tensor:
    """KL(q || p) of diagonal Gaussians, summed over the last (latent) axis: (..., Z) -> (...).

    ``logsig`` is the log of the standard deviation. Per dimension::

        log(sig_p / sig_q) + (sig_q^2 + (mu_q - mu_p)^2) / (2 sig_p^2) - 1/2
    """
    var_ratio = torch.exp(2.0 * (logsig_q - logsig_p))
    mean_term = (mu_q - mu_p).pow(2) * torch.exp(-2.0 * logsig_p)
    return (logsig_p - logsig_q + 0.5 * (var_ratio + mean_term) - 0.5).sum(-1)


def motion_heading(traj: Tensor, start: Tensor | None = None) -> Tensor:
    """Heading (rad) of each waypoint from the direction of motion: (N, W, 2) -> (N, W).

    Waypoint w uses the step ``traj[w] - traj[w - 1]``; for w = 0 the step from ``start``
    (N, 2) when given, else the step to waypoint 1. Steps shorter than 1 mm carry the heading of
    the last longer step before them (or, before any, of the first one after); a trajectory that
    never moves gets heading 0 (+x). Detached: a constant frame for the loss terms below.
    """
    traj = traj.detach()
    N, W, _ = traj.shape
    if start is not None:
        prev = torch.cat([start.detach()[:, None, :].to(traj.dtype), traj[:, :-1]], dim=1)
        step = traj - prev
    elif W >= 2:
        step = torch.cat([traj[:, 1:2] - traj[:, :1], traj[:, 1:] - traj[:, :-1]], dim=1)
    else:
        step = torch.zeros_like(traj)
    moving = step.norm(dim=-1) > _MIN_STEP  # (N, W)
    raw = torch.atan2(step[..., 1], step[..., 0])
    ar = torch.arange(W, device=traj.device).expand(N, W)
    last = torch.where(moving, ar, torch.full_like(ar, -1)).cummax(dim=1).values
    first = moving.to(torch.int64).argmax(dim=1, keepdim=True).expand(N, W)
    idx = torch.where(last >= 0, last, first)
    heading = raw.gather(1, idx)
    return torch.where(moving.any(1, keepdim=True), heading, torch.zeros_like(heading))


def collision_hinge(
    traj: Tensor,
    others: Tensor,
    others_valid: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
    yaw: Tensor | None = None,
    start: Tensor | None = None,
    traj_valid: Tensor | None = None,
) -> Tensor:
    """VAD-style agent-collision constraint, per row: (N,).

    Shapes: ``traj`` (N, W, 2) planned waypoints; ``others`` (N, O, W, 2) positions of the
    other agents at the same waypoint times; ``others_valid`` (N, O, W) bool; ``yaw`` (N, W)
    the planned heading per waypoint (default :func:`motion_heading` of ``traj`` and ``start``
    (N, 2)); ``traj_valid`` (N, W) the waypoints counted (default all).

    At waypoint w, each valid other agent's offset is rotated into the planned agent's heading
    frame, giving longitudinal ``dx`` and lateral ``dy``. An agent offends when
    ``|dy| < col_lat_thresh`` (1.5 m) and ``|dx| < col_lon_thresh`` (3.0 m); the waypoint pays
    the hinge of its nearest offending agent (least ``|dx|``)::

        c_w = max_o [ offends_o,w * (col_lon_thresh - |dx_o,w|) ]    (0 with no offender)

    The row value is the mean of c_w over its counted waypoints (0 if none). Gradients flow to
    ``traj`` (and ``others``) through the offsets; the heading frame is a constant.
    """
    N, W, _ = traj.shape
    if others.shape[0] != N or others.shape[2:] != (W, 2):
        raise ValueError(f"others must be (N, O, W, 2) with N={N}, W={W}, got "
                         f"{tuple(others.shape)}")
    heading = motion_heading(traj, start) if yaw is None else yaw.detach().to(traj.dtype)
    c, s = heading.cos()[:, None], heading.sin()[:, None]  # (N, 1, W)
    valid = others_valid.to(torch.bool)
    rel = others - traj[:, None]  # (N, O, W, 2)
    rel = torch.where(valid[..., None], rel, torch.full_like(rel, 1e3))
    dx = (c * rel[..., 0] + s * rel[..., 1]).abs()
    dy = (-s * rel[..., 0] + c * rel[..., 1]).abs()
    offends = valid & (dy < cfg.col_lat_thresh) & (dx < cfg.col_lon_thresh)
    hinge = torch.where(offends, cfg.col_lon_thresh - dx, torch.zeros_like(dx))  # (N, O, W)
    per_wp = hinge.amax(dim=1) if others.shape[1] > 0 else traj.sum(-1) * 0.0  # (N, W)
    return _row_mean(per_wp, traj_valid)


def boundary_loss(
    traj: Tensor,
    boundaries: Tensor,
    boundary_mask: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
    traj_valid: Tensor | None = None,
    boundary_points_valid: Tensor | None = None,
) -> Tensor:
    """VAD-style road-boundary constraint, per row: (N,).

    Shapes: ``traj`` (N, W, 2); ``boundaries`` (N, E, P, 2) boundary polylines;
    ``boundary_mask`` (N, E) bool; ``boundary_points_valid`` (N, E, P) optional point padding;
    ``traj_valid`` (N, W) the waypoints counted (default all).

    d_w is the distance of waypoint w to the nearest valid boundary polyline
    (:func:`maple.geometry.project_to_polyline`); it pays ``max(0, bd_dist_thresh - d_w)``
    (1 - d within 1 m, 0 beyond). The row value is the mean over its counted waypoints.
    """
    N, W, _ = traj.shape
    E = boundaries.shape[1]
    if E == 0:
        return _row_mean(traj.sum(-1) * 0.0, traj_valid)
    pv = None if boundary_points_valid is None else boundary_points_valid[:, None]
    proj = project_to_polyline(traj[:, :, None, :], boundaries[:, None], pv)  # (N, W, E)
    far = torch.full_like(proj.distance, cfg.bd_dist_thresh + 1.0)
    ok = boundary_mask.to(torch.bool)[:, None, :] & torch.isfinite(proj.distance)
    d = torch.where(ok, proj.distance, far).amin(dim=-1)  # (N, W)
    per_wp = (cfg.bd_dist_thresh - d).clamp(min=0.0)
    return _row_mean(per_wp, traj_valid)


def _row_mean(per_wp: Tensor, valid: Tensor | None) -> Tensor:
    """Mean over the waypoint axis of (N, W) under ``valid`` (N, W); 0 for empty rows."""
    if valid is None:
        valid = torch.ones_like(per_wp, dtype=torch.bool)
    valid = valid.to(torch.bool)
    total = torch.where(valid, per_wp, torch.zeros_like(per_wp)).sum(-1)
    return total / valid.sum(-1).clamp(min=1).to(per_wp.dtype)


def planning_loss(
    pred: Tensor,
    gt: Tensor,
    gt_valid: Tensor,
    mu_q: Tensor | None,
    logsig_q: Tensor | None,
    mu_p: Tensor | None,
    logsig_p: Tensor | None,
    row_mask: Tensor,
    others: Tensor | None = None,
    others_valid: Tensor | None = None,
    boundaries: Tensor | None = None,
    boundary_mask: Tensor | None = None,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
    start: Tensor | None = None,
) -> dict[str, Tensor]:
    """Planning loss, Eq. plan_loss, averaged over valid rows.

    Shapes: ``pred``, ``gt`` (N, W, 2) waypoints; ``gt_valid`` (N, W) bool; ``mu_q``,
    ``logsig_q`` (N, Z) posterior of the planner latent, ``mu_p``, ``logsig_p`` (N, Z) prior
    (all four None: no VAE term); ``row_mask`` (N,) bool (planned agents that exist); ``others``
    (N, O, W, 2) and ``others_valid`` (N, O, W) for the collision term; ``boundaries``
    (N, E, P, 2) and ``boundary_mask`` (N, E) for the boundary term; ``start`` (N, 2) the
    agents' current positions (heading of the first waypoint, see :func:`collision_hinge`).

    Terms (unweighted), each a mean over rows with ``row_mask``:
    ``"plan/kl"`` :func:`gaussian_kl`; ``"plan/mse"`` per row the mean over its valid gt
    waypoints of ``||pred - gt||^2`` (cfg.plan_reg = "mse", the paper's L_mse) or of the L1 norm
    ("l1", ORION), rows without a valid gt waypoint left out; ``"plan/col"``
    :func:`collision_hinge` and ``"plan/bd"`` :func:`boundary_loss` over all predicted
    waypoints (0 when their inputs are None). ``"plan"`` = lambda_vae kl + lambda_mse mse +
    lambda_col col + lambda_bd bd. With no valid row every term is 0 with a grad path.
    """
    N, W, _ = pred.shape
    if gt.shape != pred.shape or gt_valid.shape != (N, W) or row_mask.shape != (N,):
        raise ValueError(f"planning_loss shapes: pred/gt (N, W, 2), gt_valid (N, W), row_mask "
                         f"(N,); got {tuple(pred.shape)}, {tuple(gt.shape)}, "
                         f"{tuple(gt_valid.shape)}, {tuple(row_mask.shape)}")
    rows = row_mask.to(torch.bool)
    wp = gt_valid.to(torch.bool) & rows[:, None]
    zero = pred.sum() * 0.0

    if mu_q is None:
        kl = zero
    else:
        kl = masked_mean(gaussian_kl(mu_q, logsig_q, mu_p, logsig_p), rows)

    gt = torch.where(wp[..., None], gt, pred.detach())
    err = pred - gt
    per_wp = err.pow(2).sum(-1) if cfg.plan_reg == "mse" else err.abs().sum(-1)
    mse = masked_mean(_row_mean(per_wp, wp), wp.any(-1))

    if others is None:
        col = zero
    else:
        if others_valid is None:
            raise ValueError("others_valid is needed with others")
        col = masked_mean(collision_hinge(pred, others, others_valid, cfg, start=start), rows)
    if boundaries is None:
        bd = zero
    else:
        if boundary_mask is None:
            boundary_mask = torch.ones(boundaries.shape[:2], dtype=torch.bool,
                                       device=boundaries.device)
        bd = masked_mean(boundary_loss(pred, boundaries, boundary_mask, cfg), rows)
    total = cfg.lambda_vae * kl + cfg.lambda_mse * mse + cfg.lambda_col * col + cfg.lambda_bd * bd
    return {"plan/kl": kl, "plan/mse": mse, "plan/col": col, "plan/bd": bd, "plan": total}
