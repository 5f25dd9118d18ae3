"""Pretraining losses against brute force and plain loops (maple.losses.pretrain, focal)."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from maple.losses import (
    LossConfig,
    batched_hungarian_match,
    detection_loss,
    hungarian_match,
    map_loss,
    motion_loss,
    pretrain_objective,
    sigmoid_focal_loss,
    softmax_focal_loss,
    state_loss,
    traffic_state_loss,
)

F64 = torch.float64
CFG = LossConfig()


# ------------------------------------------------------------------------------------------
# Hungarian matching


def brute_force_cost(cost: torch.Tensor) -> float:
    """Least total cost over all injective assignments of the smaller axis into the larger."""
    c = cost if cost.shape[0] >= cost.shape[1] else cost.T
    q, g = c.shape
    perms = itertools.permutations(range(q), g)
    return min(sum(float(c[p[j], j]) for j in range(g)) for p in perms)


@pytest.mark.parametrize("shape", [(1, 1), (3, 3), (4, 2), (5, 3), (2, 4), (6, 6)])
def test_hungarian_equals_brute_force(shape):
    gen = torch.Generator().manual_seed(sum(shape))
    for _ in range(5):
        cost = torch.rand(shape, generator=gen, dtype=F64)
        rows, cols = hungarian_match(cost)
        assert rows.numel() == min(shape)
        assert len(set(rows.tolist())) == rows.numel() and len(set(cols.tolist())) == cols.numel()
        assert math.isclose(float(cost[rows, cols].sum()), brute_force_cost(cost), rel_tol=1e-12)


def test_hungarian_empty_and_nonfinite():
    rows, cols = hungarian_match(torch.zeros(4, 0))
    assert rows.numel() == 0 and cols.numel() == 0
    cost = torch.tensor([[float("inf"), 1.0], [2.0, float("nan")]])
    rows, cols = hungarian_match(cost)
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 1), (1, 0)]


def test_batched_hungarian_with_counts_and_masks():
    gen = torch.Generator().manual_seed(0)
    cost = torch.rand(3, 5, 4, generator=gen, dtype=F64)
    counts = torch.tensor([4, 2, 0])
    mask = torch.tensor([[True] * 4, [True, True, False, False], [False] * 4])
    for tv in (counts, mask):
        out = batched_hungarian_match(cost, tv)
        for b, (rows, cols) in enumerate(out):
            n = int(counts[b])
            assert cols.numel() == n and (cols < n).all()
            if n:
                assert math.isclose(float(cost[b][rows, cols].sum()),
                                    brute_force_cost(cost[b, :, :n]), rel_tol=1e-12)
    rows, cols = batched_hungarian_match(cost, torch.tensor([[True, False, True, False]] * 3))[0]
    assert set(cols.tolist()) == {0, 2}


# ------------------------------------------------------------------------------------------
# Focal losses against per-element loops


def test_sigmoid_focal_against_loop():
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(3, 4, generator=gen, dtype=F64) * 3
    t = (torch.rand(3, 4, generator=gen) > 0.5).to(F64)
    mask = torch.rand(3, 4, generator=gen) > 0.3
    a, g = 0.25, 2.0
    ref, n = 0.0, 0
    for i in range(3):
        for j in range(4):
            if not mask[i, j]:
                continue
            p = 1 / (1 + math.exp(-float(x[i, j])))
            if t[i, j] == 1:
                ref += -a * (1 - p) ** g * math.log(p)
            else:
                ref += -(1 - a) * p ** g * math.log(1 - p)
            n += 1
    got = sigmoid_focal_loss(x, t, mask, alpha=a, gamma=g)
    assert math.isclose(float(got), ref / n, rel_tol=1e-10)
    s = sigmoid_focal_loss(x, t, mask, alpha=a, gamma=g, reduction="sum")
    assert math.isclose(float(s), ref, rel_tol=1e-10)


def test_softmax_focal_against_loop_and_ignore():
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(5, 4, generator=gen, dtype=F64)
    y = torch.tensor([0, 3, -100, 1, 2])
    ref, n = 0.0, 0
    for i in range(5):
        if y[i] == -100:
            continue
        p = torch.softmax(x[i], 0)[y[i]].item()
        ref += -((1 - p) ** 2.0) * math.log(p)
        n += 1
    assert math.isclose(float(softmax_focal_loss(x, y, gamma=2.0)), ref / n, rel_tol=1e-10)
    ce = torch.nn.functional.cross_entropy(x, y, ignore_index=-100)
    assert math.isclose(float(softmax_focal_loss(x, y, gamma=0.0)), float(ce), rel_tol=1e-10)


def test_focal_all_masked_is_zero_with_grad():
    x = torch.randn(3, 2, requires_grad=True)
    for v in (sigmoid_focal_loss(x, torch.zeros(3, 2), torch.zeros(3, 2, dtype=torch.bool)),
              softmax_focal_loss(x, torch.full((3,), -100))):
        assert v.item() == 0.0
        (g,) = torch.autograd.grad(v, x)
        assert torch.isfinite(g).all()


# ------------------------------------------------------------------------------------------
# Detection


def _det_fixture(confident: float = 12.0):
    """Two samples: 3 and 2 gt boxes of K = 3 classes, Dq = 5 queries predicting them."""
    gt = torch.tensor([
        [[5.0, 2.0, 0.3, 4.5, 1.8, 3.0], [-7.0, 1.0, -1.2, 4.0, 1.9, 0.0],
         [12.0, -4.0, 2.5, 0.8, 0.8, 1.2], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]],
        [[3.0, 3.0, 1.0, 5.0, 2.0, 6.0], [20.0, 8.0, -2.0, 1.8, 0.7, 4.0],
         [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]],
    ], dtype=F64)
    types = torch.tensor([[0, 0, 2, -1], [1, 2, -1, -1]])
    mask = types >= 0
    B, Q, K = 2, 5, 3
    logits = torch.full((B, Q, K), -confident, dtype=F64)
    boxes = torch.zeros(B, Q, 7, dtype=F64)
    boxes[..., :2] = 50.0  # unmatched queries sit far away
    assign = {0: [(1, 0), (3, 1), (4, 2)], 1: [(0, 0), (2, 1)]}  # (query, gt)
    for b, pairs in assign.items():
        for q, d in pairs:
            x, y, yaw, length, width, speed = gt[b, d].tolist()
            boxes[b, q] = torch.tensor([x, y, math.cos(yaw), math.sin(yaw), length, width,
                                        speed], dtype=F64)
            logits[b, q, types[b, d]] = confident
    return logits, boxes, gt, types, mask


def test_detection_perfect_is_near_zero_and_shuffled_is_larger():
    logits, boxes, gt, types, mask = _det_fixture()
    out = detection_loss(logits, boxes, gt, types, mask, CFG)
    assert set(out) >= {"det/cls", "det/reg", "det", "det/matched"}
    assert out["det/matched"].item() == 5
    assert out["det"].item() < 1e-6
    shuffled = boxes[:, torch.tensor([4, 0, 1, 2, 3])]  # boxes move, logits stay
    bad = detection_loss(logits, shuffled, gt, types, mask, CFG)
    assert bad["det"].item() > 0.1


def test_detection_invariant_to_query_order():
    logits, boxes, gt, types, mask = _det_fixture(confident=2.0)
    gen = torch.Generator().manual_seed(3)
    boxes = boxes + 0.3 * torch.randn(boxes.shape, generator=gen, dtype=F64)
    logits = logits + torch.randn(logits.shape, generator=gen, dtype=F64)
    a = detection_loss(logits, boxes, gt, types, mask, CFG)
    perm = torch.tensor([3, 1, 4, 0, 2])
    b = detection_loss(logits[:, perm], boxes[:, perm], gt, types, mask, CFG)
    for k in ("det/cls", "det/reg", "det"):
        assert math.isclose(a[k].item(), b[k].item(), rel_tol=1e-9)


def test_detection_value_and_grad_no_targets():
    logits = torch.zeros(1, 3, 2, dtype=F64, requires_grad=True)
    boxes = torch.zeros(1, 3, 7, dtype=F64, requires_grad=True)
    out = detection_loss(logits, boxes, torch.zeros(1, 2, 6, dtype=F64),
                         torch.zeros(1, 2, dtype=torch.long), torch.zeros(1, 2, dtype=torch.bool))
    # every element is a negative: (1 - a) p^2 (-log(1 - p)) at p = 0.5, summed over 6 / 1
    ref = 6 * 0.75 * 0.25 * math.log(2.0)
    assert math.isclose(out["det/cls"].item(), ref, rel_tol=1e-10)
    assert out["det/reg"].item() == 0.0
    out["det"].backward()
    assert torch.isfinite(logits.grad).all() and boxes.grad is not None


# ------------------------------------------------------------------------------------------
# Map


def test_map_loss_accepts_reversed_point_order():
    P = 6
    xs = torch.linspace(0, 10, P, dtype=F64)
    lane_a = torch.stack([xs, 0.5 * xs], -1)
    lane_b = torch.stack([xs, -3.0 + 0.1 * xs ** 1.5], -1)
    gt = torch.stack([lane_a, lane_b])[None]  # (1, 2, P, 2)
    mask = torch.tensor([[True, True]])
    logits = torch.tensor([[-12.0, 12.0, 12.0]], dtype=F64)
    pts = torch.zeros(1, 3, P, 2, dtype=F64)
    pts[0, 0] = 40.0
    pts[0, 1] = lane_b
    pts[0, 2] = lane_a
    fwd = map_loss(logits, pts, gt, mask, CFG)
    assert fwd["map"].item() < 1e-6 and fwd["map/reversed"].item() == 0
    pts_rev = pts.clone()
    pts_rev[0, 1] = lane_b.flip(0)
    rev = map_loss(logits, pts_rev, gt, mask, CFG)
    assert rev["map"].item() < 1e-6 and rev["map/reversed"].item() == 1
    off = pts.clone()
    off[0, 2, :, 1] += 0.32  # 1 cm in scaled units per point: 6 points -> 0.06
    got = map_loss(logits, off, gt, mask, CFG)
    assert math.isclose(got["map/reg"].item(), 6 * 0.01 / 2, rel_tol=1e-9)


# ------------------------------------------------------------------------------------------
# Traffic state, motion, state


def test_traffic_state_loss():
    x = torch.randn(2, 3, 4, dtype=F64)
    y = torch.tensor([[0, -100, 3], [1, 2, -100]])
    out = traffic_state_loss(x, y, CFG)
    assert math.isclose(out["tra"].item(), softmax_focal_loss(x, y, gamma=2.0).item())
    assert out["tra/count"].item() == 4


def test_motion_wta_picks_the_right_mode():
    W = 4
    t = torch.arange(1, W + 1, dtype=F64)
    gt = torch.stack([torch.stack([t, 0 * t], -1), torch.stack([0 * t, -t], -1),
                      torch.zeros(W, 2, dtype=F64)])  # (3, W, 2)
    valid = torch.ones(3, W, dtype=torch.bool)
    valid[1, 2:] = False
    valid[2] = False  # ignored row
    modes = torch.stack([torch.stack([t, 0 * t], -1), torch.stack([0 * t, t], -1),
                         torch.stack([0 * t, -t], -1)])  # (K=3, W, 2): +x, +y, -y
    traj = modes[None].repeat(3, 1, 1, 1) + 0.1  # every coordinate 0.1 off
    traj[1, 0, 2:] = torch.tensor([0.0, -3.0], dtype=F64)  # invalid waypoints: +x mode looks
    traj[1, 0, 3] = torch.tensor([0.0, -4.0], dtype=F64)  # good there, must not matter
    logits = torch.zeros(3, 3, dtype=F64, requires_grad=True)
    out = motion_loss(traj, logits, gt, valid, CFG)
    assert out["mot/count"].item() == 2
    # best modes: row 0 -> 0, row 1 -> 2; L1 per valid waypoint 0.2 everywhere
    assert math.isclose(out["mot/reg"].item(), 0.2, rel_tol=1e-9)
    ref_cls = softmax_focal_loss(logits.detach(), torch.tensor([0, 2, -100]), gamma=2.0)
    assert math.isclose(out["mot/cls"].item(), ref_cls.item(), rel_tol=1e-12)
    out["mot"].backward()
    assert logits.grad[0, 0] < 0 and logits.grad[1, 2] < 0 and (logits.grad[2] == 0).all()


def test_state_loss_ignores_and_matches_manual():
    gen = torch.Generator().manual_seed(4)
    N = 6
    dyn_p = torch.randn(N, 6, generator=gen, dtype=F64)
    dyn_g = torch.randn(N, 6, generator=gen, dtype=F64)
    ms_l = torch.randn(N, 5, generator=gen, dtype=F64)
    ts_l = torch.randn(N, 3, generator=gen, dtype=F64)
    ms_g = torch.tensor([0, 4, -100, 2, 1, 3])
    ts_g = torch.tensor([2, -100, 1, 0, -100, 1])
    valid = torch.tensor([True, True, True, True, False, True])
    dyn_g[4] = float("nan")  # padding may hold anything
    cfg = LossConfig(lambda_dyn=0.5, lambda_ms=2.0, lambda_ts=3.0)
    out = state_loss(dyn_p, dyn_g, ms_l, ms_g, ts_l, ts_g, valid, cfg)
    rows = [0, 1, 2, 3, 5]
    dyn_ref = sum(float((dyn_p[i] - dyn_g[i]).abs().sum()) for i in rows) / len(rows)

    def ce(logits, target, idx):
        terms = [-float(torch.log_softmax(logits[i], 0)[target[i]]) for i in idx
                 if target[i] != -100]
        return sum(terms) / len(terms)

    ms_ref, ts_ref = ce(ms_l, ms_g, rows), ce(ts_l, ts_g, rows)
    assert math.isclose(out["state/dyn"].item(), dyn_ref, rel_tol=1e-10)
    assert math.isclose(out["state/ms"].item(), ms_ref, rel_tol=1e-10)
    assert math.isclose(out["state/ts"].item(), ts_ref, rel_tol=1e-10)
    assert math.isclose(out["state"].item(), 0.5 * dyn_ref + 2 * ms_ref + 3 * ts_ref,
                        rel_tol=1e-10)


def test_state_loss_all_invalid_is_zero_with_grad():
    dyn = torch.randn(2, 3, 6, requires_grad=True)
    ms = torch.randn(2, 3, 4, requires_grad=True)
    out = state_loss(dyn, torch.randn(2, 3, 6), ms, torch.zeros(2, 3, dtype=torch.long),
                     torch.randn(2, 3, 2), torch.zeros(2, 3, dtype=torch.long),
                     torch.zeros(2, 3, dtype=torch.bool))
    assert out["state"].item() == 0.0
    out["state"].backward()
    assert torch.isfinite(dyn.grad).all() and torch.isfinite(ms.grad).all()


def test_pretrain_objective_weights():
    cfg = LossConfig(lambda_det=2.0, lambda_map=0.5)
    terms = {"det": torch.tensor(1.0), "map": torch.tensor(4.0), "det/cls": torch.tensor(9.0)}
    assert pretrain_objective(terms, cfg).item() == 4.0
    with pytest.raises(KeyError):
        pretrain_objective({"det/cls": torch.tensor(1.0)}, cfg)


def test_config_validation():
    with pytest.raises(ValueError):
        LossConfig(lambda_det=-1.0)
    with pytest.raises(ValueError):
        LossConfig(clip_eps=1.5)
    assert LossConfig(clip_eps=0.2).clip_eps == 0.2
