"""Reactive agents of the closed-loop simulator: batched path poses and leader search."""

from __future__ import annotations

import numpy as np

from maple.eval.agents import AgentPaths, step_agents
from maple.eval.simconfig import SimConfig
from maple.geometry.planar import arc_length, wrap_angle
from maple.scene.generator import generate_scene


def test_poses_equal_one_agent_at_a_time_interpolation():
    scene = generate_scene("HighwayCutIn", 2)
    paths = AgentPaths.build(scene, "reactive")
    ag = scene.agents
    rng = np.random.default_rng(0)
    idx = np.flatnonzero(ag.valid.any(1))
    for _ in range(20):
        s = rng.uniform(-1.0, 1.05, len(idx)) * paths.cum[idx, -1]
        s[::3] = paths.cum[idx[::3], -1]  # at the end of the path
        x, y, yaw = paths.poses(idx, s)
        for n, i in enumerate(idx):
            valid = np.flatnonzero(ag.valid[i])
            yc = arc_length(ag.states[i, valid, :2])
            raw_yaw = float(np.interp(s[n], yc, np.unwrap(ag.states[i, valid, 2])))
            assert x[n] == np.interp(s[n], paths.cum[i], paths.pts[i, :, 0])
            assert y[n] == np.interp(s[n], paths.cum[i], paths.pts[i, :, 1])
            assert yaw[n] == wrap_angle(raw_yaw)


def full_search_accel(paths, scene, r, cur, cur_valid, s, v, cfg):
    """The leader acceleration over every (agent, other) pair, without the bounding-box
    pre-selection (the reference for :func:`step_agents`)."""
    from maple.eval.agents import _idm_interaction

    ag = scene.agents
    k0 = np.floor(s[r] / paths.spacing[r]).astype(int)
    kk = np.minimum(k0[:, None] + np.arange(int(cfg.agent_look) + 1)[None],
                    paths.pts.shape[1] - 1)
    win = paths.pts[r[:, None], kk]
    d = np.linalg.norm(win[:, None] - cur[None, :, None, :2], axis=-1)
    kmin = d.argmin(-1)
    dmin = np.take_along_axis(d, kmin[..., None], -1)[..., 0]
    arc = paths.cum[r[:, None], np.take_along_axis(kk, kmin, 1)]
    head = paths.heading[r[:, None], np.take_along_axis(kk, kmin, 1)]
    on = (dmin < (ag.width[r, None] + ag.width[None]) / 2 + 0.3) & cur_valid[None]
    on &= arc > s[r, None] + 0.1
    on[np.arange(len(r)), r] = False
    gap = arc - s[r, None] - (ag.length[r, None] + ag.length[None]) / 2
    v_lead = np.maximum(cur[None, :, 3] * np.cos(cur[None, :, 2] - head), 0.0)
    return np.where(on, _idm_interaction(v[r, None], v_lead, gap, cfg), np.inf).min(1)


def test_leader_search_equals_the_search_over_every_pair():
    from maple.eval.agents import _leader_accel

    cfg = SimConfig()
    hits = 0
    for name, seed in (("HighwayCutIn", 0), ("SignalizedJunctionLeftTurn", 1),
                       ("ParkedObstacle", 2)):
        scene = generate_scene(name, seed)
        paths = AgentPaths.build(scene, "reactive")
        s, v = paths.s_log[:, 0].copy(), paths.v_log[:, 0].copy()
        cur, val = scene.agents.states[:, 0].copy(), scene.agents.valid[:, 0].copy()
        for k in range(0, scene.num_steps - 1):
            r = np.flatnonzero(paths.reactive & val)
            if len(r):
                k0 = np.floor(s[r] / paths.spacing[r]).astype(int)
                kk = np.minimum(k0[:, None] + np.arange(int(cfg.agent_look) + 1)[None],
                                paths.pts.shape[1] - 1)
                got = _leader_accel(paths, scene.agents, r, kk, cur, val, s, v, cfg)
                want = full_search_accel(paths, scene, r, cur, val, s, v, cfg)
                np.testing.assert_array_equal(got, want)
                hits += int(np.isfinite(want).sum())
            cur, val = step_agents(paths, scene, k, cur, val, s, v, cfg)
    assert hits > 50  # agents did follow leaders


def test_an_agent_appearing_late_starts_at_its_logged_speed():
    """A track that starts (or ends) inside the log gets one-sided differences at its ends:
    np.gradient over the padded row once gave exactly half the speed at the first step."""
    scene = generate_scene("HighwayCutIn", 2)
    ag = scene.agents
    moving = [i for i in range(ag.num_agents) if i != scene.ego_index and ag.valid[i].all()
              and ag.states[i, :, 3].min() > 3.0]
    i = moving[0]
    ag.valid[i, :12] = False
    ag.valid[i, 60:] = False
    paths = AgentPaths.build(scene, "reactive")
    step = np.linalg.norm(np.diff(ag.states[i, 12:60, :2], axis=0), axis=1) / 0.1
    assert abs(paths.v_log[i, 12] - step[0]) < 1e-6 * max(step[0], 1)
    assert abs(paths.v_log[i, 59] - step[-1]) < 1e-6 * max(step[-1], 1)
    assert 0.9 < paths.v_log[i, 12] / ag.states[i, 12, 3] < 1.1
    # inside the span: central differences, as before
    assert np.isclose(paths.v_log[i, 30], (step[17] + step[18]) / 2)
    # the acceleration at the first step is no spike from the zero speed before it
    assert abs(paths.a_log[i, 12]) < 10.0


def test_window_pairs_from_the_tree_are_the_dense_pairs(monkeypatch):
    """The k-d tree path of the leader search finds exactly the dense test's pairs."""
    import maple.eval.agents as agents_mod

    rng = np.random.default_rng(7)
    A = 300
    pos = rng.uniform(-200, 200, (A, 2))
    valid = rng.random(A) > 0.1
    width = rng.uniform(0.5, 3.0, A)
    r = np.sort(rng.choice(A, 120, replace=False))
    lo = pos[r] + rng.normal(0, 5, (len(r), 2))
    hi = lo + rng.uniform(0, 60, (len(r), 2))
    monkeypatch.setattr(agents_mod, "DENSE_PAIRS", 10**12)
    dense = agents_mod._window_pairs(lo, hi, pos, valid, r, width)
    monkeypatch.setattr(agents_mod, "DENSE_PAIRS", 0)
    tree = agents_mod._window_pairs(lo, hi, pos, valid, r, width)
    assert len(dense[0]) > 50  # the case has pairs to find
    assert np.array_equal(dense[0], tree[0]) and np.array_equal(dense[1], tree[1])


def test_closed_loop_is_the_same_with_the_tree_leader_search(monkeypatch):
    import maple.eval.agents as agents_mod
    from maple.eval.sim import ConstantVelocityPolicy, run_route

    scene = generate_scene("HighwayCutIn", 3)
    monkeypatch.setattr(agents_mod, "DENSE_PAIRS", 10**12)
    a = run_route(scene, ConstantVelocityPolicy(), agents="reactive", max_steps=60)
    monkeypatch.setattr(agents_mod, "DENSE_PAIRS", 0)
    b = run_route(scene, ConstantVelocityPolicy(), agents="reactive", max_steps=60)
    assert np.array_equal(a.agent_states, b.agent_states)
    assert [e.kind for e in a.events] == [e.kind for e in b.events]
