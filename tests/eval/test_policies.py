"""MaplePolicy: the model as a simulator policy (tiny models, generated scenes)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from maple.data.dataset import collate
from maple.eval.policies import MaplePolicy, resample_plan, scene_until
from maple.eval.sim import Observation, Policy, SimConfig, SimResult, run_route
from maple.scene.generator import generate_scene
from maple.scene.types import Scene
from tests.model.conftest import TINY_DATA, tiny_model


@pytest.fixture(scope="module")
def scene() -> Scene:
    return generate_scene("HighwayCutIn", 0)


@pytest.fixture(scope="module")
def policy() -> MaplePolicy:
    return MaplePolicy(tiny_model().eval(), TINY_DATA)


def logged_obs(scene: Scene, step: int, waypoint_dt: float = 0.5, num: int = 6) -> Observation:
    """An observation at ``step`` whose simulated history is the log up to it."""
    ag, n = scene.agents, step + 1
    return Observation(
        step=step, time=step * 0.1, scene=scene, states=ag.states[:, step].copy(),
        valid=ag.valid[:, step].copy(), history=ag.states[:, :n].copy(),
        history_valid=ag.valid[:, :n].copy(), ego_index=scene.ego_index, route=scene.route,
        command=int(scene.commands[step]),
        light_states=np.array([tl.states[step] for tl in scene.map.traffic_lights], np.int8),
        command_history=scene.commands[:n].copy(), waypoint_dt=waypoint_dt, num_waypoints=num)


def with_other_future(scene: Scene, step: int) -> Scene:
    """``scene`` with every agent's states, validity, lights and commands after ``step``
    changed (a different logged future, same past)."""
    ag = scene.agents
    states, valid = ag.states.copy(), ag.valid.copy()
    rng = np.random.default_rng(1)
    states[:, step + 1:, :2] += rng.normal(0, 5.0, states[:, step + 1:, :2].shape)
    states[:, step + 1:, 3] *= 0.3
    others = np.arange(ag.num_agents) != scene.ego_index
    valid[others, step + 1:] = ~valid[others, step + 1:]
    lights = [dataclasses.replace(tl, states=np.concatenate(
        [tl.states[:step + 1], np.ones(len(tl.states) - step - 1, tl.states.dtype)]))
        for tl in scene.map.traffic_lights]
    commands = scene.commands.copy()
    commands[step + 1:] = 2
    m = dataclasses.replace(scene.map, traffic_lights=lights)
    return scene.replace(agents=dataclasses.replace(ag, states=states, valid=valid), map=m,
                         commands=commands)


def test_is_a_policy(policy):
    assert isinstance(policy, Policy)
    assert policy.model_waypoint_dt == pytest.approx(0.5)


@pytest.mark.parametrize("step", [0, 3, 40])
def test_plan_has_the_sims_shape_and_is_finite(policy, scene, step):
    policy.reset(scene)
    wp = policy.plan(logged_obs(scene, step, waypoint_dt=0.3, num=9))
    assert wp.shape == (9, 2)
    assert np.isfinite(wp).all()
    assert policy.last_plan.shape == (TINY_DATA.waypoints, 2)
    assert policy.last_plan_world.shape == (TINY_DATA.waypoints + 1, 2)
    np.testing.assert_allclose(policy.last_plan_world[0], scene.ego_states[step, :2])
    np.testing.assert_allclose(wp, resample_plan(policy.last_plan, 0.5, 0.3, 9))


def test_resampling_is_exact_for_a_constant_velocity_plan():
    v, lat = 7.3, -0.4  # m/s forward and sideways: a straight line through the origin
    t_in = np.arange(1, 7) * 0.5
    plan = np.stack([v * t_in, lat * t_in], -1)
    for dt, n in ((0.5, 6), (0.1, 30), (0.25, 20), (0.7, 9), (1.0, 3)):
        t = np.arange(1, n + 1) * dt
        np.testing.assert_allclose(resample_plan(plan, 0.5, dt, n),
                                   np.stack([v * t, lat * t], -1), atol=1e-9)


def test_resampling_interpolates_from_the_origin_and_extrapolates_the_last_segment():
    plan = np.array([[1.0, 0.0], [3.0, 1.0]])  # at 1 s and 2 s
    out = resample_plan(plan, 1.0, 0.5, 6)
    np.testing.assert_allclose(out, [[0.5, 0], [1, 0], [2, 0.5], [3, 1], [4, 1.5], [5, 2]])


@pytest.mark.parametrize("step", [2, 120])
def test_the_logged_future_does_not_reach_the_plan(policy, scene, step):
    other = with_other_future(scene, step)
    assert not np.array_equal(other.agents.states, scene.agents.states)
    a = policy.plan(logged_obs(scene, step))
    b = policy.plan(logged_obs(other, step))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(policy.open_loop_plan(scene, step),
                                  policy.open_loop_plan(other, step))


def test_input_sample_pads_history_and_masks_the_future(policy, scene):
    before, _ = TINY_DATA.span()
    step = 3  # fewer steps than the history needs
    sample = policy.sample_at_end(scene_until(scene, step)).validate()
    assert sample.t == step
    assert sample.history_steps[-1] == step and sample.history_steps[0] == step - before
    front = sample.history_steps < 0
    assert front.any() and sample.history_valid[0].all()  # the ego repeats its first state
    assert not sample.history_valid[1:, front].any()  # others are unknown before step 0
    ego0 = sample.history[0, front]
    np.testing.assert_allclose(ego0, np.broadcast_to(ego0[:1], ego0.shape))
    assert not sample.rollout_valid[:, 1:].any() and not sample.future_valid.any()
    assert (sample.ms[:, 1:] == -100).all() and (sample.map_light[:, 1:] == 0).all()
    # the last step of a scene works too (no future there at all)
    last = policy.sample_at_end(scene).validate()
    assert last.t == scene.num_steps - 1


def test_open_loop_plan_matches_the_closed_loop_input(policy, scene):
    wp = policy.open_loop_plan(scene, 40)
    assert wp.shape == (TINY_DATA.waypoints, 2) and np.isfinite(wp).all()
    np.testing.assert_allclose(policy.plan(logged_obs(scene, 40)), wp, atol=1e-9)


def test_run_route_drives_to_the_end(scene):
    result = run_route(scene, MaplePolicy(tiny_model().eval(), TINY_DATA))
    assert isinstance(result, SimResult)
    result.validate()
    assert len(result.t) >= 2 and np.isfinite(result.x).all()
    assert result.termination in ("completed", "route_deviation", "blocked", "timeout",
                                  "end_of_scene")


def test_from_checkpoint(tmp_path, scene):
    from maple.configio import config_to_dict
    from maple.model import MapleModel
    from maple.train.checkpoint import save_checkpoint
    from tests.train.test_trainer import tiny_config

    cfg = tiny_config(tmp_path)
    save_checkpoint(tmp_path / "run" / "model", MapleModel(cfg.model, cfg.sample).state_dict(),
                    None, {"config": config_to_dict(cfg)})
    pol = MaplePolicy.from_checkpoint(tmp_path / "run" / "model.json", ego_mode="scorer")
    assert pol.config == cfg.sample and pol.ego_mode == "scorer"
    assert not pol.model.training
    wp = pol.plan(logged_obs(scene, 20))
    assert wp.shape == (6, 2) and np.isfinite(wp).all()


def test_rejects_an_unknown_ego_mode():
    with pytest.raises(ValueError, match="ego_mode"):
        MaplePolicy(tiny_model(), TINY_DATA, ego_mode="oracle")  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# The per-route map cache: the same inputs and the same closed loop as building every replan's
# map index and static raster from scratch.


class Recorder:
    """A policy that drives with ``inner`` and keeps every observation it was given."""

    def __init__(self, inner) -> None:
        self.inner, self.seen = inner, []

    def reset(self, scene: Scene) -> None:
        self.inner.reset(scene)

    def plan(self, obs: Observation) -> np.ndarray:
        self.seen.append(obs)
        return self.inner.plan(obs)


class UncachedMaplePolicy(MaplePolicy):
    """MaplePolicy as it was before the per-route cache: every replan's input sample builds
    its own map index and static raster for the padded scene."""

    def plan(self, obs: Observation) -> np.ndarray:
        own = self.plan_scene(obs.to_scene())
        return resample_plan(own, self.model_waypoint_dt, obs.waypoint_dt, obs.num_waypoints)


def assert_same_batch(a, b) -> None:
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, torch.Tensor):
            assert va.dtype == vb.dtype and va.shape == vb.shape, f.name
            assert torch.equal(va, vb), f.name
        else:
            assert va == vb, f.name


@pytest.fixture(scope="module")
def junction() -> Scene:
    """A signalised junction whose lights switch between green and red every 4 steps (so a
    light state taken from the wrong step shows in the samples)."""
    scene = generate_scene("SignalizedJunctionLeftTurn", 4)
    k = np.arange(scene.num_steps)
    flip = np.where((k // 4) % 2 == 0, 3, 1).astype(np.int8)  # LightState GREEN / RED
    lights = [dataclasses.replace(tl, states=flip.astype(tl.states.dtype))
              for tl in scene.map.traffic_lights]
    assert lights
    return scene.replace(map=dataclasses.replace(scene.map, traffic_lights=lights))


def test_cached_replans_build_the_same_batches(policy, junction):
    rec = Recorder(policy)
    run_route(junction, rec, max_steps=120, config=SimConfig(history_s=0.0))  # from step 0
    picks = [rec.seen[i] for i in (0, 1, 3, len(rec.seen) // 2, len(rec.seen) - 1)]
    assert picks[0].step < TINY_DATA.span()[0] < picks[-1].step  # padded and unpadded history
    lights = np.stack([o.light_states for o in rec.seen])
    assert (lights != lights[:1]).any()  # the lights change during the run
    assert TINY_DATA.render_raster
    for obs in picks:
        known = obs.to_scene()
        new = collate([policy.sample_at_end(known, route=obs.scene)])
        old = collate([policy.sample_at_end(known)])  # index and raster built for this scene
        assert_same_batch(new, old)
    # the route's entry is built once: every replan reused the one made at reset
    entry = policy.route_cache(junction)
    policy.plan(picks[2])
    assert policy.route_cache(junction) is entry


def test_cached_policy_drives_exactly_like_the_uncached_one(junction):
    model = tiny_model().eval()
    new = run_route(junction, MaplePolicy(model, TINY_DATA), max_steps=80)
    old = run_route(junction, UncachedMaplePolicy(model, TINY_DATA), max_steps=80)
    for f in dataclasses.fields(new):
        va, vb = getattr(new, f.name), getattr(old, f.name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(va, vb, err_msg=f.name)
        else:
            assert va == vb, f.name
    assert np.ptp(new.x) > 1.0  # it drove somewhere
