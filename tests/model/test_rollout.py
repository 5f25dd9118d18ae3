"""Latent rollout: shapes, the cached step, gradients, groups, options, both backbones."""

from __future__ import annotations

import pytest
import torch

from maple.rollout import advance, from_local, rollout, to_local
from tests.model.conftest import QWEN_TINY, TINY_MODEL, tiny_model

BACKBONES = [pytest.param(TINY_MODEL, id="compact"), pytest.param(QWEN_TINY, id="qwen2")]


@pytest.fixture(params=BACKBONES)
def model(request):
    if request.param.backbone == "qwen2":
        pytest.importorskip("transformers")
    return tiny_model(request.param).eval()


def test_trace_shapes_and_validate(model, tiny_batch):
    tr = rollout(model, tiny_batch, policy="greedy", rewards=False).validate()
    B, A = tiny_batch.agent_mask.shape
    T = tiny_batch.rollout_steps.shape[1] - 1
    assert tr.states.shape == (B, A, T + 1, 5)
    assert tr.plans.shape == (B, 1 + tiny_batch.num_reactive, T + 1, 6, 2)
    assert tr.tokens.shape[:3] == (B, T + 1, A)
    # frame 0 is the perceived state; padding slots stay invalid
    pm = tiny_batch.agent_mask
    assert torch.allclose(tr.states[:, :, 0, :2][pm], tiny_batch.perceived[..., :2][pm])
    assert not tr.valid[~pm].any()
    assert (tr.planner[:, 0] == 0).all()


def test_cached_step_equals_full_sequence(model, tiny_batch):
    """A rollout step against the KV cache equals re-encoding [prefix | agents] at once."""
    with torch.no_grad():
        ctx = model.encode(tiny_batch)
        cached = model.transition(ctx.queries, ctx.agent_mask, ctx.cache)
        prefix, pmask, _ = model.prefix(tiny_batch)
        full = model.backbone.full(prefix, pmask, ctx.queries, ctx.agent_mask)
    m = ctx.agent_mask
    assert torch.allclose(cached[m], full[m], atol=1e-5)


def test_horizon_one_equals_single_step_path(model, tiny_batch):
    with torch.no_grad():
        single = rollout(model, tiny_batch, horizon=0, policy="greedy", rewards=False)
        tr = rollout(model, tiny_batch, horizon=1, policy="greedy", rewards=False)
        # frame 0 of the rollout is the single-step path
        assert torch.allclose(tr.plans[:, :, 0], single.plans[:, :, 0], atol=1e-6)
        assert torch.allclose(tr.tokens[:, 0], single.tokens[:, 0], atol=1e-6)
        # frame 1 is one transition of the fed-back decoded state, done by hand
        ctx = model.encode(tiny_batch)
        z0 = model.transition(ctx.queries, ctx.agent_mask, ctx.cache)
        s1 = tr.states[:, :, 1]
        from maple.model.encoder import dyn_from_states

        x1 = model.agents.feed(z0, dyn_from_states(s1), ctx.static)
        z1 = model.transition(x1, ctx.agent_mask, ctx.cache)
    m = tiny_batch.agent_mask
    assert torch.allclose(tr.tokens[:, 1][m], z1[m], atol=1e-5)


