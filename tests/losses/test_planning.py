"""Planning loss terms against hand-placed scenes and torch.distributions (maple.losses)."""

from __future__ import annotations

import math

import torch
from torch.distributions import Normal, kl_divergence

from maple.losses import (
    LossConfig,
    boundary_loss,
    collision_hinge,
    gaussian_kl,
    motion_heading,
    planning_loss,
)

F64 = torch.float64
CFG = LossConfig()


def test_gaussian_kl_against_torch():
    gen = torch.Generator().manual_seed(0)
    mu_q, ls_q, mu_p, ls_p = (torch.randn(4, 3, 5, generator=gen, dtype=F64) for _ in range(4))
    ref = kl_divergence(Normal(mu_q, ls_q.exp()), Normal(mu_p, ls_p.exp())).sum(-1)
    got = gaussian_kl(mu_q, ls_q, mu_p, ls_p)
    assert got.shape == (4, 3)
    torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-12)
    assert gaussian_kl(mu_q, ls_q, mu_q, ls_q).abs().max() < 1e-12


def _straight(W: int = 4, heading: float = 0.0) -> torch.Tensor:
    s = torch.arange(1, W + 1, dtype=F64)
    return torch.stack([s * math.cos(heading), s * math.sin(heading)], -1)[None]  # (1, W, 2)


def test_motion_heading_fills_stationary_steps():
    traj = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [0.0, 1.0]]], dtype=F64)
    h = motion_heading(traj)
    torch.testing.assert_close(h, torch.full((1, 4), math.pi / 2, dtype=F64))
    assert (motion_heading(torch.zeros(2, 3, 2)) == 0).all()
    start = torch.tensor([[-1.0, 0.0]], dtype=F64)
    assert motion_heading(traj, start)[0, 0].item() == 0.0


def test_collision_hinge_zero_when_far():
    traj = _straight()
    others = torch.tensor([[[[1.0, 10.0], [2.0, 10.0], [3.0, 10.0], [4.0, 10.0]],
                            [[30.0, 0.0], [31.0, 0.0], [32.0, 0.0], [33.0, 0.0]]]], dtype=F64)
    valid = torch.ones(1, 2, 4, dtype=torch.bool)
    assert collision_hinge(traj, others, valid, CFG).item() == 0.0
    # laterally just outside 1.5 m, longitudinally on top: still zero
    beside = traj[:, None] + torch.tensor([0.5, 1.6], dtype=F64)
    assert collision_hinge(traj, beside, torch.ones(1, 1, 4, dtype=torch.bool)).item() == 0.0


def test_collision_hinge_agent_one_metre_ahead():
    for heading in (0.0, 0.7, -2.0):
        traj = _straight(4, heading).requires_grad_(True)
        fwd = torch.tensor([math.cos(heading), math.sin(heading)], dtype=F64)
        left = torch.tensor([-math.sin(heading), math.cos(heading)], dtype=F64)
        others = torch.full((1, 2, 4, 2), 100.0, dtype=F64)
        others[0, 0, 2] = traj[0, 2].detach() + 1.0 * fwd + 0.4 * left  # 1 m ahead, 0.4 m left
        others[0, 1, 2] = traj[0, 2].detach() + 2.5 * fwd  # farther one: not the nearest
        valid = torch.ones(1, 2, 4, dtype=torch.bool)
        c = collision_hinge(traj, others, valid, CFG)
        # waypoint 2 pays 3.0 - 1.0 = 2.0; mean over 4 waypoints
        assert math.isclose(c.item(), 2.0 / 4, rel_tol=1e-9)
        c.sum().backward()
        # moving that waypoint forward (toward the agent) raises the loss by 1/4 per metre
        g = traj.grad[0, 2]
        assert math.isclose(float(g @ fwd), 0.25, rel_tol=1e-9)
        assert abs(float(g @ left)) < 1e-12
        valid[0, 0, 2] = False
        c2 = collision_hinge(traj, others, valid, CFG)
        assert math.isclose(c2.item(), 0.5 / 4, rel_tol=1e-9)


def test_collision_hinge_respects_traj_valid_and_yaw():
    traj = _straight()
    others = traj[:, None] + torch.tensor([0.0, 1.0], dtype=F64)  # 1 m to the left
    valid = torch.ones(1, 1, 4, dtype=torch.bool)
    # heading +x: lateral 1 m < 1.5, longitudinal 0 -> 3.0 at every waypoint
    assert math.isclose(collision_hinge(traj, others, valid).item(), 3.0)
    # told the heading is +y: now 1 m ahead, 0 lateral -> 2.0
    yaw = torch.full((1, 4), math.pi / 2, dtype=F64)
    assert math.isclose(collision_hinge(traj, others, valid, yaw=yaw).item(), 2.0, rel_tol=1e-9)
    tv = torch.tensor([[True, False, False, False]])
    assert math.isclose(collision_hinge(traj, others, valid, traj_valid=tv).item(), 3.0)


