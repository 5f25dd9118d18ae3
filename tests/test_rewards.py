"""Rollout rewards on tiny hand-built rollouts (maple.rewards, maple.descriptors)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from maple.rewards import (
    DESCRIPTOR_NAMES,
    RewardConfig,
    RewardInputs,
    collision_pairs,
    compute_rewards,
)
from maple.scene.types import LightState

T = 4  # rollout steps
R = T + 1  # rollout frames
A = 4  # agent slots: 0 ego, 1-2 reactive, 3 background
NC = 3  # controlled slots
M = 16  # map segments (padded)
P = 5  # points per segment
Q = 9  # route points
DT = 0.5
F32 = torch.float32
K = {name: k for k, name in enumerate(DESCRIPTOR_NAMES)}

Lane = list[dict]


def lane(lane_id: int, y: float, x0: float = -40.0, x1: float = 120.0, piece: float = 40.0,
         half: float | None = 1.75) -> Lane:
    """A straight eastbound lane at ``y`` cut into pieces; ``half=None``: no boundaries."""
    segs = []
    for i in range(round((x1 - x0) / piece)):
        xs = torch.linspace(x0 + i * piece, x0 + (i + 1) * piece, P)
        c = torch.stack([xs, torch.full_like(xs, y)], -1)
        off = torch.tensor([0.0, half or 0.0])
        segs.append(dict(center=c, left=c + off, right=c - off, lane=lane_id,
                         bounds=half is not None))
    return segs


def per_frame(v: float | list[float]) -> list[float]:
    return [float(v)] * R if isinstance(v, (int, float)) else [float(x) for x in v]


def build(xy: dict[int, list[tuple[float, float]]], *, yaw: dict | None = None,
          speed: dict | None = None, valid: dict | None = None,
          size: dict | None = None, planner: tuple[int, ...] = (0, 1, 2),
          lanes: list[Lane] | None = None, lights: dict[int, list[int]] | None = None,
          routes: dict[int, torch.Tensor] | None = None) -> RewardInputs:
    """One rollout (N = 1). ``xy[slot]`` lists the R positions of a slot; slots not given are
    padding. ``yaw``/``speed`` per slot (scalar or per frame, default 0); ``valid`` per slot
    (list of R bools, default all True); ``size`` per slot (default 4 x 2 m); the planner id of
    a controlled slot without positions becomes -1. Default map: one lane at y = 0. Reference
    routes default to a straight eastbound line through the slot's first position."""
    yaw, speed, valid, size = yaw or {}, speed or {}, valid or {}, size or {}
    states = torch.zeros(1, A, R, 5)
    vmask = torch.zeros(1, A, R, dtype=torch.bool)
    box = torch.tensor([4.0, 2.0]).repeat(1, A, 1)
    for slot, pts in xy.items():
        states[0, slot, :, :2] = torch.tensor(pts, dtype=F32)
        states[0, slot, :, 2] = torch.tensor(per_frame(yaw.get(slot, 0.0)))
        states[0, slot, :, 3] = torch.tensor(per_frame(speed.get(slot, 0.0)))
        vmask[0, slot] = torch.tensor(valid.get(slot, [True] * R))
        if slot in size:
            box[0, slot] = torch.tensor(size[slot])
    plan = torch.tensor([p if s in xy else -1 for s, p in enumerate(planner)])[None]
    ref = torch.zeros(1, NC, Q, 2)
    ref_mask = torch.zeros(1, NC, dtype=torch.bool)
    for slot in range(NC):
        if slot in xy:
            x0, y0 = xy[slot][0]
            line = torch.stack([torch.linspace(x0 - 10, x0 + 150, Q), torch.full((Q,), y0)], -1)
            ref[0, slot] = (routes or {}).get(slot, line)
            ref_mask[0, slot] = True
    segs = [s for ln in (lanes if lanes is not None else [lane(0, 0.0)]) for s in ln]
    assert len(segs) <= M
    pts, left, right = (torch.zeros(1, M, P, 2) for _ in range(3))
    bounds, mask = (torch.zeros(1, M, dtype=torch.bool) for _ in range(2))
    lane_id = torch.full((1, M), -1, dtype=torch.int64)
    light = torch.zeros(1, M, R, dtype=torch.int64)
    for m, s in enumerate(segs):
        pts[0, m], left[0, m], right[0, m] = s["center"], s["left"], s["right"]
        bounds[0, m], mask[0, m], lane_id[0, m] = s["bounds"], True, s["lane"]
        light[0, m] = torch.tensor((lights or {}).get(s["lane"], [0] * R))
    return RewardInputs(
        states=states, valid=vmask, size=box, num_controlled=NC, planner=plan, ref_route=ref,
        ref_route_mask=ref_mask, map_points=pts, map_left=left, map_right=right,
        map_has_bounds=bounds, map_mask=mask, map_lane_id=lane_id, map_light=light,
        dt=torch.full((1,), DT),
    ).validate()


