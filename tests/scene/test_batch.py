"""Several scenes stepped through the expert at once: stacked worlds and agent groups."""

from __future__ import annotations

import numpy as np
import pytest

from maple.scene import roads
from maple.scene.expert import agent_poses, expert_step, init_state, make_params
from maple.scene.expert_state import concat_params, concat_states, groups_of, state_view
from maple.scene.stack import stack_worlds
from maple.scene.types import AgentType, Behavior
from maple.scene.world import build_world

CAR = int(AgentType.CAR)


def _junction_case():
    """A left turner meeting oncoming traffic at an unsignalised junction (conflicts)."""
    lay = roads.junction("ENWS", 1, 1, "none")
    w = build_world(lay.map)
    r_left = w.routes_through([lay.handles["in_W0"][0], lay.handles["turn_WN"][0]])[0]
    r_opp = w.routes_through([lay.handles["in_E0"][0], lay.handles["turn_EW"][0]])[0]
    st = init_state([r_left, r_opp, r_opp], [30.0, 25.0, 5.0], [9.0, 10.0, 10.0])
    rng = np.random.default_rng(1)
    P = make_params(rng, [CAR] * 3, [int(Behavior.RULE_COMPLIANT)] * 3, [4.6] * 3, [1.9] * 3)
    return w, st, P


def _highway_case(goal_lane: int):
    """Cars on a 3-lane highway, the first heading for the sink of lane ``goal_lane``."""
    lay = roads.highway(3)
    w = build_world(lay.map)
    r = [w.routes_through([lay.handles[f"main{k}"][0]])[0] for k in range(3)]
    goal = int(w.route_goal[r[goal_lane]])
    st = init_state([r[0], r[0], r[1], r[2]], [60.0, 90.0, 75.0, 40.0],
                    [22.0, 15.0, 20.0, 24.0])
    rng = np.random.default_rng(2)
    P = make_params(rng, [CAR] * 4, [int(Behavior.AGGRESSIVE)] * 4, [4.6] * 4, [1.9] * 4,
                    goal=[goal, -1, -1, -1])
    return w, st, P


def _run(w, st, P, steps):
    out = [agent_poses(w, st, P)]
    for k in range(steps):
        st = expert_step(w, st, P, k)
        out.append(agent_poses(w, st, P))
    return st, np.stack(out, axis=1)


def test_groups_layout():
    g = groups_of(np.array([0, 0, 0, 2, 2, 5]))
    assert g.width == 3
    assert g.start.tolist() == [0, 0, 0, 3, 3, 5]
    assert g.diag.tolist() == [0, 1, 2, 0, 1, 0]
    assert g.colvalid.sum(1).tolist() == [3, 3, 3, 2, 2, 1]
    assert g.take(np.arange(6) * 10)[3, :2].tolist() == [30, 40]  # column 2: padding
    assert g.mask(np.ones((6, 3), bool))[3].tolist() == [True, True, False]
    one = groups_of(np.zeros(4, np.int64))
    assert one.cols is None and one.width == 4


@pytest.mark.parametrize("order", [(0, 1, 2), (2, 0, 1)])
def test_stacked_scenes_step_exactly_as_alone(order):
    """Three scenes on different maps, the same places in their own frames: stepped together
    on a stacked world, every agent follows exactly its trajectory alone (no agent sees another
    scene's, lane changes towards a goal map to the right routes)."""
    cases = [_junction_case(), _highway_case(2), _highway_case(0)]
    cases = [cases[i] for i in order]
    steps = 80
    alone = [_run(w, st, P, steps) for w, st, P in cases]
    sw = stack_worlds([w for w, _, _ in cases])
    P = concat_params([P for _, _, P in cases], list(sw.goal_base))
    st = concat_states([st for _, st, _ in cases], list(sw.route_base))
    st_all, poses = _run(sw, st, P, steps)
    lo = 0
    for k, ((_, st0, _), (st_k, poses_k)) in enumerate(zip(cases, alone, strict=True)):
        hi = lo + len(st0.s)
        assert np.array_equal(poses[lo:hi], poses_k)
        assert np.array_equal(st_all.route[lo:hi] - sw.route_base[k], st_k.route)
        lo = hi
    # something happened: lane changes on the highways, a give-way at the junction
    assert any((st_k.route != st0.route).any() for (_, st0, _), (st_k, _) in
               zip(cases, alone, strict=True))


def test_lc_target_of_stack_matches_parts():
    lay2, lay3 = roads.highway(2), roads.highway(3)
    w2, w3 = build_world(lay2.map), build_world(lay3.map)
    sw = stack_worlds([w2, w3])
    for k, w in enumerate((w2, w3)):
        rb, lb, gb = sw.route_base[k], sw.lane_base[k], sw.goal_base[k]
        R, NL, _, G1 = w.lc_route.shape
        r, lane, side, goal = np.meshgrid(np.arange(R), np.arange(NL), [0, 1],
                                          np.arange(-1, G1 - 1), indexing="ij")
        ref = w.lc_target(r, lane, side, goal)
        got = sw.lc_target(r + rb, lane + lb, side, np.where(goal >= 0, goal + gb, -1))
        assert np.array_equal(got, np.where(ref >= 0, ref + rb, -1))
        assert (ref >= 0).any()


def test_state_view_writes_through():
    w, st, P = _highway_case(1)
    both = concat_states([st, st.copy()], [0, 0])
    view = state_view(both, 4, 8)
    view.s[1] = 123.0
    view.active[2] = False
    assert both.s[5] == 123.0 and not both.active[6]
    assert view._packed().base is not None  # still a view after the check of its buffer
    view.s[0] = 7.0
    assert both.s[4] == 7.0
    assert both.copy().s[4] == 7.0 and both._packed()[0, 4] == 7.0