def test_boundary_loss_exact():
    traj = torch.tensor([[[2.0, 0.3], [4.0, 5.0]]], dtype=F64, requires_grad=True)
    boundary = torch.tensor([[[[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0]],
                              [[0.0, 0.5], [0.0, 0.5], [0.0, 0.5]]]], dtype=F64)
    mask = torch.tensor([[True, False]])  # the second (a point 0.2 m away) is padding
    v = boundary_loss(traj, boundary, mask, CFG)
    assert math.isclose(v.item(), 0.7 / 2, rel_tol=1e-9)
    v.sum().backward()
    torch.testing.assert_close(traj.grad[0, 0], torch.tensor([0.0, -0.5], dtype=F64))
    tv = torch.tensor([[True, False]])
    assert math.isclose(boundary_loss(traj, boundary, mask, traj_valid=tv).item(), 0.7,
                        rel_tol=1e-9)
    none = boundary_loss(traj, boundary, torch.zeros(1, 2, dtype=torch.bool))
    assert none.item() == 0.0


def _plan_inputs(N=3, W=4, Z=2, seed=0):
    gen = torch.Generator().manual_seed(seed)
    pred = torch.randn(N, W, 2, generator=gen, dtype=F64, requires_grad=True)
    gt = torch.randn(N, W, 2, generator=gen, dtype=F64)
    lat = [torch.randn(N, Z, generator=gen, dtype=F64, requires_grad=True) for _ in range(4)]
    return pred, gt, lat


def test_planning_loss_value():
    pred, gt, (mq, lq, mp, lp) = _plan_inputs()
    gt_valid = torch.tensor([[True, True, False, True], [True] * 4, [False] * 4])
    rows = torch.tensor([True, True, False])
    gt[0, 2] = float("nan")
    others = torch.full((3, 1, 4, 2), 100.0, dtype=F64)
    others[1, 0, 0] = pred[1, 0].detach() + torch.tensor([0.0, 0.5], dtype=F64)
    out = planning_loss(pred, gt, gt_valid, mq, lq, mp, lp, rows, others,
                        torch.ones(3, 1, 4, dtype=torch.bool), cfg=CFG)
    kl_ref = float(gaussian_kl(mq, lq, mp, lp)[:2].mean().detach())
    se = ((pred - gt) ** 2).sum(-1).detach()
    mse_ref = (float(se[0, [0, 1, 3]].mean()) + float(se[1].mean())) / 2
    col_rows = collision_hinge(pred, others, torch.ones(3, 1, 4, dtype=torch.bool))
    col_ref = float(col_rows[:2].mean().detach())
    assert col_ref > 0
    assert math.isclose(out["plan/kl"].item(), kl_ref, rel_tol=1e-10)
    assert math.isclose(out["plan/mse"].item(), mse_ref, rel_tol=1e-10)
    assert math.isclose(out["plan/col"].item(), col_ref, rel_tol=1e-10)
    assert out["plan/bd"].item() == 0.0
    total = 1.0 * kl_ref + 0.25 * mse_ref + 1.0 * col_ref
    assert math.isclose(out["plan"].item(), total, rel_tol=1e-10)
    out["plan"].backward()
    assert torch.isfinite(pred.grad).all() and (pred.grad[2] == 0).all()
    l1 = planning_loss(pred, gt, gt_valid, None, None, None, None, rows, cfg=LossConfig(
        plan_reg="l1"))
    ae = (pred - gt).abs().sum(-1).detach()
    l1_ref = (float(ae[0, [0, 1, 3]].mean()) + float(ae[1].mean())) / 2
    assert math.isclose(l1["plan/mse"].item(), l1_ref, rel_tol=1e-10)


def test_planning_loss_all_false_mask_is_finite_with_grad():
    pred, gt, (mq, lq, mp, lp) = _plan_inputs()
    gt[:] = float("nan")
    boundaries = torch.zeros(3, 2, 3, 2, dtype=F64)
    boundaries[..., 0] = torch.tensor([0.0, 1.0, 2.0], dtype=F64)
    out = planning_loss(pred, gt, torch.zeros(3, 4, dtype=torch.bool), mq, lq, mp, lp,
                        torch.zeros(3, dtype=torch.bool), torch.zeros(3, 2, 4, 2, dtype=F64),
                        torch.ones(3, 2, 4, dtype=torch.bool), boundaries,
                        torch.ones(3, 2, dtype=torch.bool))
    for k in ("plan/kl", "plan/mse", "plan/col", "plan/bd", "plan"):
        assert torch.isfinite(out[k]) and out[k].item() == 0.0
    out["plan"].backward()
    for t in (pred, mq, lq, mp, lp):
        assert t.grad is not None and torch.isfinite(t.grad).all()
