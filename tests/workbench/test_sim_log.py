"""SimLogger: closed-loop routes recorded on ``sim_time`` / ``route`` and read back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.eval.sim import DT, ConstantVelocityPolicy, run_route, start_step
from maple.scene.generator import generate_scene
from workbench.recordings import list_entities, read_recording, read_sim_recording
from workbench.rerun.schema import ROUTE_METRICS
from workbench.rerun.sim_logger import SimLogger

RERUN = Path(sys.executable).parent / "rerun"


class SwervingPolicy:
    """Speeds up and drifts left: collides with traffic and leaves the route (events)."""

    def reset(self, scene) -> None:
        pass

    def plan(self, obs) -> np.ndarray:
        t = np.arange(1, obs.num_waypoints + 1) * obs.waypoint_dt
        v = max(obs.ego_speed, 0.0) + 3.0 * t
        return np.stack([v * t, 1.5 * t], -1)


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "sim.rrd"
    scene = generate_scene("HighwayCutIn", 0)
    results = []
    with SimLogger(path, recording_id="sim-test") as log:
        for route_id, policy in (("cv", ConstantVelocityPolicy()), ("swerve", SwervingPolicy())):
            log.begin_route(scene, route_id)
            results.append(run_route(scene, policy, on_step=log.step))
            log.end_route(results[-1])
    return path, scene, results


def test_routes_round_trip(sim_recording):
    path, scene, results = sim_recording
    routes = read_sim_recording(path)
    assert [r.key for r in routes] == ["route_cv", "route_swerve"]
    assert [r.index for r in routes] == [0, 1]
    assert results[1].events, "the swerving route should have infractions"
    for got, res in zip(routes, results, strict=True):
        T = len(res.t)
        assert got.scene == scene.meta.scene_id and got.num_steps == T
        assert got.agent_ids == list(scene.agents.ids)
        np.testing.assert_array_equal(got.step, np.arange(T))
        np.testing.assert_allclose(got.time, np.arange(T) * DT, atol=1e-9)
        np.testing.assert_allclose(got.ego_positions, np.stack([res.x, res.y], -1), atol=1e-3)
        np.testing.assert_allclose(got.speed, res.speed, atol=1e-4)
        # progress is logged from the route's start; the scored route starts at the handover
        handed = got.progress[res.start_step]
        assert min(got.progress[-1] - handed, res.route_length) == pytest.approx(res.progress,
                                                                                 abs=1e-6)
        assert [(e.kind, e.step, e.other) for e in got.events] == [
            (e.kind, e.step, e.other) for e in res.events]
        np.testing.assert_allclose([e.time for e in got.events], [e.time for e in res.events],
                                   atol=1e-6)
        assert got.termination == res.termination
        assert set(got.metrics) == set(ROUTE_METRICS)
        assert got.metrics["route_completion"] == pytest.approx(res.route_completion)
        assert got.roles[scene.ego_index] == 0 and (np.delete(got.roles, scene.ego_index) > 0).all()
        # other agents: the simulated states where valid
        valid = res.agent_valid.T  # (T, A)
        np.testing.assert_allclose(got.positions[valid], res.agent_states[..., :2]
                                   .transpose(1, 0, 2)[valid], atol=1e-3)
        assert np.isnan(got.positions[~valid]).all()
        # the plan starts where it was made and has W + 1 points; none over the logged history
        k0 = res.start_step
        assert k0 > 0 and got.plan.shape == (T, 7, 2)
        assert np.isnan(got.plan[:k0]).all() and not np.isnan(got.plan[k0:]).any()
        assert len(got.route) == len(scene.route)
        assert res.termination in got.summary


def test_rrd_verify_and_entities(sim_recording):
    path, scene, _ = sim_recording
    out = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    ents = list_entities(path)
    world = f"world/{scene.meta.scene_id}"
    assert f"{world}/map/centerlines" in ents and f"{world}/map/road_edges" in ents
    for key in ("route_cv", "route_swerve"):
        assert {f"{world}/{key}/agents", f"{world}/{key}/plan", f"{world}/{key}/route",
                f"plots/ego_speed/{key}", f"routes/{key}"} <= set(ents)
    assert "events/sim" in ents
    assert list_entities(path, blueprint=True)
    # the training reader accepts the file (a map, no traces)
    data = read_recording(path)
    assert scene.meta.scene_id in data.maps and data.traces == []


def test_unfinished_route_is_absent(tmp_path):
    scene = generate_scene("HighwayCutIn", 0)
    path = tmp_path / "cut.rrd"
    log = SimLogger(path, blueprint=False)
    log.begin_route(scene, "done")
    log.end_route(run_route(scene, ConstantVelocityPolicy(), max_steps=5, on_step=log.step))
    log.begin_route(scene, "done")  # repeated id: a fresh key
    run_route(scene, ConstantVelocityPolicy(), max_steps=5, on_step=log.step)
    log.flush()  # never ended, never closed (as if killed)
    routes = read_sim_recording(path)
    assert [r.key for r in routes] == ["route_done"]
    assert routes[0].num_steps == start_step(scene) + 6  # the logged history, then 5 driven
    log.close()


def test_misuse_and_bad_file(tmp_path):
    log = SimLogger(tmp_path / "x.rrd", blueprint=False)
    with pytest.raises(RuntimeError):
        log.step(0, {})
    with pytest.raises(ValueError):
        log.begin_route(generate_scene("HighwayCutIn", 0), "a", agents="other")
    log.close()
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.raises(MapleInputError):
        read_sim_recording(bad)


def test_imagined_rollouts_are_recorded_beside_the_route(tmp_path):
    """``maple eval --imagine --log-rerun``: each replan's imagined paths on ``sim_time`` at the
    replan's time, one faded strip per slot, and the divergence plots in the route's tab."""
    import torch

    from maple.eval.imagine import divergence
    from maple.eval.policies import MaplePolicy
    from tests.model.conftest import TINY_DATA, tiny_model
    from workbench.rerun.rrd import chunk_tables, read_blueprint, read_chunks
    from workbench.rerun.sim_logger import IMAGINED_ALPHA

    torch.manual_seed(0)
    scene = generate_scene("HighwayCutIn", 3)
    policy = MaplePolicy(tiny_model().eval(), TINY_DATA, imagine=True)
    path = tmp_path / "imagine.rrd"
    with SimLogger(path, recording_id="imagine-test") as log:
        key = log.begin_route(scene, "r0")
        result = run_route(scene, policy, max_steps=20, on_step=log.step)
        div = divergence(policy.imagined, result.agent_states, result.agent_valid,
                         scene.agents.ids)
        log.end_route(result, policy.imagined, div)
    tables = chunk_tables(read_chunks(path)[1])
    ent = next(e for e in tables if e.endswith(f"{key}/imagined"))
    times = [t for t in tables[ent]["sim_time"] if t is not None]
    assert len(times) == len(policy.imagined) == 4  # replans at steps 0, 5, 10, 15
    strips = [s for s in tables[ent]["LineStrips3D:strips"] if s is not None]
    valid_slots = [sum(1 for a in range(im.valid.shape[1]) if im.agent_ids[a]
                       and im.valid[:, a].sum() >= 2) for im in policy.imagined]
    assert [len(s) for s in strips] == valid_slots
    first = np.asarray(strips[0][0])  # the ego's imagined path from the first replan
    np.testing.assert_allclose(first[:, :2], policy.imagined[0].states[:, 0, :2], atol=1e-3)
    colors = [c for c in tables[ent]["LineStrips3D:colors"] if c is not None][0]
    assert all((int(c) & 0xFF) == IMAGINED_ALPHA for c in colors)  # RGBA packed, faded
    for name in ("ade_ego", "ade_reactive", "ttc_imagined", "ttc_actual"):
        vals = [v for v in tables[f"plots/imagine/{key}/{name}"]["Scalars:scalars"]
                if v is not None]
        assert len(vals) == div.replans
    bp = read_blueprint(path)
    assert any(v.name == f"Imagined vs simulated {key}" and v.kind == "TimeSeries"
               for v in bp.views)
