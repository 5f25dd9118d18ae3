"""The planner pool: grouped matmuls (both ways), the folded GRU, one-mode decoding, and
checkpoints of the earlier two-module layout."""

from __future__ import annotations

import torch
from torch import Tensor

from maple.model.planner import PlannerPool, grouped_mm_available
from maple.train.checkpoint import apply_model_state
from tests.model.conftest import tiny_model


def pool_and_inputs(seed: int = 0):
    torch.manual_seed(seed)
    pool = PlannerPool(n_behaviour=4, d_model=32, latent=8, waypoints=6, hidden=16,
                       ego_modes=3)
    N, Nc = 5, 4
    pid = torch.randint(1, 5, (N, Nc))
    pid[:, 0] = 0
    h = torch.randn(N, Nc, 32, requires_grad=True)
    return pool, pid, h


def reference_decode(pool: PlannerPool, h: Tensor, z: Tensor, pid: Tensor) -> Tensor:
    """The textbook GRU, row by row with each row's own planner's weights, feeding each
    offset back: (N, K + Nc - 1, W, 2)."""
    N, Nc, _ = h.shape
    H, K = pool.Hg, pool.K
    out = torch.zeros(N, K + Nc - 1, pool.W, 2)
    for n in range(N):
        rows = [(0, k, k) for k in range(K)] + [(j, K, K + j - 1) for j in range(1, Nc)]
        for slot, mode, r in rows:
            p = int(pid[n, slot])
            hid = torch.tanh(h[n, slot] @ pool.h0.weight[p] + pool.h0.bias[p])
            base = torch.cat([z[n, slot], pool.mode_emb[mode]])
            prev = torch.zeros(2)
            for w in range(pool.W):
                gx = torch.cat([base, prev]) @ pool.gx.weight[p] + pool.gx.bias[p]
                gh = hid @ pool.gh.weight[p] + pool.gh.bias[p]
                rg = torch.sigmoid(gx[:H] + gh[:H])
                ug = torch.sigmoid(gx[H:2 * H] + gh[H:2 * H])
                c = torch.tanh(gx[2 * H:] + rg * gh[2 * H:])
                hid = (1 - ug) * c + ug * hid
                prev = hid @ pool.outp.weight[p] + pool.outp.bias[p]
                out[n, r, w] = prev
    return (out * pool.step_scale).cumsum(2)


def test_decoder_equals_the_textbook_gru_both_ways():
    pool, pid, h = pool_and_inputs()
    z = torch.randn(h.shape[0], h.shape[1], pool.L)
    with torch.no_grad():
        ref = reference_decode(pool, h, z, pid)
        for fast in (False, True):
            if fast and not grouped_mm_available(torch.device("cpu"), torch.float32):
                continue
            rows = pool.rows(pid, grouped_mm=fast)
            got = pool.decode(h.reshape(-1, 32), z.reshape(-1, pool.L), rows)
            torch.testing.assert_close(got, ref, rtol=1e-4, atol=1e-5)


def test_grouped_mm_and_gather_paths_agree_with_gradients():
    outs = {}
    for fast in (False, True):
        pool, pid, h = pool_and_inputs()
        if fast and not grouped_mm_available(torch.device("cpu"), torch.float32):
            continue
        rows = pool.rows(pid, all_ego_modes=False, grouped_mm=fast)
        tgt = torch.randn(*pid.shape, pool.W, 2)
        o = pool(h, rows, tgt, torch.ones(*pid.shape, pool.W, dtype=torch.bool), "posterior",
                 ego_mode=torch.tensor([0, 1, 2, 0, 1]))
        (o.ego.square().sum() + o.traj.square().sum() + o.mu_q.sum()).backward()
        outs[fast] = (o.ego.detach(), o.traj.detach(), h.grad.clone(),
                      {n: p.grad.clone() for n, p in pool.named_parameters()
                       if p.grad is not None})
    if len(outs) == 2:
        a, b = outs[False], outs[True]
        for x, y in zip(a[:3], b[:3], strict=True):
            torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-5)
        assert a[3].keys() == b[3].keys() and "planner_pool" not in a[3]
        for n in a[3]:
            torch.testing.assert_close(a[3][n], b[3][n], rtol=1e-4, atol=1e-5, msg=n)


def test_one_mode_decoding_is_the_followed_mode_of_all():
    pool, pid, h = pool_and_inputs()
    mode = torch.tensor([2, 0, 1, 1, 0])
    with torch.no_grad():
        every = pool(h, pool.rows(pid))
        one = pool(h, pool.rows(pid, all_ego_modes=False), ego_mode=mode)
    assert every.ego.shape[1] == pool.K and one.ego.shape[1] == 1
    torch.testing.assert_close(one.ego[:, 0], every.ego[torch.arange(5), mode])
    torch.testing.assert_close(one.traj, every.traj)


def legacy_state(model) -> dict[str, Tensor]:
    """The model's state in the earlier layout: ``ego_planner.*`` (one planner, K modes) and
    ``planners.*`` (N_P planners, one mode), weights side by side as (d_in, n * d_out)."""
    out = {}
    for k, v in model.state_dict().items():
        if not k.startswith("planner_pool."):
            out[k] = v
            continue
        name = k[len("planner_pool."):]
        if name == "mode_emb":
            ego, pool = v[:-1], v[-1:]
        elif name.endswith(".weight"):  # (n, d_in, d_out) -> (d_in, n * d_out)
            side = v.transpose(0, 1).reshape(v.shape[1], -1)
            d = v.shape[2]
            ego, pool = side[:, :d], side[:, d:]
        else:
            ego, pool = v[:1], v[1:]
        out["ego_planner." + name] = ego.clone()
        out["planners." + name] = pool.clone()
    return out


def test_checkpoints_of_the_two_module_layout_load(tiny_batch):
    from maple.rollout import rollout

    src = tiny_model(seed=1).eval()
    dst = tiny_model(seed=2).eval()
    apply_model_state(dst, legacy_state(src), source="legacy.safetensors")
    for k, v in src.state_dict().items():
        assert torch.equal(dst.state_dict()[k], v), k
    with torch.no_grad():
        a = rollout(src, tiny_batch, rewards=False)
        b = rollout(dst, tiny_batch, rewards=False)
    assert torch.equal(a.states, b.states)
