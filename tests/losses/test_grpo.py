"""GRPO advantages and loss against plain Python loops (maple.losses.grpo)."""

from __future__ import annotations

import math

import pytest
import torch

from maple.losses import LossConfig, group_advantages, grpo_loss

F64 = torch.float64


def loop_advantages(R: list[list[float]], scale_std: bool, eps: float) -> list[list[float]]:
    out = []
    for group in R:
        m = sum(group) / len(group)
        sd = math.sqrt(sum((r - m) ** 2 for r in group) / len(group))
        out.append([(r - m) / (sd + eps) if scale_std else r - m for r in group])
    return out


def loop_loss(logp, adv, mask, old=None, eps=None, ref=None, beta=0.0):
    B, G, T = len(logp), len(logp[0]), len(logp[0][0])
    pg = 0.0
    for b in range(B):
        acc = 0.0
        for q in range(G):
            a = adv[b][q]
            for t in range(T):
                if not mask[b][q][t]:
                    continue
                if eps is None or old is None:
                    acc += a * logp[b][q][t]
                else:
                    r = math.exp(logp[b][q][t] - old[b][q][t])
                    acc += min(r * a, min(max(r, 1 - eps), 1 + eps) * a)
        pg += acc / G
    pg = -pg / B
    kl, n = 0.0, 0
    if ref is not None:
        for b in range(B):
            for q in range(G):
                for t in range(T):
                    if mask[b][q][t]:
                        d = ref[b][q][t] - logp[b][q][t]
                        kl += math.exp(d) - d - 1
                        n += 1
        kl /= max(n, 1)
    return pg, kl, pg + beta * kl


@pytest.mark.parametrize("G", [2, 3, 4, 5])
@pytest.mark.parametrize("scale_std", [False, True])
def test_group_advantages_against_loop(G, scale_std):
    gen = torch.Generator().manual_seed(G)
    R = torch.randn(3, G, generator=gen, dtype=F64) * 5
    got = group_advantages(R, scale_std=scale_std, eps=1e-4)
    ref = torch.tensor(loop_advantages(R.tolist(), scale_std, 1e-4), dtype=F64)
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)


def test_group_advantages_single_rollout_and_ties():
    assert (group_advantages(torch.ones(2, 1), scale_std=True) == 0).all()
    assert (group_advantages(torch.full((2, 3), 7.0), scale_std=True) == 0).all()


def _inputs(G, T=5, B=3, seed=0):
    gen = torch.Generator().manual_seed(seed + 10 * G)
    logp = (-torch.rand(B, G, T, generator=gen, dtype=F64) * 3).requires_grad_(True)
    adv = group_advantages(torch.randn(B, G, generator=gen, dtype=F64), scale_std=True)
    mask = torch.rand(B, G, T, generator=gen) > 0.3
    old = logp.detach() + 0.5 * torch.randn(B, G, T, generator=gen, dtype=F64)
    ref = logp.detach() + 0.3 * torch.randn(B, G, T, generator=gen, dtype=F64)
    return logp, adv, mask, old, ref