def test_sft_gradients_reach_the_encoder_from_the_last_step(tiny_batch):
    model = tiny_model().train()
    tr = rollout(model, tiny_batch, policy="teacher", rewards=False)
    T = tr.horizon
    last = tr.plans[:, :, T]  # only the last rollout step
    tgt = tiny_batch.future[:, : tr.num_controlled, T, :, :2]
    v = tiny_batch.future_valid[:, : tr.num_controlled, T]
    loss = ((last - tgt).abs().sum(-1) * v).sum() / v.sum().clamp(min=1)
    loss.backward()
    for name, p in (("raster cnn", model.raster.cnn[0].weight),
                    ("map encoder", model.map_enc.point[0].weight),
                    ("agent queries", model.agents.state[0].weight),
                    ("backbone", next(model.backbone.parameters()))):
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_groups_share_the_prefix_and_sampling_differs(model, tiny_batch):
    G = 3
    with torch.no_grad():
        g = rollout(model, tiny_batch, policy="greedy", group_size=G, rewards=False)
        one = rollout(model, tiny_batch, policy="greedy", rewards=False)
        gen = torch.Generator().manual_seed(0)
        s = rollout(model, tiny_batch, policy="sample", group_size=G, rewards=False,
                    select_planners=True, generator=gen)
    B = tiny_batch.batch_size
    st = g.states.view(B, G, *g.states.shape[1:])
    assert torch.allclose(st[:, 0], one.states, atol=1e-5)
    assert torch.allclose(st[:, 1], st[:, 0], atol=1e-5)
    ss = s.states.view(B, G, *s.states.shape[1:])
    assert not torch.allclose(ss[:, 0, 0, 1:], ss[:, 1, 0, 1:])  # the ego's samples differ
    assert torch.isfinite(s.logp).all() and (s.logp[:, : s.horizon] != 0).all()
    assert (s.logp[:, s.horizon] == 0).all()  # frame T's actions are not executed
    assert s.selector_logits.shape == (B * G, tiny_batch.num_reactive, model.num_planners)


def test_background_from_log(model, tiny_batch):
    with torch.no_grad():
        tr = rollout(model, tiny_batch, policy="greedy", background="log", rewards=False)
    nc = tr.num_controlled
    lv = tiny_batch.rollout_valid[:, nc:, 1:]
    assert torch.equal(tr.valid[:, nc:, 1:], lv)
    got = tr.states[:, nc:, 1:][lv]
    assert torch.allclose(got, tiny_batch.rollout[:, nc:, 1:][lv])


def test_planner_override_and_ego_scorer(model, tiny_batch):
    NR = tiny_batch.num_reactive
    po = torch.full((tiny_batch.batch_size, NR), 2)
    with torch.no_grad():
        tr = rollout(model, tiny_batch, policy="greedy", planner_override=po, rewards=False,
                     ego_mode="scorer")
    m = tiny_batch.agent_mask[:, 1:1 + NR]
    assert (tr.planner[:, 1:][m] == 2).all() and (tr.planner[:, 1:][~m] == -1).all()
    assert torch.equal(tr.ego_mode, tr.mode_logits.argmax(-1))
    with pytest.raises(ValueError, match="pool ids"):
        rollout(model, tiny_batch, planner_override=torch.full_like(po, 99), rewards=False)


def test_frames_round_trip_and_advance():
    pose = torch.tensor([[1.0, 2.0, 0.7]])
    p = torch.randn(1, 5, 2)
    assert torch.allclose(from_local(to_local(p, pose), pose), p, atol=1e-6)
    # a straight plan at 10 m/s, waypoints every 0.5 s; stride = waypoint stride
    states = torch.tensor([[0.0, 0.0, 0.0, 10.0, 0.0]])
    traj = torch.stack([torch.arange(1, 7) * 5.0, torch.zeros(6)], -1)[None]
    nxt = advance(states, traj, torch.tensor([1.0]), torch.tensor([0.5]))
    assert torch.allclose(nxt, torch.tensor([[5.0, 0.0, 0.0, 10.0, 0.0]]))
    # half a waypoint interval (a 4 Hz rollout over 2 Hz waypoints): interpolated
    nxt = advance(states, traj, torch.tensor([0.5]), torch.tensor([0.25]))
    assert torch.allclose(nxt[0, :2], torch.tensor([2.5, 0.0]))
    # standing still keeps the heading
    still = advance(torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]]), torch.zeros(1, 6, 2),
                    torch.tensor([1.0]), torch.tensor([0.5]))
    assert still[0, 2] == 1.0 and still[0, 3] == 0.0