def cat(items: list[RewardInputs]) -> RewardInputs:
    """Stack single rollouts along N."""
    out = {}
    for f in dataclasses.fields(RewardInputs):
        vals = [getattr(x, f.name) for x in items]
        out[f.name] = (vals[0] if f.name == "num_controlled" or vals[0] is None
                       else torch.cat(vals))
    return RewardInputs(**out).validate()


def line(x0: float, step: float, y: float = 0.0) -> list[tuple[float, float]]:
    """R positions moving east by ``step`` per frame."""
    return [(x0 + step * d, y) for d in range(R)]


def still(x: float, y: float) -> list[tuple[float, float]]:
    return [(x, y)] * R


FAR = {1: still(0.0, 60.0)}  # a reactive agent far from everything


# ------------------------------------------------------------------------------------------
# Scenes used by several tests


def collision_scene() -> RewardInputs:
    """Ego drives east 5 m per frame into a parked background car at x = 15: overlap at frame 3
    only (centres 0, 5, 10, 15, 20 m vs 15 m, 4 m long boxes)."""
    return build({0: line(0.0, 5.0), **FAR, 3: still(15.0, 0.0)}, speed={0: 10.0})


def red_light_scene(state: LightState) -> RewardInputs:
    """Ego drives east across lane 0's joint at x = -20 (step 1) and its end at x = 0 (step 3);
    lane 1 continues from x = 0. Lane 0's light has ``state`` at every frame."""
    lanes = [lane(0, 0.0, -40.0, 0.0, piece=20.0), lane(1, 0.0, 0.0, 40.0)]
    xs = [-25.0, -15.0, -5.0, 2.0, 8.0]
    return build({0: [(x, 0.0) for x in xs], **FAR}, speed={0: 10.0}, lanes=lanes,
                 lights={0: [int(state)] * R, 1: [int(LightState.RED)] * R})


def behavior_scene(reactive_speed: list[float], third: list[float] | None = None,
                   planner: tuple[int, ...] = (0, 1, 2)) -> RewardInputs:
    """Controlled agents on their own parallel lanes (y = 0, 10, 20) at constant x spacing; the
    ego keeps 10 m/s, reactive agent 1 (and 2) follow the given speeds."""
    lanes = [lane(0, 0.0), lane(1, 10.0), lane(2, 20.0)]
    xy = {0: line(0.0, 5.0, 0.0), 1: line(0.0, 5.0, 10.0)}
    speed = {0: 10.0, 1: reactive_speed}
    if third is not None:
        xy[2], speed[2] = line(0.0, 5.0, 20.0), third
    return build(xy, speed=speed, lanes=lanes, planner=planner)


# ------------------------------------------------------------------------------------------
# Collisions and the global reward


def test_known_collision_flags_steps_and_global_reward():
    inputs = collision_scene()
    terms = compute_rewards(inputs).validate()
    expected = torch.tensor([False, False, False, True, False])
    assert torch.equal(terms.collision[0, 0], expected)
    assert torch.equal(terms.collision[0, 3], expected)  # the background car is flagged too
    assert not terms.collision[0, 1].any()
    assert terms.steps_without_collision.tolist() == [2]
    assert terms.global_.tolist() == [pytest.approx(2 / T - 1.0, abs=1e-6)]
    pairs = collision_pairs(inputs.states, inputs.valid, inputs.size)
    assert pairs.shape == (1, R, A, A)
    assert pairs[0, 3, 0, 3] and pairs[0, 3, 3, 0] and pairs.sum() == 2


def test_collision_of_background_agents_alone_does_not_count():
    terms = compute_rewards(build({0: line(0.0, 5.0), **FAR, 3: still(0.0, 30.0),
                                   2: still(60.0, 60.0)}))
    assert terms.steps_without_collision.tolist() == [T]
    assert terms.global_.tolist() == [pytest.approx(1.0)]
    # two controlled agents colliding with each other both count (frames 1..T)
    terms = compute_rewards(build({0: still(0.0, 0.0), 1: still(1.0, 0.0)}))
    assert terms.steps_without_collision.tolist() == [0]
    assert terms.global_.tolist() == [pytest.approx(0.0 - 2 * T)]