@pytest.mark.parametrize("G", [2, 3, 4, 5])
def test_grpo_plain_against_loop(G):
    logp, adv, mask, old, _ = _inputs(G)
    out = grpo_loss(logp, adv, mask, old_logp=old, cfg=LossConfig())  # old ignored: no clip
    pg, _, _ = loop_loss(logp.tolist(), adv.tolist(), mask.tolist())
    assert math.isclose(out["rl/pg"].item(), pg, rel_tol=1e-12)
    assert out["rl"].item() == out["rl/pg"].item()
    assert out["rl/clip_frac"].item() == 0.0 and out["rl/kl"].item() == 0.0
    assert math.isclose(out["rl/adv_abs"].item(), adv.abs().mean().item())
    out["rl"].backward()
    # d L / d logp_bqt = -A_bq m_bqt / (B G)
    B = logp.shape[0]
    expect = -(adv[..., None] * mask) / (B * G)
    torch.testing.assert_close(logp.grad, expect.to(F64), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("G", [2, 3, 4, 5])
def test_grpo_clipped_against_loop(G):
    logp, adv, mask, old, ref = _inputs(G)
    cfg = LossConfig(clip_eps=0.2, kl_beta=0.05)
    out = grpo_loss(logp, adv, mask, old_logp=old, ref_logp=ref, cfg=cfg)
    pg, kl, total = loop_loss(logp.tolist(), adv.tolist(), mask.tolist(), old.tolist(), 0.2,
                              ref.tolist(), 0.05)
    assert math.isclose(out["rl/pg"].item(), pg, rel_tol=1e-12)
    assert math.isclose(out["rl/kl"].item(), kl, rel_tol=1e-12)
    assert math.isclose(out["rl"].item(), total, rel_tol=1e-12)
    # the clipped branch is active somewhere: those steps get no gradient
    ratio = (logp.detach() - old).exp()
    a = adv[..., None].expand_as(ratio)
    cut = mask & (((a > 0) & (ratio > 1.2)) | ((a < 0) & (ratio < 0.8)))
    assert cut.any()
    assert math.isclose(out["rl/clip_frac"].item(), cut.sum().item() / mask.sum().item())
    grad_pg, = torch.autograd.grad(out["rl/pg"], logp)
    assert (grad_pg[cut] == 0).all()
    live = mask & ~cut
    assert (grad_pg[live] != 0).all()
    assert (grad_pg[~mask] == 0).all()


def test_grpo_clip_at_ratio_one_matches_plain_gradient():
    logp, adv, mask, _, _ = _inputs(3)
    plain = grpo_loss(logp, adv, mask)
    clipped = grpo_loss(logp, adv, mask, old_logp=logp.detach(), cfg=LossConfig(clip_eps=0.2))
    g1, = torch.autograd.grad(plain["rl"], logp)
    g2, = torch.autograd.grad(clipped["rl"], logp)
    torch.testing.assert_close(g1, g2, rtol=1e-12, atol=1e-15)


def test_grpo_kl_k3_value_and_grad():
    logp = torch.tensor([[[-1.0, -2.0, -0.5]]], dtype=F64, requires_grad=True)
    ref = torch.tensor([[[-1.5, -2.0, 0.0]]], dtype=F64)
    mask = torch.tensor([[[True, True, False]]])
    out = grpo_loss(logp, torch.zeros(1, 1, dtype=F64), mask, ref_logp=ref,
                    cfg=LossConfig(kl_beta=0.1))
    d = -0.5
    k3 = (math.exp(d) - d - 1 + 0.0) / 2
    assert math.isclose(out["rl/kl"].item(), k3, rel_tol=1e-12)
    assert math.isclose(out["rl"].item(), 0.1 * k3, rel_tol=1e-12)
    out["rl"].backward()
    # d k3 / d logp = 1 - exp(ref - logp), averaged over 2 valid steps, times beta
    assert math.isclose(logp.grad[0, 0, 0].item(), 0.1 * (1 - math.exp(d)) / 2, rel_tol=1e-12)
    assert logp.grad[0, 0, 2].item() == 0.0


def test_grpo_all_masked_is_zero_with_grad():
    logp = torch.randn(2, 3, 4, requires_grad=True)
    adv = torch.randn(2, 3)
    mask = torch.zeros(2, 3, 4, dtype=torch.bool)
    for cfg, old in ((LossConfig(), None), (LossConfig(clip_eps=0.2, kl_beta=0.1), logp + 50)):
        out = grpo_loss(logp, adv, mask, old_logp=None if old is None else old.detach(),
                        ref_logp=logp.detach() - 80, cfg=cfg)
        assert out["rl"].item() == 0.0 and torch.isfinite(out["rl/kl"])
        g, = torch.autograd.grad(out["rl"], logp)
        assert torch.isfinite(g).all() and (g == 0).all()
