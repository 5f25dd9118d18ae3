"""Stage losses on a tiny model: finite, differentiable, and wired to the right trace fields."""

from __future__ import annotations

import torch

from maple.losses import LossConfig
from maple.rollout import rollout
from maple.train.stages import StageConfig, pretrain_step, rl_logp, rl_step, sft_step
from tests.model.conftest import tiny_model

LC, SC = LossConfig(), StageConfig(rl_group_size=3, rl_plan_anchor=0.1)


def _grads(model) -> float:
    return sum(float(p.grad.abs().sum()) for p in model.parameters() if p.grad is not None)


def test_pretrain_terms(tiny_batch):
    model = tiny_model().train()
    loss, terms, trace = pretrain_step(model, tiny_batch, LC, SC)
    assert torch.isfinite(loss)
    for k in ("det", "map", "tra", "mot", "state", "state/ms", "state/ts"):
        assert k in terms and torch.isfinite(terms[k]), k
    loss.backward()
    assert model.det_head.net[0].weight.grad.abs().sum() > 0
    assert model.raster.cnn[0].weight.grad.abs().sum() > 0
    assert trace.horizon == SC.pretrain_horizon


def test_sft_terms(tiny_batch):
    model = tiny_model().train()
    loss, terms, trace = sft_step(model, tiny_batch, LC, SC)
    assert torch.isfinite(loss)
    for k in ("plan_ego", "plan_ego/kl", "plan_ego/mse", "plan_react", "bg_mot", "state"):
        assert k in terms, k
    loss.backward()
    pool = model.planner_pool  # weights (n, d_in, d_out): planner 0 is the ego's
    assert pool.post.l1.weight.grad[0].abs().sum() > 0  # the ego planner
    assert pool.prior.l1.weight.grad[1:].abs().sum() > 0  # behaviour planners
    assert trace.horizon == tiny_batch.rollout_steps.shape[1] - 1


def test_rl_terms_and_replay(tiny_batch):
    model = tiny_model().train()
    gen = torch.Generator().manual_seed(1)
    loss, terms, trace = rl_step(model, tiny_batch, LC, SC, generator=gen)
    assert torch.isfinite(loss)
    assert trace.rewards is not None and trace.group_size == 3
    assert {"rl", "rl/pg", "reward/total", "rollout/collision_rate"} <= set(terms)
    loss.backward()
    assert _grads(model) > 0
    assert model.selector.net[0].weight.grad.abs().sum() > 0
    assert model.mode_scorer.net[0].weight.grad.abs().sum() > 0
    # replaying the same actions under the same parameters gives the same log-probabilities
    with torch.no_grad():
        again = rollout(model, tiny_batch, policy="sample", group_size=3, ego_mode="scorer",
                        select_planners=True, replay=trace.detach(), rewards=False)
    a = rl_logp(again, SC.rl_actions)
    b = rl_logp(trace, SC.rl_actions).detach()
    assert torch.allclose(a, b, atol=1e-3, rtol=1e-5)