# ------------------------------------------------------------------------------------------
# TTC


@pytest.mark.parametrize("gap, analytic", [(21.0, 0.85), (30.0, 1.3)])
def test_head_on_ttc_and_phi(gap: float, analytic: float):
    """Head-on at 10 m/s each: the fronts (4 m cars) meet after (gap - 4) / 20 s."""
    inputs = build({0: still(0.0, 0.0), 1: still(gap, 0.0)}, yaw={1: math.pi},
                   speed={0: 10.0, 1: 10.0})
    terms = compute_rewards(inputs)
    ttc = terms.ttc[0, 0]
    assert torch.all((ttc - analytic).abs() <= 0.1 + 1e-6)
    assert torch.allclose(terms.ttc[0, 1], ttc)
    assert terms.min_ttc[0, 0].item() == pytest.approx(ttc[1:].min().item())
    phi = terms.ttc_penalty[0, 0]
    assert torch.allclose(phi, (0.95 - ttc[1:]).clamp(min=0.0))
    if analytic < 0.95:
        assert phi[0].item() == pytest.approx(0.05, abs=1e-5)  # TTC 0.9 s at 0.1 s steps
    else:
        assert torch.all(phi == 0)
    assert torch.isinf(terms.ttc[0, 3]).all()  # padding slot


# ------------------------------------------------------------------------------------------
# Vehicle-specific reward


def test_progress_along_straight_route():
    xs, ys = [0.0, 3.0, 7.0, 7.0, 12.0], [0.0, 0.0, 0.0, 0.0, 2.0]
    terms = compute_rewards(build({0: list(zip(xs, ys, strict=True)), **FAR}))
    assert torch.allclose(terms.rc[0, 0], torch.tensor([0.3, 0.4, 0.0, 0.5]), atol=1e-6)
    assert terms.no_progress[0, 0].tolist() == [0.0, 0.0, 1.0, 0.0]
    assert torch.allclose(terms.deviation[0, 0], torch.tensor([0.0, 0.0, 0.0, 0.5]))
    assert torch.allclose(terms.prog_loss[0, 0], torch.tensor([0.0, 0.0, 1.0, 0.5]))
    step = terms.rc[0, 0] - terms.ttc_penalty[0, 0] - terms.prog_loss[0, 0]
    assert torch.allclose(terms.vehicle_step[0, 0], step)
    assert terms.vehicle[0, 0].item() == pytest.approx(1.2 - 1.5, abs=1e-6)
    # the far reactive agent stands still with route ahead: no progress at every step
    assert terms.no_progress[0, 1].tolist() == [1.0] * T


def test_no_progress_not_penalised_at_route_end():
    end = torch.stack([torch.linspace(-8.0, 0.0, Q), torch.zeros(Q)], -1)
    terms = compute_rewards(build({0: still(0.0, 0.0), **FAR}, routes={0: end}))
    assert torch.all(terms.no_progress[0, 0] == 0)
    assert torch.all(terms.rc[0, 0] == 0)


# ------------------------------------------------------------------------------------------
# Descriptor components


def test_red_light_crossing_flagged_and_green_not():
    red = compute_rewards(red_light_scene(LightState.RED))
    green = compute_rewards(red_light_scene(LightState.GREEN))
    light = K["light_compliance"]
    assert red.descriptor[0, 0, light].item() == pytest.approx(1 - 1 / T)  # only the stop line
    assert green.descriptor[0, 0, light].item() == pytest.approx(1.0)
    assert red.descriptor_valid[0, 0, light] and green.descriptor_valid[0, 0, light]
    # driving on past the end of its lane is not a lane change; the road stays drivable
    assert red.descriptor[0, 0, K["lane_change_time"]].item() == pytest.approx(1.0)
    assert red.descriptor[0, 0, K["drivable_compliance"]].item() == pytest.approx(1.0)


def test_lane_change_timing():
    lanes = [lane(0, 0.0), lane(1, 3.5)]
    ys = [0.0, 0.5, 1.2, 2.0, 3.5]
    xy = {0: [(5.0 * d, y) for d, y in enumerate(ys)], 1: line(0.0, 5.0, 3.5)}
    terms = compute_rewards(build(xy, lanes=lanes))
    change = K["lane_change_time"]
    assert terms.descriptor[0, 0, change].item() == pytest.approx(3 / T)
    assert terms.descriptor[0, 1, change].item() == pytest.approx(1.0)
    assert terms.descriptor_valid[0, :2, change].all()
    # lateral offsets 0, 0.5, 1.2, 2.0, 0.0 (on lane 1) from the nearest centerline
    center = K["lane_center_error"]
    expected = (0.5 + 1.2 + 1.5) / R / 2.0  # nearest lane at 2.0 m is lane 1 (1.5 m away)
    assert terms.descriptor[0, 0, center].item() == pytest.approx(expected, abs=1e-5)


