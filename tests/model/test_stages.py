"""Stage losses on a tiny model: finite, differentiable, and wired to the right trace fields."""

from __future__ import annotations

import torch

from maple.losses import LossConfig
from maple.rollout import rollout
from maple.train.stages import StageConfig, pretrain_step, rl_logp, rl_step, sft_step
from tests.model.conftest import tiny_model

LC, SC = LossConfig(), StageConfig(rl_group_size=3, rl_plan_anchor=0.1)
# RL with the departures (README "Departures"): the ego's own advantage, only the ego's latent
# drawn, the ego on its command's mode
SC_EGO = StageConfig(rl_group_size=3, rl_plan_anchor=0.1, rl_actions=("latent", "planner"),
                     rl_sample_reactive=False, rl_ego_advantage=True)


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
    # Eq. sft_loss's Delta = 1..T: T frames, 0..T-1 (frame d decodes z~_{t+d+1})
    T = tiny_batch.rollout_steps.shape[1] - 1
    assert trace.horizon == T - 1
    _, _, tr_all = sft_step(tiny_model().train(), tiny_batch, LC,
                            StageConfig(sft_frames="all"))
    assert tr_all.horizon == T


def test_sft_trains_the_mode_scorer_and_the_planner_selector(tiny_batch):
    """Before issue 11 the scorer and the selector got no gradient before RL; now SFT
    supervises both (and turning their weights to 0 gives the paper's form back)."""
    model = tiny_model().train()
    loss, terms, trace = sft_step(model, tiny_batch, LC, SC)
    for k in ("scorer", "scorer/acc", "selector", "selector/acc"):
        assert k in terms and torch.isfinite(terms[k]), k
    # the scorer's target is the decoded mode closest to the logged future, per frame
    R = trace.horizon + 1
    fut = tiny_batch.future[:, 0, :R, :, :2]
    fv = tiny_batch.future_valid[:, 0, :R]
    err = (trace.ego_modes.detach() - fut[:, :, None]).norm(dim=-1)
    ade = (err * fv[:, :, None]).sum(-1) / fv.sum(-1, keepdim=True).clamp(min=1)
    target = ade.argmin(-1)
    rows = fv.any(-1)
    ce = torch.nn.functional.cross_entropy(trace.mode_logits[:, :R][rows], target[rows],
                                           reduction="sum") / (tiny_batch.batch_size * R)
    torch.testing.assert_close(terms["scorer"], ce)
    loss.backward()
    assert model.mode_scorer.net[0].weight.grad.abs().sum() > 0
    assert model.selector.net[0].weight.grad.abs().sum() > 0
    off = LossConfig(sft_scorer_weight=0.0, sft_selector_weight=0.0)
    model.zero_grad(set_to_none=True)
    loss, terms, _ = sft_step(model, tiny_batch, off, SC)
    loss.backward()
    assert "scorer" not in terms and "selector" not in terms
    assert model.mode_scorer.net[0].weight.grad is None
    assert model.selector.net[0].weight.grad is None


def test_rl_defaults_are_the_papers_form():
    sc = StageConfig()
    assert set(sc.rl_actions) == {"latent", "mode", "planner"}
    assert sc.rl_sample_reactive and not sc.rl_ego_advantage


def test_rl_terms_and_replay(tiny_batch):
    model = tiny_model().train()
    gen = torch.Generator().manual_seed(1)
    loss, terms, trace = rl_step(model, tiny_batch, LC, SC_EGO, generator=gen)
    assert torch.isfinite(loss)
    assert trace.rewards is not None and trace.group_size == 3
    assert {"rl", "rl/pg", "rl/pg_ego", "rl/pg_others", "reward/total", "reward/ego_total",
            "rollout/collision_rate"} <= set(terms)
    # the ego's own advantage and the others': the two parts add up to the loss
    torch.testing.assert_close(terms["rl/pg"], terms["rl/pg_ego"] + terms["rl/pg_others"])
    loss.backward()
    assert _grads(model) > 0
    assert model.selector.net[0].weight.grad.abs().sum() > 0
    # without `mode` the ego follows its command's mode in RL, as maple eval drives it
    R = trace.horizon + 1
    cmd = (tiny_batch.commands[:, :R] - 1).clamp(0, 5).repeat_interleave(3, 0)
    assert (trace.ego_mode == cmd).all()
    assert model.mode_scorer.net[0].weight.grad is None
    # the parts of the log-probability: ego (latent) + others (latents, planner choices)
    parts = {p: rl_logp(trace, SC_EGO.rl_actions, p) for p in ("all", "ego", "others")}
    torch.testing.assert_close(parts["all"], parts["ego"] + parts["others"])
    torch.testing.assert_close(parts["ego"], trace.logp_ego)
    # without rl_sample_reactive only the ego draws its latent: the reactive agents follow
    # their prior means
    assert not SC_EGO.rl_sample_reactive
    torch.testing.assert_close(trace.latents[:, 1:], trace.mu_p[:, 1:])
    assert (trace.latents[:, 0] != trace.mu_p[:, 0]).any()
    # replaying the same actions under the same parameters gives the same log-probabilities
    with torch.no_grad():
        again = rollout(model, tiny_batch, policy="sample", group_size=3,
                        select_planners=True, replay=trace.detach(), rewards=False,
                        sample_reactive=SC_EGO.rl_sample_reactive)
    a = rl_logp(again, SC_EGO.rl_actions)
    b = rl_logp(trace, SC_EGO.rl_actions).detach()
    assert torch.allclose(a, b, atol=1e-3, rtol=1e-5)


def test_rl_with_the_mode_scorer_and_one_advantage(tiny_batch):
    """The paper's form: the ego mode sampled from the scorer (trained), one advantage of the
    total return for every action."""
    sc = StageConfig(rl_group_size=3, rl_actions=("latent", "mode", "planner"),
                     rl_ego_advantage=False)
    model = tiny_model().train()
    loss, terms, _ = rl_step(model, tiny_batch, LC, sc, generator=torch.Generator().manual_seed(1))
    assert "rl/pg_ego" not in terms
    loss.backward()
    assert model.mode_scorer.net[0].weight.grad.abs().sum() > 0


def test_sft_supervises_the_plan_the_greedy_policy_drives(tiny_batch):
    """The prior-mean decode (closed-loop inference) gets its own regression term; at frame 0
    it is exactly the greedy rollout's plan."""
    model = tiny_model().eval()  # eval: the posterior mean, deterministic
    with torch.no_grad():
        tr = rollout(model, tiny_batch, policy="teacher", rewards=False, prior_plans=True,
                     ego_modes="followed", aux=False)
        greedy = rollout(model, tiny_batch, horizon=0, policy="greedy", rewards=False,
                         aux=False)
    pp = tr.aux["plans_prior"]
    assert pp.shape == tr.plans.shape
    torch.testing.assert_close(pp[:, :, 0], greedy.plans[:, :, 0], rtol=1e-5, atol=1e-5)
    assert (pp[:, 0, 0] - tr.plans[:, 0, 0]).abs().max() > 0  # posterior and prior differ
    model.train()
    loss, terms, _ = sft_step(model, tiny_batch, LC, SC)
    assert {"prior_ego", "prior_ego/mse", "prior_react"} <= set(terms)
    loss.backward()
    assert model.planner_pool.prior.l1.weight.grad[0].abs().sum() > 0
    model.zero_grad(set_to_none=True)
    _, terms, _ = sft_step(model, tiny_batch, LossConfig(sft_prior_plan_weight=0.0), SC)
    assert "prior_ego" not in terms
