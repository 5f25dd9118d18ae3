"""GRPO objective of the RL stage (paper Eq. grpo_loss) with its optional PPO clip and KL.

Axis order everywhere: B scenes (groups), G rollouts per group (the paper's Q), T steps of a
rollout (its Delta). ``logp[b, q, t]`` is the summed log-probability of the actions sampled at
step t of rollout q (planner choices, planner latents, ego mode); ``step_mask`` marks real
steps.
"""

from __future__ import annotations

import torch
from torch import Tensor

from maple.losses.config import DEFAULT_LOSS_CONFIG, LossConfig


def group_advantages(returns: Tensor, scale_std: bool = False, eps: float = 1e-4) -> Tensor:
    """Group-relative advantages: (B, G) -> (B, G), ``A = R - mean_g R``.

    With ``scale_std`` the centred returns are divided by ``std_g R + eps``, where std is the
    population standard deviation (``unbiased=False``, divisor G), so a group of one rollout
    gives A = 0 rather than NaN. Returned detached (advantages are constants of the loss).
    """
    if returns.dim() != 2:
        raise ValueError(f"returns must be (B, G), got {tuple(returns.shape)}")
    r = returns.detach()
    adv = r - r.mean(dim=1, keepdim=True)
    if scale_std:
        adv = adv / (r.std(dim=1, unbiased=False, keepdim=True) + eps)
    return adv


def grpo_loss(
    logp: Tensor,
    advantages: Tensor,
    step_mask: Tensor,
    old_logp: Tensor | None = None,
    ref_logp: Tensor | None = None,
    cfg: LossConfig = DEFAULT_LOSS_CONFIG,
) -> dict[str, Tensor]:
    """Policy-gradient loss of Eq. grpo_loss.

    Shapes: ``logp``, ``old_logp``, ``ref_logp`` (B, G, T); ``advantages`` (B, G) (treated as
    constants); ``step_mask`` (B, G, T) bool. Masked steps contribute nothing.

    - Plain (the paper; ``cfg.clip_eps`` None or no ``old_logp``)::

          L_pg = -(1/B) sum_b (1/G) sum_q A_bq sum_t m_bqt logp_bqt

      (sum over steps, mean over the group and over B, exactly as Eq. grpo_loss). ``old_logp``
      is then ignored.
    - Clipped (``cfg.clip_eps`` = eps and ``old_logp`` given): with the per-step ratio
      ``r = exp(logp - old_logp)``, the step term ``logp A`` becomes
      ``min(r A, clip(r, 1 - eps, 1 + eps) A)``, same sums and normalisation. At r = 1 its
      gradient equals the plain one.
    - ``"rl/kl"``: mean over valid steps of the k3 estimator ``exp(d) - d - 1``,
      ``d = ref_logp - logp`` (0 without ``ref_logp``); added as ``cfg.kl_beta * kl`` when
      kl_beta > 0.

    Returns ``"rl/pg"``, ``"rl/kl"``, ``"rl"`` = pg + kl_beta kl, and diagnostics (detached)
    ``"rl/clip_frac"`` (share of valid steps whose clipped branch is active, i.e. the gradient
    is cut: A > 0 and r > 1 + eps, or A < 0 and r < 1 - eps; 0 when not clipping) and
    ``"rl/adv_abs"`` (mean |A| over the B x G rollouts).
    """
    if logp.dim() != 3:
        raise ValueError(f"logp must be (B, G, T), got {tuple(logp.shape)}")
    B, G, T = logp.shape
    if advantages.shape != (B, G) or step_mask.shape != (B, G, T):
        raise ValueError(f"advantages must be (B, G) and step_mask (B, G, T) for logp "
                         f"{tuple(logp.shape)}; got {tuple(advantages.shape)}, "
                         f"{tuple(step_mask.shape)}")
    mask = step_mask.to(torch.bool)
    adv = advantages.detach().to(logp.dtype)[..., None]  # (B, G, 1)
    zero = torch.zeros_like(logp)
    clip_frac = torch.zeros((), dtype=logp.dtype, device=logp.device)

    if cfg.clip_eps is not None and old_logp is not None:
        eps = cfg.clip_eps
        log_ratio = torch.where(mask, logp - old_logp.detach(), zero)
        ratio = log_ratio.exp()
        unclipped = ratio * adv
        clipped = ratio.clamp(1.0 - eps, 1.0 + eps) * adv
        step_term = torch.minimum(unclipped, clipped)
        with torch.no_grad():
            cut = ((adv > 0) & (ratio > 1.0 + eps)) | ((adv < 0) & (ratio < 1.0 - eps))
            clip_frac = (cut & mask).sum().to(logp.dtype) / mask.sum().clamp(min=1)
    else:
        step_term = torch.where(mask, logp, zero) * adv
    step_term = torch.where(mask, step_term, zero)
    pg = -step_term.sum(-1).mean(-1).mean() if B * G > 0 else logp.sum() * 0.0

    if ref_logp is not None:
        d = torch.where(mask, ref_logp.detach() - logp, zero)
        k3 = d.exp() - d - 1.0
        kl = torch.where(mask, k3, zero).sum() / mask.sum().clamp(min=1).to(logp.dtype)
    else:
        kl = logp.sum() * 0.0
    total = pg + cfg.kl_beta * kl if cfg.kl_beta > 0 else pg
    return {
        "rl/pg": pg,
        "rl/kl": kl,
        "rl": total,
        "rl/clip_frac": clip_frac,
        "rl/adv_abs": advantages.detach().abs().mean().to(logp.dtype)
        if advantages.numel() else clip_frac * 0.0,
    }