def test_drivable_and_direction_compliance():
    lanes = [lane(0, 0.0), lane(1, 20.0, half=None)]
    xy = {0: line(0.0, 5.0, 3.0),  # 3 m left of a 1.75 m half width: off the road
          1: line(0.0, 5.0, 21.5),  # 1.5 m from a lane without bounds: on the road (2 m)
          2: line(60.0, -5.0, 0.0)}  # driving west on an eastbound lane
    terms = compute_rewards(build(xy, lanes=lanes, yaw={2: math.pi}, speed={0: 10.0, 2: 10.0}))
    drivable, direction = K["drivable_compliance"], K["direction_compliance"]
    assert terms.descriptor[0, :, drivable].tolist() == pytest.approx([0.0, 1.0, 1.0])
    assert terms.descriptor[0, :, direction].tolist() == pytest.approx([1.0, 1.0, 0.0])
    assert not terms.descriptor_valid[0, 1, direction]  # agent 1 never moves


def test_descriptor_range_and_acceleration():
    terms = compute_rewards(behavior_scene([10.0, 12.0, 14.0, 16.0, 18.0]))
    g = terms.descriptor[0]
    assert torch.all((g >= 0) & (g <= 1))
    assert g[0, K["mean_accel"]].item() == pytest.approx(0.5)  # 0 m/s^2
    assert g[1, K["mean_accel"]].item() == pytest.approx(1.0)  # 4 m/s^2
    assert g[:2, K["mean_abs_jerk"]].tolist() == [0.0, 0.0]
    assert g[:2, K["min_ttc"]].tolist() == [1.0, 1.0]
    jerky = compute_rewards(behavior_scene([10.0, 12.0, 10.0, 12.0, 10.0])).descriptor[0, 1]
    assert jerky[K["mean_abs_jerk"]].item() == pytest.approx(8.0 / 8.0)  # |+-4 -+4| / 0.5 / 8


# ------------------------------------------------------------------------------------------
# Diversity


def test_identical_planners_give_zero_diversity():
    terms = compute_rewards(behavior_scene([10.0] * R, third=[10.0] * R))
    assert terms.planners_used.tolist() == [3]
    assert terms.diversity.item() == pytest.approx(0.0, abs=1e-6)


def test_two_planners_diversity_matches_hand_computation():
    fast = [10.0, 12.0, 14.0, 16.0, 18.0]  # 4 m/s^2 -> 1.0, ego 0 m/s^2 -> 0.5
    terms = compute_rewards(behavior_scene(fast))
    assert terms.planners_used.tolist() == [2]
    diff = (terms.descriptor[0, 0] - terms.descriptor[0, 1]).abs()
    assert diff.sum().item() == pytest.approx(0.5, abs=1e-6)
    assert terms.diversity.item() == pytest.approx(0.5, abs=1e-6)  # 2 * 0.5 / (2 * 1)
    pool = compute_rewards(behavior_scene(fast), RewardConfig(diversity_norm="pool"))
    assert pool.diversity.item() == pytest.approx(2 * 0.5 / (8 * 7), abs=1e-6)
    # two reactive agents sharing planner 1: its descriptor is their mean (accel 0.75)
    shared = compute_rewards(behavior_scene(fast, third=[10.0] * R, planner=(0, 1, 1)))
    assert shared.planners_used.tolist() == [2]
    assert shared.diversity.item() == pytest.approx(0.25, abs=1e-6)


# ------------------------------------------------------------------------------------------
# Padding, total, batching, metrics