def test_qwen2_weights_from_a_local_folder(tmp_path, tiny_batch):
    transformers = pytest.importorskip("transformers")
    from maple.errors import MapleInputError
    from maple.model.backbone import QWEN2_PRESETS

    qc = transformers.Qwen2Config(vocab_size=16, max_position_embeddings=512,
                                  **QWEN2_PRESETS["tiny"])
    torch.manual_seed(3)
    ref = transformers.Qwen2Model(qc)
    ref.save_pretrained(tmp_path / "qwen")
    cfg = QWEN_TINY.__class__(**{**QWEN_TINY.__dict__, "qwen_path": str(tmp_path / "qwen")})
    model = tiny_model(cfg).eval()
    w = model.backbone.llm.layers[0].self_attn.q_proj.weight
    assert torch.equal(w, ref.layers[0].self_attn.q_proj.weight)
    with torch.no_grad():
        rollout(model, tiny_batch, horizon=1, rewards=False).validate()
    bad = QWEN_TINY.__class__(**{**QWEN_TINY.__dict__, "qwen_path": str(tmp_path / "none")})
    with pytest.raises(MapleInputError, match="config.json"):
        tiny_model(bad)


def test_no_reactive_slots_with_planner_selection(tiny_scenes):
    """N_R = 0: selecting planners is a no-op (nothing to choose), GRPO sampling still runs."""
    from dataclasses import replace

    from maple.data.dataset import SceneWindowDataset, collate
    from tests.model.conftest import TINY_DATA

    data = replace(TINY_DATA, num_reactive=0)
    ds = SceneWindowDataset(tiny_scenes, data)
    batch = collate([ds[0], ds[len(ds) - 1]])
    model = tiny_model(data=data)
    tr = rollout(model, batch, policy="sample", group_size=2, select_planners=True,
                 generator=torch.Generator().manual_seed(0)).validate()
    assert tr.num_controlled == 1 and tr.planner.shape == (4, 1)
    assert tr.selector_logits is None and torch.equal(tr.logp_planner, torch.zeros(4))
    assert torch.isfinite(tr.logp).all()


def test_ego_sees_the_agents_of_its_own_step(model, tiny_batch):
    """Inside one rollout step the ego (slot 0) attends to the other agents' tokens of the
    same step, with either backbone (the qwen2 step once used the LLM's causal mask, under
    which slot 0 saw no agent of its step: a change of a reactive agent changed nothing)."""
    with torch.no_grad():
        ctx = model.encode(tiny_batch)
        x = ctx.queries.clone()
        m = ctx.agent_mask
        b = int(torch.nonzero(m[:, 1])[0, 0])  # a sample with a reactive agent in slot 1
        z = model.transition(x, m, ctx.cache)
        x2 = x.clone()
        x2[b, 1] += torch.randn_like(x2[b, 1])
        z2 = model.transition(x2, m, ctx.cache)
    assert (z2[b, 0] - z[b, 0]).abs().max() > 1e-4
    # and the change stays inside its sample
    others = torch.arange(m.shape[0]) != b
    assert torch.allclose(z2[others], z[others], atol=1e-6)


def test_a_reactive_agents_state_changes_the_egos_plan(model, tiny_batch):
    """Moving a reactive agent by 13 m at frame 0 changes the ego's token and plan at frame 0
    (without the dependence both would be bitwise the same)."""
    import dataclasses

    b = int(torch.nonzero(tiny_batch.agent_mask[:, 1])[0, 0])
    moved = tiny_batch.perceived.clone()
    moved[b, 1, :2] += torch.tensor([12.0, -6.0])
    other = dataclasses.replace(tiny_batch, perceived=moved)
    with torch.no_grad():
        t0 = rollout(model, tiny_batch, horizon=0, policy="greedy", rewards=False)
        t1 = rollout(model, other, horizon=0, policy="greedy", rewards=False)
    assert (t1.tokens[b, 0, 0] - t0.tokens[b, 0, 0]).abs().max() > 1e-6
    assert not torch.equal(t1.plans[b, 0, 0], t0.plans[b, 0, 0])


def test_the_model_is_not_called_directly(model, tiny_batch):
    """A rollout drives the model (the single-step path is ``horizon=0``); calling it says so."""
    with pytest.raises(TypeError, match="rollout"):
        model(tiny_batch)
