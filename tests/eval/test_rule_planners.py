"""The baseline ladder's rule-based planners (idm, pdm, log) on hand-built scenes."""

from __future__ import annotations

import numpy as np
import pytest

from maple.eval.observation import Policy
from maple.eval.rule_planners import IdmPolicy, LogPolicy, PdmPolicy
from maple.eval.runner import POLICIES, PolicySpec
from maple.eval.sim import SimConfig, run_route
from maple.scene.types import AgentType, LightState
from tests.eval.test_sim import lane, light, make_scene

FULL = SimConfig(route_end="full")


@pytest.mark.parametrize("policy", [IdmPolicy, PdmPolicy])
def test_brakes_for_a_stopped_leader(policy):
    # a car standing on the ego's lane 60 m ahead: stop behind it, no collision
    sc = make_scene(others=[(60.0, 0.0, 0.0, AgentType.CAR)])
    r = run_route(sc, policy(), config=FULL, max_steps=150)
    assert not r.events, r.events
    gap = 60.0 - r.x - 4.5  # bumper to bumper
    assert r.speed[-1] < 0.2 and 0.5 < gap[-1] < 8.0
    assert gap.min() > 0.5


@pytest.mark.parametrize("policy", [IdmPolicy, PdmPolicy])
def test_stops_at_a_red_light_and_goes_on_green(policy):
    S = 151
    red = light(LightState.RED, S)  # lane 0's end at x = 40
    r = run_route(make_scene(lights=[red]), policy(), config=FULL)
    assert not r.events and r.speed[-1] < 0.1
    front = r.x + 4.5 / 2
    assert 35.0 < front[-1] < 40.0  # before the line
    states = np.full(S, int(LightState.RED), np.int8)
    states[110:] = int(LightState.GREEN)
    red.states = states
    r = run_route(make_scene(lights=[red]), policy(), config=FULL)
    assert not r.events and r.x.max() + 2.25 > 45.0  # through once it turned green
    assert r.speed[:110].min() < 0.1  # and stood before


@pytest.mark.parametrize("policy", [IdmPolicy, PdmPolicy])
def test_stops_at_a_stop_sign_then_goes(policy):
    from maple.scene.types import StopSign

    sign = StopSign(id=3, position=np.array([40.0, -3.0]), lane_ids=[0])
    r = run_route(make_scene(signs=[sign]), policy(), config=FULL)
    assert r.events == [] and r.x.max() > 50.0
    front = r.x + 2.25
    assert r.speed[(front > 32.0) & (front < 40.0)].min() < 0.1


def _two_lanes(obstacle_y: float):
    """Two lanes of the same direction (y = 0 the ego's, y = 3.5 to its left), a parked car on
    the ego's lane 50 m ahead at ``obstacle_y``."""
    lanes = [lane(0, [[-60.0, 0.0], [300.0, 0.0]], left_neighbor=1),
             lane(1, [[-60.0, 3.5], [300.0, 3.5]], right_neighbor=0)]
    sc = make_scene(others=[(50.0, obstacle_y, 0.0, AgentType.STATIC)], lanes=lanes)
    return sc.replace(route_lanes=[0])


def test_pdm_passes_a_parked_car_on_the_offset_proposal():
    sc = _two_lanes(-1.6)  # half in the lane: offset 0 hits it, +1 m clears it
    pdm = PdmPolicy()
    r = run_route(sc, pdm, config=FULL, max_steps=100)
    assert not r.events, r.events
    assert r.x.max() > 60.0  # past it
    passing = (r.x > 40.0) & (r.x < 55.0)
    assert r.y[passing].min() > 0.3  # moved left to pass (the car reaches y = -0.6)
    idm = run_route(sc, IdmPolicy(), config=FULL, max_steps=100)
    assert not idm.events and idm.x.max() < 50.0 - 2.25 - 2.25  # the lane follower waits


def test_pdm_scores_the_obstacle_proposals():
    from maple.eval.sim import Observation

    sc = _two_lanes(-1.6)
    pdm = PdmPolicy()
    pdm.reset(sc)
    ag = sc.agents
    k = 0
    obs = Observation(step=k, time=0.0, scene=sc, states=ag.states[:, k].copy(),
                      valid=ag.valid[:, k].copy(), history=ag.states[:, :1].copy(),
                      history_valid=ag.valid[:, :1].copy(), ego_index=0, route=sc.route,
                      command=4, light_states=np.zeros(0, np.int8),
                      command_history=np.full(1, 4, np.int8))
    pdm.plan(obs)
    p = pdm.last
    best = int(np.argmax(p.score))
    assert p.offset[best] == 1.0 and p.fraction[best] == 1.0
    centre_fast = int(np.flatnonzero((p.offset == 0.0) & (p.fraction == 1.0))[0])
    # the centre proposals brake for the car (IDM) and stay collision free; they progress less
    assert p.parts["collision"][centre_fast] == 1.0
    assert p.parts["progress"][centre_fast] < p.parts["progress"][best]
    # every proposal on the road: the map's two lanes hold the offsets
    assert p.parts["drivable"].all()


def test_log_policy_replays_the_log():
    sc = make_scene(others=[(30.0, 3.5, 8.0, AgentType.CAR)])
    r = run_route(sc, LogPolicy(), config=FULL, max_steps=60)
    np.testing.assert_allclose(r.x[15:60], sc.agents.states[0, 15:60, 0], atol=0.3)
    assert not r.events


def test_ladder_in_the_runner():
    assert set(POLICIES) >= {"cv", "idm", "pdm", "expert", "log"}
    for kind in ("idm", "pdm", "log"):
        pol = PolicySpec(kind).check().build()
        assert isinstance(pol, Policy)