def test_padding_slots_contribute_nothing():
    base = behavior_scene([10.0, 12.0, 14.0, 16.0, 18.0])
    # the same rollout with garbage (masked) states in padding slots 2 and 3, overlapping the ego
    states, size = base.states.clone(), base.size.clone()
    states[0, 2:] = base.states[0, 0]
    states[0, 2:, :, 3] = 25.0
    size[0, 2:] = torch.tensor([50.0, 50.0])
    noisy = dataclasses.replace(base, states=states, size=size).validate()
    a, b = compute_rewards(base), compute_rewards(noisy)
    for name in ("global_", "diversity", "total", "vehicle", "descriptor", "collision", "ttc"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert not b.collision.any()
    assert torch.all(b.vehicle_step[0, 2] == 0) and not b.descriptor_valid[0, 2].any()
    assert not b.controlled[0, 2] and b.planner[0, 2] == -1


def test_total_return_is_the_weighted_sum():
    cfg = RewardConfig(w_global=0.5, w_diversity=2.0, w_vehicle=0.3, w_ego=3.0)
    terms = compute_rewards(collision_scene(), cfg)
    bracket = 3.0 * terms.vehicle[:, 0] + terms.vehicle[:, 1:].sum(-1)
    expected = 0.5 * terms.global_ + 2.0 * terms.diversity + 0.3 * bracket
    assert torch.allclose(terms.total, expected)
    assert torch.allclose(terms.vehicle_total, bracket)
    default = compute_rewards(collision_scene())
    assert torch.allclose(default.total, default.global_ + default.diversity
                          + default.vehicle.sum(-1))


def test_batched_equals_looped():
    scenes = [collision_scene(), red_light_scene(LightState.RED),
              behavior_scene([10.0, 12.0, 14.0, 16.0, 18.0], third=[10.0] * R)]
    batched = compute_rewards(cat(scenes)).validate()
    for n, scene in enumerate(scenes):
        alone = compute_rewards(scene)
        for f in dataclasses.fields(alone):
            x, y = getattr(batched, f.name)[n:n + 1], getattr(alone, f.name)
            assert torch.allclose(x.double(), y.double(), atol=1e-6, equal_nan=True), f.name


def test_metrics_keys_and_validation():
    terms = compute_rewards(cat([collision_scene(), red_light_scene(LightState.GREEN)]))
    metrics = terms.as_metrics()
    for key in ("reward/global", "reward/vehicle", "reward/diversity", "reward/total",
                "rollout/collision_rate", "rollout/min_ttc"):
        assert isinstance(metrics[key], float) and math.isfinite(metrics[key])
    assert metrics["rollout/collision_rate"] == pytest.approx(0.5)
    assert all(f"descriptor/{name}" in metrics for name in DESCRIPTOR_NAMES)
    with pytest.raises(ValueError, match="dt: must be positive"):
        dataclasses.replace(collision_scene(), dt=torch.zeros(1)).validate()
    with pytest.raises(ValueError, match="map_light: shape"):
        dataclasses.replace(collision_scene(), map_light=torch.zeros(1, M, T)).validate()
    with pytest.raises(ValueError, match="rc_norm"):
        RewardConfig(rc_norm=0.0)


def test_no_grad_and_grad_modes():
    inputs = collision_scene()
    states = inputs.states.clone().requires_grad_(True)
    terms = compute_rewards(dataclasses.replace(inputs, states=states))
    terms.total.sum().backward()  # differentiable wherever the terms are
    assert states.grad is not None and torch.isfinite(states.grad).all()
    with torch.no_grad():
        assert not compute_rewards(inputs).total.requires_grad


def test_contacts_in_one_pass_equal_collisions_and_ttc():
    from maple.rewards import agent_collisions, agent_contacts, agent_ttc

    g = torch.Generator().manual_seed(5)
    N, A, R = 3, 7, 4
    states = torch.randn(N, A, R, 5, generator=g) * torch.tensor([6.0, 6.0, 3.0, 5.0, 1.0])
    valid = torch.rand(N, A, R, generator=g) > 0.2
    size = torch.rand(N, A, 2, generator=g) * 3 + 1
    hit, ttc = agent_contacts(states, valid, size, horizon=3.0, step=0.1)
    assert torch.equal(hit, agent_collisions(states, valid, size))
    assert torch.equal(ttc, agent_ttc(states, valid, size, horizon=3.0, step=0.1))
    assert hit.any() and torch.isfinite(ttc).any() and (ttc > 0).any()


# ------------------------------------------------------------------------------------------
# What the driving score prices: collision > wait, excused waits, red lights, stop signs

PAPER = RewardConfig()  # the defaults: the paper's form, no ego-only terms
# the departure (README "Departures"): ego costs priced like the driving score prices them
DS = RewardConfig(ego_collision_cost=20.0, red_light_cost=10.0, stop_sign_cost=5.0,
                  excuse_waiting=True)


def test_the_default_reward_is_the_papers_form():
    assert (PAPER.ego_collision_cost, PAPER.red_light_cost, PAPER.stop_sign_cost) == (0, 0, 0)
    assert not PAPER.excuse_waiting


def test_a_collision_costs_more_than_any_wait():
    """A hand-built pair of rollouts: the ego waits T steps on a free road (no progress at
    every step) or drives on at 10 m/s into a parked car. The driving score prices the crash
    (x 0.6) and not the wait; so does the ego's reward with the DS-priced terms, but not the
    paper's form."""
    wait = build({0: still(0.0, 0.0), **FAR})
    crash = collision_scene()
    both = cat([wait, crash])
    new = compute_rewards(both, DS)
    assert new.no_progress[0, 0].tolist() == [1.0] * T  # the wait is not excused
    assert new.ego_penalty.tolist() == [0.0, 20.0]
    assert new.ego_total[0] > new.ego_total[1]
    assert new.vehicle[0, 0] > new.vehicle[1, 0]
    old = compute_rewards(both, PAPER)
    assert old.ego_total[0] < old.ego_total[1]  # the paper's weights prefer the crash


def test_waiting_behind_a_leader_or_at_a_red_light_is_not_penalised():
    behind = build({0: still(0.0, 0.0), 1: still(9.0, 0.0)})  # a stopped car 9 m ahead
    terms = compute_rewards(behind, DS)
    assert terms.held[0, 0].all() and terms.no_progress[0, 0].tolist() == [0.0] * T
    assert terms.no_progress[0, 1].tolist() == [1.0] * T  # nothing ahead of the car
    assert compute_rewards(behind, PAPER).no_progress[0, 0].tolist() == [1.0] * T
    far = build({0: still(0.0, 0.0), 1: still(40.0, 0.0)})  # beyond stopping distance
    assert compute_rewards(far, DS).no_progress[0, 0].tolist() == [1.0] * T
    # standing 4 m before a red light's stop line (lane 0 ends at x = 0)
    lanes = [lane(0, 0.0, -40.0, 0.0, piece=20.0), lane(1, 0.0, 0.0, 40.0)]
    for state, held in ((LightState.RED, True), (LightState.GREEN, False)):
        inp = build({0: still(-6.0, 0.0), **FAR}, lanes=lanes,
                    lights={0: [int(state)] * R, 1: [0] * R})
        t = compute_rewards(inp, DS)
        assert bool(t.held[0, 0].all()) is held
        assert t.no_progress[0, 0].tolist() == ([0.0] if held else [1.0]) * T


def test_red_light_and_stop_sign_costs():
    red = compute_rewards(red_light_scene(LightState.RED), DS)
    assert red.ego_penalty.tolist() == [10.0]
    assert compute_rewards(red_light_scene(LightState.GREEN), DS).ego_penalty.tolist() == [0.0]
    # the same drive over a stop-sign line: 5 when it never stopped, 0 after a stop
    base = red_light_scene(LightState.GREEN)
    sign = torch.zeros_like(base.map_mask)
    sign[0, :2] = True  # lane 0's two pieces end at a stop sign (the last one counts)
    inp = dataclasses.replace(base, map_stop_sign=sign).validate()
    assert compute_rewards(inp, DS).ego_penalty.tolist() == [5.0]
    xs = [-25.0, -15.0, -5.0, -5.0, 8.0]  # stands at x = -5 (frames 2-3), then crosses
    stopped = dataclasses.replace(inp, states=inp.states.clone())
    stopped.states[0, 0, :, 0] = torch.tensor(xs)
    stopped.states[0, 0, :, 3] = torch.tensor([10.0, 10.0, 0.0, 0.0, 10.0])
    assert compute_rewards(stopped, DS).ego_penalty.tolist() == [0.0]


def test_being_hit_from_behind_is_not_the_egos_collision():
    # a car runs into the standing ego from behind at frame 2 (and stays on it)
    rear = build({0: still(0.0, 0.0), 1: [(-12.0, 0.0), (-6.0, 0.0), (-3.0, 0.0), (-3.0, 0.0),
                                          (-3.0, 0.0)]}, speed={1: 6.0})
    t = compute_rewards(rear, DS)
    assert t.collision[0, 0, 2] and t.ego_penalty.tolist() == [0.0]
    assert compute_rewards(rear, dataclasses.replace(DS, ego_collision_at_fault=False)
                           ).ego_penalty.tolist() == [20.0]
    # the ego running into a car ahead is its collision
    assert compute_rewards(collision_scene(), DS).ego_penalty.tolist() == [20.0]
