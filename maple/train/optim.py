"""AdamW with decoupled weight decay on weight matrices only, the learning-rate schedule
(linear warm-up, then cosine annealing) and gradient clipping."""

from __future__ import annotations

import math

import torch
from torch import nn

# Modules whose parameters never get weight decay (whatever their shape).
NO_DECAY_MODULES: tuple[type[nn.Module], ...] = (
    nn.Embedding,
    nn.EmbeddingBag,
    nn.LayerNorm,
    nn.GroupNorm,
    nn.modules.batchnorm._BatchNorm,
    *((nn.RMSNorm,) if hasattr(nn, "RMSNorm") else ()),  # torch >= 2.4
)


def build_optimizer(
    model: nn.Module,
    lr: float,
    weight_decay: float,
    betas: tuple[float, float],
    eps: float = 1e-8,
) -> torch.optim.AdamW:
    """AdamW over ``model``'s trainable parameters in two groups: group 0 with
    ``weight_decay`` (weight matrices), group 1 without (biases, norms, embeddings: every 1-D
    parameter and every parameter of a :data:`NO_DECAY_MODULES` module). A group with no
    parameters is left out. Parameters shared between modules are counted once."""
    no_decay_ids = {
        id(p)
        for m in model.modules()
        if isinstance(m, NO_DECAY_MODULES)
        for p in m.parameters(recurse=False)
    }
    decay, no_decay = [], []
    for p in model.parameters():  # de-duplicated, in registration order
        if not p.requires_grad:
            continue
        (no_decay if p.ndim < 2 or id(p) in no_decay_ids else decay).append(p)
    groups = [
        {"params": params, "weight_decay": wd}
        for params, wd in ((decay, weight_decay), (no_decay, 0.0))
        if params
    ]
    if not groups:
        raise ValueError("the model has no trainable parameters")
    return torch.optim.AdamW(groups, lr=lr, betas=betas, eps=eps)


def lr_at(
    step: int, base_lr: float, warmup_steps: int, total_steps: int, min_lr_ratio: float
) -> float:
    """Learning rate of (0-based) ``step``.

    Warm-up: ``base_lr * (step + 1) / warmup_steps`` for ``step < warmup_steps`` (the last
    warm-up step reaches ``base_lr``). Then cosine annealing from ``base_lr`` at
    ``step = warmup_steps`` down to ``base_lr * min_lr_ratio`` at ``step = total_steps``, and
    that minimum after it.
    """
    if warmup_steps < 0 or total_steps < 0 or step < 0:
        raise ValueError("step, warmup_steps and total_steps must be >= 0")
    if step < warmup_steps:
        return base_lr * (step + 1) / warmup_steps
    min_lr = base_lr * min_lr_ratio
    span = total_steps - warmup_steps
    if span <= 0:
        return base_lr
    progress = min(1.0, (step - warmup_steps) / span)
    return min_lr + (base_lr - min_lr) * 0.5 * (1.0 + math.cos(math.pi * progress))


def set_lr(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set the learning rate of every parameter group."""
    for group in optimizer.param_groups:
        group["lr"] = lr


def clip_grad(model: nn.Module, max_norm: float) -> float:
    """Clip the gradients' total L2 norm to ``max_norm`` (``<= 0``: no clipping); returns the
    norm before clipping (non-finite if a gradient is)."""
    params = [p for p in model.parameters() if p.grad is not None]
    if not params:
        return 0.0
    limit = max_norm if max_norm > 0 else math.inf
    return float(torch.nn.utils.clip_grad_norm_(params, limit))
