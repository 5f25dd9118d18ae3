"""Pretraining losses (paper appendix "Losses", Eq. pretrain_loss and Eq. fse_loss).

Detection and vectorized-map losses follow VAD's DETR-style recipe: a one-to-one Hungarian
match per sample (cost = weighted focal class cost + weighted L1 regression cost), a sigmoid
focal loss over *all* queries (unmatched queries target all zeros) and an L1 loss on the matched
pairs; both are normalised by the number of matched targets in the batch (at least 1), as
mmdet's ``avg_factor = num_total_pos``.

Conventions of every loss here: it returns a dict of named terms. Sub-terms ``"<task>/<term>"``
are unweighted; the total ``"<task>"`` is their weighted sum with :class:`LossConfig`'s weights
(the outer lambdas of Eq. pretrain_loss are applied by :func:`pretrain_objective`). Keys that
are diagnostics (counts, matched errors) are detached and documented as such; a trainer sums
the totals only. Padding never enters a mean; with nothing valid a term is 0 with a grad path.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from maple.losses.config import DEFAULT_LOSS_CONFIG, LossConfig
from maple.losses.focal import masked_mean, sigmoid_focal_loss, softmax_focal_loss

_BIG_COST = 1e8  # stands in for non-finite costs so that the assignment stays feasible


# ------------------------------------------------------------------------------------------
# Hungarian matching


def _assign(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if cost.shape[0] == 0 or cost.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cost = np.nan_to_num(cost, nan=_BIG_COST, posinf=_BIG_COST, neginf=-_BIG_COST)
    rows, cols = linear_sum_assignment(cost)
    return rows.astype(np.int64), cols.astype(np.int64)


def hungarian_match(cost: Tensor) -> tuple[Tensor, Tensor]:
    """Minimum-cost one-to-one assignment of queries to targets.

    ``cost`` (Q, G), any float dtype and device (detached and solved on the CPU with
    ``scipy.optimize.linear_sum_assignment``; NaN / inf are replaced by a large finite cost).
    Returns ``(rows, cols)``, int64 (min(Q, G),) on ``cost``'s device, rows ascending: query
    ``rows[i]`` is matched to target ``cols[i]``.
    """
    if cost.dim() != 2:
        raise ValueError(f"cost must be (Q, G), got {tuple(cost.shape)}")
    rows, cols = _assign(cost.detach().to("cpu", torch.float64).numpy())
    return (torch.as_tensor(rows, device=cost.device), torch.as_tensor(cols, device=cost.device))


def batched_hungarian_match(
    cost: Tensor, targets_valid: Tensor,
) -> list[tuple[Tensor, Tensor]]:
    """:func:`hungarian_match` per sample of a padded batch.

    ``cost`` (B, Q, G); ``targets_valid`` either (B, G) bool (valid target columns) or (B,)
    int counts (the first ``n_b`` columns are valid). One device-to-host copy for the batch.
    Returns B pairs ``(rows, cols)`` with ``cols`` indexing the full G axis.
    """
    if cost.dim() != 3:
        raise ValueError(f"cost must be (B, Q, G), got {tuple(cost.shape)}")
    B, _, G = cost.shape
    if targets_valid.dtype == torch.bool:
        if tuple(targets_valid.shape) != (B, G):
            raise ValueError(f"targets_valid {tuple(targets_valid.shape)} is not (B, G)")
        col_mask = targets_valid.detach().cpu().numpy()
    else:
        counts = targets_valid.detach().cpu().long().numpy()
        col_mask = np.arange(G)[None, :] < counts[:, None]
    c = cost.detach().to("cpu", torch.float64).numpy()
    out = []
    for b in range(B):
        idx = np.nonzero(col_mask[b])[0]
        rows, cols = _assign(c[b][:, idx])
        out.append((torch.as_tensor(rows, device=cost.device),
                    torch.as_tensor(idx[cols].astype(np.int64), device=cost.device)))
    return out


def focal_class_cost(logits: Tensor, alpha: float, gamma: float) -> Tensor:
    """DETR-style focal matching cost per (query, class): pos - neg focal terms, (..., K).

    ``pos = -alpha (1 - p)^gamma log p``, ``neg = -(1 - alpha) p^gamma log(1 - p)``, p the
    sigmoid; gather the target class column to get a (Q, G) class cost.
    """
    p = torch.sigmoid(logits)
    pos = alpha * (1 - p).pow(gamma) * F.softplus(-logits)
    neg = (1 - alpha) * p.pow(gamma) * F.softplus(logits)
    return pos - neg


def _gather_matches(
    matches: list[tuple[Tensor, Tensor]], device: torch.device,
) -> tuple[Tensor, Tensor, Tensor]:
    """Flatten per-sample matches into (batch, query, target) index vectors."""
    bs = [torch.full_like(r, b) for b, (r, _) in enumerate(matches)]
    empty = torch.zeros(0, dtype=torch.long, device=device)
    if not bs:
        return empty, empty, empty
    return (torch.cat(bs).to(device), torch.cat([r for r, _ in matches]).to(device),
            torch.cat([c for _, c in matches]).to(device))


# ------------------------------------------------------------------------------------------
# 3D detection


def _pred_box_code(boxes: Tensor, box_scale: float) -> Tensor:
    """(..., 7) [x, y, cos, sin, length, width, speed] with x, y divided by ``box_scale``."""
    return torch.cat([boxes[..., :2] / box_scale, boxes[..., 2:]], dim=-1)


def _gt_box_code(gt_boxes: Tensor, box_scale: float) -> Tensor:
    """(..., 6) [x, y, yaw, length, width, speed] -> the 7-d code of :func:`_pred_box_code`."""
    yaw = gt_boxes[..., 2:3]
    return torch.cat([gt_boxes[..., :2] / box_scale, yaw.cos(), yaw.sin(), gt_boxes[..., 3:]],
                     dim=-1)


def detection_loss(
    logits: Tensor,
    boxes: Tensor,
    gt_boxes: Tensor,
    gt_types: Tensor,
    gt_mask: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
    box_scale: float = 32.0,
) -> dict[str, Tensor]:
    """Query-based 3D detection loss, L_det = L_cls + L_reg (VAD's recipe).

    Shapes: ``logits`` (B, Dq, K) per-class logits; ``boxes`` (B, Dq, 7) predicted
    ``[x, y, cos, sin, length, width, speed]``; ``gt_boxes`` (B, D, 6)
    ``[x, y, yaw, length, width, speed]``; ``gt_types`` (B, D) int64 in 0..K-1; ``gt_mask``
    (B, D) bool. Boxes are compared as the 7-d code with positions divided by ``box_scale``
    (metres -> ~unit range) and the gt yaw as (cos, sin).

    Matching per sample: cost = det_cls_weight * focal class cost + det_reg_weight * L1 box
    cost. Loss: sigmoid focal over all (query, class) elements (matched query: one-hot of its
    gt class; unmatched: zeros), summed and divided by n = max(#matches, 1); L1 over the 7
    box-code components of matched pairs, summed and divided by n.

    Returns ``"det/cls"``, ``"det/reg"`` (unweighted), ``"det"`` = det_cls_weight * cls +
    det_reg_weight * reg, and the diagnostic ``"det/matched"`` (number of matches, detached).
    """
    B, Q, K = logits.shape
    if boxes.shape != (B, Q, 7):
        raise ValueError(f"boxes must be (B, Dq, 7) = {(B, Q, 7)}, got {tuple(boxes.shape)}")
    D = gt_boxes.shape[1]
    gt_mask = gt_mask.to(torch.bool)
    pred = _pred_box_code(boxes, box_scale)  # (B, Q, 7)
    tgt = _gt_box_code(gt_boxes, box_scale)  # (B, D, 7)
    tgt = torch.where(gt_mask[..., None], tgt, torch.zeros_like(tgt))
    types = torch.where(gt_mask, gt_types, torch.zeros_like(gt_types)).long().clamp(0, K - 1)

    with torch.no_grad():
        cls_cost = focal_class_cost(logits.detach(), cfg.focal_alpha, cfg.focal_gamma)
        cls_cost = cls_cost.gather(-1, types[:, None, :].expand(B, Q, D))  # (B, Q, D)
        reg_cost = (pred.detach()[:, :, None, :] - tgt[:, None, :, :]).abs().sum(-1)
        cost = cfg.det_cls_weight * cls_cost + cfg.det_reg_weight * reg_cost
    b_idx, q_idx, g_idx = _gather_matches(batched_hungarian_match(cost, gt_mask), logits.device)
    n = b_idx.numel()

    target_cls = torch.zeros_like(logits)
    target_cls[b_idx, q_idx, types[b_idx, g_idx]] = 1.0
    denom = float(max(n, 1))
    cls = sigmoid_focal_loss(logits, target_cls, alpha=cfg.focal_alpha, gamma=cfg.focal_gamma,
                             reduction="sum") / denom
    reg = (pred[b_idx, q_idx] - tgt[b_idx, g_idx]).abs().sum() / denom + 0.0 * pred.sum()
    return {
        "det/cls": cls,
        "det/reg": reg,
        "det": cfg.det_cls_weight * cls + cfg.det_reg_weight * reg,
        "det/matched": torch.tensor(float(n), device=logits.device),
    }


# ------------------------------------------------------------------------------------------
# Vectorized map


def map_loss(
    logits: Tensor,
    points: Tensor,
    gt_points: Tensor,
    gt_mask: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
    point_scale: float = 32.0,
) -> dict[str, Tensor]:
    """Vectorized map loss (VAD's MapTR-style recipe), L_map = L_map-cls + L_map-reg.

    Shapes: ``logits`` (B, Mq) one class ("a lane element is present"); ``points``
    (B, Mq, P, 2) predicted polyline points; ``gt_points`` (B, M, P, 2), every one of the P
    points valid (resampled to a fixed count); ``gt_mask`` (B, M) bool. Points are divided by
    ``point_scale``.

    A polyline matches in either point order: the point cost of a (query, gt) pair is the
    smaller of the L1 distances (summed over the P x 2 coordinates) to the gt and to the gt
    reversed, and the regression uses that cheaper direction. Matching cost = map_cls_weight *
    focal class cost + map_reg_weight * point cost. Loss: sigmoid focal over all queries
    (matched: 1, else 0) and the summed L1 over matched pairs, each divided by
    max(#matches, 1).

    Returns ``"map/cls"``, ``"map/reg"`` (unweighted), ``"map"`` = map_cls_weight * cls +
    map_reg_weight * reg, diagnostics ``"map/matched"`` and ``"map/reversed"`` (number of
    matches that used the reversed order), detached.
    """
    B, Q = logits.shape
    if points.dim() != 4 or points.shape[:2] != (B, Q) or points.shape[-1] != 2:
        raise ValueError(f"points must be (B, Mq, P, 2), got {tuple(points.shape)}")
    P = points.shape[2]
    gt_mask = gt_mask.to(torch.bool)
    pred = points / point_scale  # (B, Q, P, 2)
    tgt = gt_points / point_scale  # (B, M, P, 2)
    tgt = torch.where(gt_mask[..., None, None], tgt, torch.zeros_like(tgt))
    tgt_rev = tgt.flip(-2)

    with torch.no_grad():
        pf = pred.detach().reshape(B, Q, 1, P * 2)
        fwd = (pf - tgt.reshape(B, 1, -1, P * 2)).abs().sum(-1)  # (B, Q, M)
        rev = (pf - tgt_rev.reshape(B, 1, -1, P * 2)).abs().sum(-1)
        use_rev = rev < fwd
        cls_cost = focal_class_cost(logits.detach(), cfg.focal_alpha, cfg.focal_gamma)
        cost = cfg.map_cls_weight * cls_cost[..., None] + cfg.map_reg_weight * torch.minimum(
            fwd, rev)
    b_idx, q_idx, g_idx = _gather_matches(batched_hungarian_match(cost, gt_mask), logits.device)
    n = b_idx.numel()

    target_cls = torch.zeros_like(logits)
    target_cls[b_idx, q_idx] = 1.0
    denom = float(max(n, 1))
    cls = sigmoid_focal_loss(logits, target_cls, alpha=cfg.focal_alpha, gamma=cfg.focal_gamma,
                             reduction="sum") / denom
    rev_m = use_rev[b_idx, q_idx, g_idx]  # (n,)
    tgt_m = torch.where(rev_m[:, None, None], tgt_rev[b_idx, g_idx], tgt[b_idx, g_idx])
    reg = (pred[b_idx, q_idx] - tgt_m).abs().sum() / denom + 0.0 * pred.sum()
    return {
        "map/cls": cls,
        "map/reg": reg,
        "map": cfg.map_cls_weight * cls + cfg.map_reg_weight * reg,
        "map/matched": torch.tensor(float(n), device=logits.device),
        "map/reversed": rev_m.sum().to(logits.dtype),
    }


# ------------------------------------------------------------------------------------------
# Traffic state, motion, future state


def traffic_state_loss(
    logits: Tensor, target: Tensor, cfg: LossConfig = DEFAULT_LOSS_CONFIG,
) -> dict[str, Tensor]:
    """Traffic-state (light / status) loss, L_tra = softmax focal (gamma = cfg.focal_gamma).

    ``logits`` (..., C), ``target`` (...) int64 with -100 ignored; mean over valid elements.
    Returns ``"tra"`` and the diagnostic ``"tra/count"`` (valid elements, detached).
    """
    tra = softmax_focal_loss(logits, target, gamma=cfg.focal_gamma, ignore_index=-100)
    return {"tra": tra, "tra/count": (target != -100).sum().to(logits.dtype)}


def motion_loss(
    traj: Tensor,
    mode_logits: Tensor,
    gt: Tensor,
    gt_valid: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
) -> dict[str, Tensor]:
    """Multi-modal motion loss, winner-take-all: L_mot = L_mcls + L_mreg.

    Shapes: ``traj`` (..., N, K, W, 2) K predicted modes of W waypoints; ``mode_logits``
    (..., N, K); ``gt`` (..., N, W, 2); ``gt_valid`` (..., N, W) bool. Leading axes ``...``
    (e.g. rollout frames) are kept: every term is reduced over N (and W) separately for each
    leading index, so the terms have shape (...) (scalars without leading axes).

    The best mode of a row is the one of least masked ADE (mean L2 over its valid
    waypoints; ties to the first). ``"mot/cls"``: softmax focal (gamma = cfg.focal_gamma) of
    the mode logits toward the best mode, mean over rows. ``"mot/reg"``: L1 (summed over x, y)
    of the best mode's waypoints, mean over valid waypoints. Rows with no valid waypoint are
    ignored. ``"mot"`` = mot_cls_weight * cls + mot_reg_weight * reg. Diagnostics (detached):
    ``"mot/min_ade"`` (mean best-mode ADE over valid rows), ``"mot/count"`` (valid rows).
    """
    *lead, N, K, W, _ = traj.shape
    lead = tuple(lead)
    if (mode_logits.shape != (*lead, N, K) or gt.shape != (*lead, N, W, 2)
            or gt_valid.shape != (*lead, N, W)):
        raise ValueError("motion_loss shapes: traj (..., N, K, W, 2), mode_logits (..., N, K), "
                         f"gt (..., N, W, 2), gt_valid (..., N, W); got {tuple(traj.shape)}, "
                         f"{tuple(mode_logits.shape)}, {tuple(gt.shape)}, "
                         f"{tuple(gt_valid.shape)}")
    valid = gt_valid.to(torch.bool)
    row_ok = valid.any(-1)  # (..., N)
    gt = torch.where(valid[..., None], gt, torch.zeros_like(gt))
    with torch.no_grad():
        dist = (traj.detach() - gt[..., None, :, :]).norm(dim=-1)  # (..., N, K, W)
        ade = (dist * valid[..., None, :]).sum(-1) / valid.sum(-1, keepdim=True).clamp(min=1)
        best = ade.argmin(-1)  # (..., N)
    target = torch.where(row_ok, best, torch.full_like(best, -100))
    rows = row_ok.sum(-1).clamp(min=1).to(traj.dtype)
    cls = softmax_focal_loss(mode_logits, target, gamma=cfg.focal_gamma,
                             reduction="none").sum(-1) / rows
    best_traj = traj.gather(-3, best[..., None, None, None].expand(*best.shape, 1, W, 2))
    l1 = (best_traj[..., 0, :, :] - gt).abs().sum(-1)  # (..., N, W)
    reg = (torch.where(valid, l1, torch.zeros_like(l1)).sum((-1, -2))
           / valid.sum((-1, -2)).clamp(min=1).to(traj.dtype))
    best_ade = ade.gather(-1, best[..., None])[..., 0]
    min_ade = torch.where(row_ok, best_ade, torch.zeros_like(best_ade)).sum(-1) / rows
    return {
        "mot/cls": cls,
        "mot/reg": reg,
        "mot": cfg.mot_cls_weight * cls + cfg.mot_reg_weight * reg,
        "mot/min_ade": min_ade.detach(),
        "mot/count": row_ok.sum(-1).to(traj.dtype),
    }


def state_loss(
    dyn_pred: Tensor,
    dyn_gt: Tensor,
    ms_logits: Tensor,
    ms_gt: Tensor,
    ts_logits: Tensor,
    ts_gt: Tensor,
    valid: Tensor,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
) -> dict[str, Tensor]:
    """Future state prediction loss, Eq. fse_loss.

    Shapes (any leading axes ``...``, e.g. (B, A, T)): ``dyn_pred``, ``dyn_gt`` (..., 6) DYN
    ``[x, y, cos, sin, speed, accel]``; ``ms_logits`` (..., M + 1) map segment (M segments
    plus "none"); ``ms_gt`` (...) int64; ``ts_logits`` (..., C_ts); ``ts_gt`` (...) int64;
    ``valid`` (...) bool. Targets -100 are ignored as well.

    ``"state/dyn"``: L1 norm of the DYN error (sum over the 6 components), mean over valid
    states; ``"state/ms"``, ``"state/ts"``: cross-entropy, mean over valid, non-ignored states.
    ``"state"`` = lambda_dyn * dyn + lambda_ms * ms + lambda_ts * ts.
    """
    valid = valid.to(torch.bool)
    dyn_gt = torch.where(valid[..., None], dyn_gt, dyn_pred.detach())
    dyn = masked_mean((dyn_pred - dyn_gt).abs().sum(-1), valid)
    ms = softmax_focal_loss(ms_logits, ms_gt, mask=valid, gamma=0.0)
    ts = softmax_focal_loss(ts_logits, ts_gt, mask=valid, gamma=0.0)
    return {
        "state/dyn": dyn,
        "state/ms": ms,
        "state/ts": ts,
        "state": cfg.lambda_dyn * dyn + cfg.lambda_ms * ms + cfg.lambda_ts * ts,
    }


PRETRAIN_TASKS = ("det", "tra", "mot", "state", "map")
"""Total keys combined by :func:`pretrain_objective`, in the order of Eq. pretrain_loss."""


def pretrain_objective(
    terms: Mapping[str, Tensor], cfg: LossConfig = DEFAULT_LOSS_CONFIG,
) -> Tensor:
    """Eq. pretrain_loss: sum of lambda_k * terms[k] over the task totals present in ``terms``.

    ``terms`` merges the dicts of the task losses (keys of :data:`PRETRAIN_TASKS`; sub-terms
    and diagnostics are ignored). Raises ``KeyError`` if none of the task totals is present.
    """
    weights = {"det": cfg.lambda_det, "tra": cfg.lambda_tra, "mot": cfg.lambda_mot,
               "state": cfg.lambda_state, "map": cfg.lambda_map}
    present = [k for k in PRETRAIN_TASKS if k in terms]
    if not present:
        raise KeyError(f"pretrain_objective needs at least one of {PRETRAIN_TASKS}")
    total = weights[present[0]] * terms[present[0]]
    for k in present[1:]:
        total = total + weights[k] * terms[k]
    return total
