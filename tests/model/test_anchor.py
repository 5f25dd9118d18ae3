"""The ego's route-following anchor (maple.model.anchor) and what an untrained decoder drives
on each anchor."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from maple.geometry import project_to_polyline
from maple.model.anchor import route_anchor, route_profile
from maple.rollout import rollout
from tests.model.conftest import TINY_MODEL, tiny_model

TIMES = torch.arange(1, 7, dtype=torch.float32)[None] * 0.5  # 6 waypoints at 2 Hz


def _straight(n: int = 64, spacing: float = 3.0, y: float = 0.0) -> torch.Tensor:
    x = torch.arange(n, dtype=torch.float32) * spacing
    return torch.stack([x, torch.full_like(x, y)], -1)[None]


def _anchor(route, limit, pose, v, **kw):
    prof = route_profile(route, torch.full(route.shape[:2], float(limit)), lateral_accel=2.0,
                         decel=2.0)
    args = dict(accel=1.5, decel=2.0, lateral_s=3.0) | kw
    return route_anchor(prof, torch.tensor([pose], dtype=torch.float32),
                        torch.tensor([float(v)]), TIMES, **args)[0]


def test_at_the_limit_it_keeps_the_limit_along_the_route():
    a = _anchor(_straight(), 10.0, (0.0, 0.0, 0.0), 10.0)
    torch.testing.assert_close(a[:, 0], 10.0 * TIMES[0], atol=1e-4, rtol=0)
    assert a[:, 1].abs().max() < 1e-5


def test_from_rest_it_moves_off_and_above_the_limit_it_slows():
    a = _anchor(_straight(), 10.0, (0.0, 0.0, 0.0), 0.0)
    # accelerating at 1.5 m/s^2 from rest: s = 0.75 t^2 (the speed stays below the limit)
    torch.testing.assert_close(a[:, 0], 0.75 * TIMES[0] ** 2, atol=1e-4, rtol=0)
    fast = _anchor(_straight(), 10.0, (0.0, 0.0, 0.0), 16.0)
    steps = torch.diff(torch.cat([torch.zeros(1), fast[:, 0]]))
    assert (torch.diff(steps) < 0).all() and steps[-1] / 0.5 >= 10.0 - 1e-4


def test_a_lateral_offset_fades_back_onto_the_route():
    a = _anchor(_straight(), 10.0, (0.0, 1.0, 0.0), 10.0)
    lat = a[:, 1]
    assert (torch.diff(lat) < 0).all() and lat[0] < 1.0 and lat[-1] < 1e-4


def test_on_a_curve_it_follows_the_route_and_slows_for_it():
    r = 20.0  # a left turn of radius 20 m: sqrt(2 / (1 / 20)) = 6.3 m/s allowed
    th = torch.linspace(0.0, math.pi, 64)
    arc = torch.stack([r * torch.sin(th), r * (1 - torch.cos(th))], -1)[None]
    a = _anchor(arc, 13.9, (0.0, 0.0, 0.0), 6.0)
    d = project_to_polyline(a, arc[0]).distance
    assert d.max() < 0.05  # on the route
    step = torch.diff(torch.cat([torch.zeros(1, 2), a]), dim=0).norm(dim=-1) / 0.5
    assert step.max() < math.sqrt(2.0 * r) + 0.2


def test_beyond_the_route_end_it_goes_straight_on():
    a = _anchor(_straight(n=4, spacing=2.0), 10.0, (0.0, 0.0, 0.0), 10.0)
    torch.testing.assert_close(a[:, 0], 10.0 * TIMES[0], atol=1e-3, rtol=0)


@pytest.mark.parametrize("anchor", ["route", "cv"])
def test_an_untrained_decoder_drives_its_anchor(tiny_batch, anchor):
    """The output layer starts at 1 % of its init: the plan is (nearly) the anchor. On the
    route anchor the ego's plan follows its input route; on constant velocity it goes straight
    on at its current speed."""
    cfg = dataclasses.replace(TINY_MODEL, ego_anchor=anchor)
    model = tiny_model(cfg).eval()
    with torch.no_grad():
        tr = rollout(model, tiny_batch, horizon=0, policy="greedy", rewards=False, aux=False)
    plan = tr.plans[:, 0, 0]  # (B, W, 2): the ego at frame 0, ego frame
    W = plan.shape[1]
    times = (torch.arange(1, W + 1) * 0.5)[None].float()
    v = tiny_batch.perceived[:, 0, 4]
    if anchor == "cv":
        x = v[:, None] * times
        cv = torch.stack([x, torch.zeros_like(x)], -1)
        assert (plan - cv).norm(dim=-1).max() < 0.5
    else:
        prof = route_profile(tiny_batch.ref_route[:, 0], tiny_batch.route_speed_limit,
                             lateral_accel=cfg.anchor_lateral_accel, decel=cfg.anchor_decel)
        pose = torch.zeros(tiny_batch.batch_size, 3)
        want = route_anchor(prof, pose, v, times.expand(len(v), -1), accel=cfg.anchor_accel,
                            decel=cfg.anchor_decel, lateral_s=cfg.anchor_lateral_s)
        assert (plan - want).norm(dim=-1).max() < 0.5
