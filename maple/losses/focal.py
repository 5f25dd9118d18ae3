"""Focal losses (sigmoid multi-label and softmax multi-class) and a safe masked mean.

Every reduction counts valid elements only; with no valid element a ``"mean"`` is 0 and still
has a gradient path to the logits (the gradient is then zero), never NaN.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

Reduction = Literal["mean", "sum", "none"]


def masked_mean(x: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean of ``x`` over ``mask`` (broadcast to ``x``); 0 with a grad path when none is valid.

    Masked-out entries are replaced (``torch.where``), so NaN or inf there never leaks in.
    """
    if mask is None:
        return x.mean() if x.numel() > 0 else x.sum()
    m = torch.broadcast_to(mask.to(torch.bool), x.shape)
    total = torch.where(m, x, torch.zeros_like(x)).sum()
    return total / m.sum().clamp(min=1).to(x.dtype)


def _reduce(loss: Tensor, mask: Tensor, reduction: Reduction) -> Tensor:
    loss = torch.where(mask, loss, torch.zeros_like(loss))
    if reduction == "none":
        return loss
    if reduction == "sum":
        return loss.sum()
    if reduction == "mean":
        return loss.sum() / mask.sum().clamp(min=1).to(loss.dtype)
    raise ValueError(f"unknown reduction {reduction!r}")


def sigmoid_focal_loss(
    logits: Tensor,
    targets: Tensor,
    mask: Tensor | None = None,
    alpha: float | None = 0.25,
    gamma: float = 2.0,
    reduction: Reduction = "mean",
) -> Tensor:
    """Binary focal loss per element (multi-label), Lin et al. 2017.

    ``logits`` (...), ``targets`` (...) in [0, 1] (one-hot or multi-hot), ``mask`` broadcastable
    to ``logits`` (True: counted). Per element, with p = sigmoid(logit) and t the target::

        p_t = p t + (1 - p)(1 - t),  alpha_t = alpha t + (1 - alpha)(1 - t)
        loss = -alpha_t (1 - p_t)^gamma log(p_t)      (BCE-with-logits for the log term)

    ``alpha=None`` drops alpha_t. Reduction over valid elements: ``"mean"`` (default), ``"sum"``
    or ``"none"`` (masked elements 0).
    """
    targets = targets.to(logits.dtype)
    m = _full_mask(mask, logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p = torch.sigmoid(logits)
    p_t = p * targets + (1 - p) * (1 - targets)
    loss = ce * (1 - p_t).clamp(min=0).pow(gamma)
    if alpha is not None:
        loss = loss * (alpha * targets + (1 - alpha) * (1 - targets))
    return _reduce(loss, m, reduction)


def softmax_focal_loss(
    logits: Tensor,
    target: Tensor,
    mask: Tensor | None = None,
    alpha: float | None = None,
    gamma: float = 2.0,
    ignore_index: int = -100,
    reduction: Reduction = "mean",
) -> Tensor:
    """Multi-class focal loss over the last axis: ``-alpha (1 - p_y)^gamma log p_y``.

    ``logits`` (..., C), ``target`` (...) int64 in 0..C-1 or ``ignore_index``; ``mask`` (...)
    optional extra validity. ``gamma=0`` and ``alpha=None`` give cross-entropy. ``alpha`` is a
    plain scalar factor here (the binary alpha balance has no softmax analogue); default None.
    Reduction over valid elements (target != ignore_index and mask): ``"mean"``, ``"sum"``,
    ``"none"`` (shape (...), invalid elements 0).
    """
    if logits.shape[:-1] != target.shape:
        raise ValueError(f"logits {tuple(logits.shape)} do not match target {tuple(target.shape)}")
    valid = target != ignore_index
    if mask is not None:
        valid = valid & torch.broadcast_to(mask.to(torch.bool), valid.shape)
    safe = torch.where(valid, target, torch.zeros_like(target)).long()
    logp = F.log_softmax(logits, dim=-1).gather(-1, safe[..., None])[..., 0]  # (...)
    loss = -logp
    if gamma != 0:
        loss = loss * (1 - logp.exp()).clamp(min=0).pow(gamma)
    if alpha is not None:
        loss = loss * alpha
    return _reduce(loss, valid, reduction)


def _full_mask(mask: Tensor | None, like: Tensor) -> Tensor:
    if mask is None:
        return torch.ones_like(like, dtype=torch.bool)
    return torch.broadcast_to(mask.to(device=like.device, dtype=torch.bool), like.shape)
