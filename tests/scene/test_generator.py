"""The built-in scenario generator: catalogue, validity, reproducibility, safety of the logs."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from maple.errors import MapleInputError
from maple.geometry.planar import box_corners
from maple.scene.checks import boxes_overlap, collision_pairs, count_violations
from maple.scene.generator import (
    MIN_DURATION_S,
    SCENARIO_TYPES,
    generate_scene,
    generate_scene_report,
    generate_scenes,
    list_scenario_types,
    scene_plan,
)
from maple.scene.io import dumps, loads
from maple.scene.types import Ability, AgentType, Behavior, Command, validate_scene

TYPES = list_scenario_types()
MAX_SCENE_AGENTS = 110


def _bench():
    """The generator benchmark module (its density measure is shared with these tests)."""
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_generate.py"
    spec = importlib.util.spec_from_file_location("bench_generate", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_catalogue_covers_every_ability():
    assert len(TYPES) >= 16
    by_ability: dict[Ability, list[str]] = {}
    for name, spec in SCENARIO_TYPES.items():
        assert spec.name == name and spec.layout and spec.description
        by_ability.setdefault(spec.ability, []).append(name)
    for ab in (Ability.MERGING, Ability.OVERTAKING, Ability.EMERGENCY_BRAKE, Ability.GIVE_WAY,
               Ability.TRAFFIC_SIGNS):
        assert len(by_ability.get(ab, [])) >= 2, ab


@pytest.mark.parametrize("name", TYPES)
def test_every_type_generates_a_valid_scene(name):
    sc = generate_scene(name, 3)
    validate_scene(sc)
    assert sc.meta.scenario_type == name and sc.meta.source == "generator"
    assert sc.meta.scene_id == f"{name}-3" and sc.meta.town
    assert sc.meta.ability == SCENARIO_TYPES[name].ability
    assert sc.meta.description and "{" not in sc.meta.description
    assert sc.duration >= MIN_DURATION_S
    assert sc.ego_index == 0 and sc.agents.ids[0] == "ego" and sc.agents.valid[0].all()
    assert 4 <= sc.agents.num_agents <= MAX_SCENE_AGENTS
    assert sc.agents.valid.any(axis=1).all()
    assert len(sc.route) >= 2 and sc.route_lanes
    assert set(np.unique(sc.commands)) <= {int(c) for c in Command}
    # the route covers the ego's path
    d = np.linalg.norm(sc.ego_states[:, None, :2] - sc.route[None], axis=-1).min(1)
    assert d.max() < 3.0
    # logged values are quantized
    st = sc.agents.states
    assert np.allclose(st[..., :2], np.round(st[..., :2], 3), atol=1e-9)
    assert np.allclose(st[..., 2], np.round(st[..., 2], 4), atol=1e-9)


def test_reproducible_byte_for_byte_and_round_trips():
    a = dumps(generate_scene("HighwayCutIn", 11))
    b = dumps(generate_scene("HighwayCutIn", 11))
    assert a == b
    assert dumps(loads(a)) == a
    assert dumps(generate_scene("HighwayCutIn", 12)) != a
    assert dumps(generate_scene("Accident", 11)) != a


def test_unknown_type_and_short_duration_raise():
    with pytest.raises(MapleInputError, match="valid types"):
        generate_scene("NoSuchScenario", 0)
    with pytest.raises(MapleInputError):
        generate_scene("Accident", 0, duration_s=5.0)
    with pytest.raises(MapleInputError):
        list(generate_scenes(["Nope"], 1, 0))


def test_generate_scenes_round_robin():
    scenes = list(generate_scenes(["Accident", "T_Junction"], 4, seed=7))
    assert [s.meta.scenario_type for s in scenes] == ["Accident", "T_Junction"] * 2
    assert len({s.meta.scene_id for s in scenes}) == 4
    again = list(generate_scenes(["Accident", "T_Junction"], 2, seed=7))
    assert [dumps(s) for s in again] == [dumps(s) for s in scenes[:2]]


def test_longer_duration():
    sc = generate_scene("PedestrianCrossing", 0, duration_s=20.0)
    assert sc.num_steps == 201


def test_agents_per_scene_and_background():
    counts = [generate_scene(t, 5).agents.num_agents for t in TYPES]
    assert 12 <= np.mean(counts) <= 70
    assert max(counts) <= MAX_SCENE_AGENTS


DENSITY_TYPES = {  # two scenario types per ability
    Ability.MERGING: ("HighwayExit", "NonSignalizedJunctionLeftTurn"),
    Ability.OVERTAKING: ("Accident", "ParkedObstacleTwoWays"),
    Ability.EMERGENCY_BRAKE: ("PedestrianCrossing", "OppositeVehicleRunningRedLight"),
    Ability.GIVE_WAY: ("YieldToEmergencyVehicle", "InvadingTurn"),
    Ability.TRAFFIC_SIGNS: ("SignalizedJunctionLeftTurn", "T_Junction"),
}


def test_traffic_density_around_the_ego():
    """Agents filled into the training windows' slots (reactive + background within 50 m):
    dense enough on average, never empty-handed per ability, within the slot budget."""
    bench = _bench()
    by_ability = {}
    allscenes = []
    for ab, types in DENSITY_TYPES.items():
        scenes = [generate_scene(t, seed) for t in types for seed in (21, 22)]
        allscenes += scenes
        by_ability[ab] = bench.window_density(scenes)["overall"]
    overall = bench.window_density(allscenes)["overall"]
    assert 7.0 <= overall["mean_agents"] <= 30.0, overall
    assert overall["mean_reactive"] >= 5.0, overall
    assert overall["max_agents"] <= 40
    for ab, row in by_ability.items():
        assert row["windows"] >= 8, (ab, row)
        assert row["mean_agents"] >= 3.5, (ab, row)
        assert row["first_window_mean"] >= 2.0, (ab, row)


def test_density_levels_vary_between_scenes():
    """A sampled density level makes some scenes sparse and some crowded."""
    bench = _bench()
    means = [bench.window_density([generate_scene("Accident", seed)])["overall"]["mean_agents"]
             for seed in range(6)]
    assert max(means) - min(means) >= 3.0, means


def test_sat_matches_shapely():
    shapely = pytest.importorskip("shapely.geometry")
    rng = np.random.default_rng(0)
    n = 400
    a = box_corners(rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n),
                    rng.uniform(1, 5, n), rng.uniform(0.5, 2.5, n))
    b = box_corners(np.zeros(n), np.zeros(n), rng.uniform(-3, 3, n), rng.uniform(1, 5, n),
                    rng.uniform(0.5, 2.5, n))
    ours = boxes_overlap(a, b, tol=1e-9)
    ref = np.array([shapely.Polygon(a[i]).intersection(shapely.Polygon(b[i])).area > 1e-6
                    for i in range(n)])
    assert (ours == ref).mean() > 0.99


def test_behavior_labels_give_different_speeds():
    speeds: dict[int, list[float]] = {int(Behavior.AGGRESSIVE): [], int(Behavior.CAUTIOUS): []}
    for i in range(4):
        for t in ("SequentialLaneChange", "HighwayExit", "YieldToEmergencyVehicle"):
            sc = generate_scene(t, 100 + i)
            ag = sc.agents
            for a in range(1, ag.num_agents):
                b = int(ag.behavior[a])
                if b in speeds and ag.types[a] == int(AgentType.CAR) and ag.valid[a].sum() > 50:
                    speeds[b].append(float(ag.states[a, ag.valid[a], 3].mean()))
    agg, cau = speeds[int(Behavior.AGGRESSIVE)], speeds[int(Behavior.CAUTIOUS)]
    assert len(agg) > 5 and len(cau) > 5
    assert np.mean(agg) > np.mean(cau) + 1.0


def test_scene_plan_and_workers_give_the_same_scenes():
    plan = scene_plan(["Accident", "T_Junction", "HighwayCutIn"], 5, seed=3)
    assert [t for t, _ in plan] == ["Accident", "T_Junction", "HighwayCutIn"] * 1 + [
        "Accident", "T_Junction"]
    assert plan == scene_plan(["Accident", "T_Junction", "HighwayCutIn"], 5, seed=3)
    one = [dumps(s) for s in generate_scenes(["Accident", "T_Junction"], 3, 5, duration_s=9.0)]
    two = [dumps(s) for s in generate_scenes(["Accident", "T_Junction"], 3, 5, duration_s=9.0,
                                             workers=2)]
    assert one == two
    t, sd = scene_plan(["Accident", "T_Junction"], 3, 5)[2]
    assert one[2] == dumps(generate_scene(t, sd, duration_s=9.0))


def test_static_objects_in_construction_and_accident():
    for name in ("ConstructionObstacle", "Accident"):
        ag = generate_scene(name, 2).agents
        static = ag.types == int(AgentType.STATIC)
        assert static.any(), name
        assert (ag.length[static] <= 2.0).all() and (ag.states[static, :, 3] == 0).all()


@pytest.mark.slow
def test_expert_logs_are_collision_free_and_obey_lights():
    """~12 scenes per type: collisions between any two valid agents and red-light / stop-sign
    violations by expert-driven agents in the generator's own logs (and the per-type table of
    the traffic density around the ego in the training windows, printed). The final logs (after the
    generator's re-draws) must be clean; the raw expert rate (first draws) is reported and must
    stay at most the measured 0.5% of scenes."""
    per_type = 12
    kinds = ("collisions", "red_light_runs", "stop_sign_violations")
    raw, final = dict.fromkeys(kinds, 0), dict.fromkeys(kinds, 0)
    raw_bad, bad = [], []
    scenes = []
    shapely = pytest.importorskip("shapely.geometry")
    for t in TYPES:
        for seed in range(per_type):
            sc, rep = generate_scene_report(t, 1000 + seed)
            scenes.append(sc)
            for k in kinds:
                raw[k] += rep["raw"][k]
                final[k] += rep["final"][k]
            if rep["raw"]["collisions"] or rep["raw"]["red_light_runs"]:
                raw_bad.append((sc.meta.scene_id, rep["raw"]))
            v = count_violations(sc)
            assert v == rep["final"]
            if any(v.values()):
                bad.append((sc.meta.scene_id, v))
            for i, j, s in collision_pairs(sc):  # confirm with shapely
                st, ag = sc.agents.states, sc.agents
                pi = shapely.Polygon(box_corners(*st[i, s, :3], ag.length[i], ag.width[i]))
                pj = shapely.Polygon(box_corners(*st[j, s, :3], ag.length[j], ag.width[j]))
                assert pi.intersection(pj).area > 0
    n = per_type * len(TYPES)
    print(f"\n{n} scenes: raw expert {raw} ({len(raw_bad)} unsafe scenes: {raw_bad}); "
          f"final {final}")
    bench = _bench()
    dens = bench.window_density(scenes)
    print(bench.density_table(dens))
    assert dens["overall"]["mean_agents"] >= 8.0, dens["overall"]
    assert len(raw_bad) <= 0.005 * n, raw_bad
    assert final["collisions"] == 0 and final["red_light_runs"] == 0, bad
    assert final["stop_sign_violations"] <= 0.01 * n, bad


def test_the_plan_is_streamed(monkeypatch):
    """`generate --n 100000000` built the whole plan (1.7 GB) before writing anything: the
    plan is now an iterator, consumed one chunk at a time."""
    import itertools

    from maple.scene import generator

    plan = generator.iter_scene_plan(None, 10**15, 7)
    assert list(itertools.islice(plan, 40)) == scene_plan(None, 40, 7)
    with pytest.raises(MapleInputError, match="types"):
        generator.iter_scene_plan(["Nope"], 10**15, 7)  # checked at the call, not lazily
    with pytest.raises(MapleInputError, match="no scenario types"):
        generator.iter_scene_plan([], 1, 7)
    chunks = []

    def fake_batch(plan, **kw):
        chunks.append(len(plan))
        return [(p, {}) for p in plan]
    monkeypatch.setattr(generator, "generate_batch", fake_batch)
    first = list(itertools.islice(generate_scenes(None, 10**15, 3, with_report=True), 20))
    assert [p for p, _ in first] == scene_plan(None, 20, 3)
    assert chunks == [generator.CHUNK, generator.CHUNK]


@pytest.mark.slow
def test_pool_keeps_the_order_across_chunks():
    """More than one chunk with workers: the pool path (a bounded window of chunks in
    flight) yields the scenes in plan order, the same as one process."""
    from maple.scene.generator import CHUNK

    n = CHUNK + 2
    one = [dumps(s) for s in generate_scenes(["HighwayCutIn"], n, 4, duration_s=9.0)]
    two = [dumps(s) for s in generate_scenes(["HighwayCutIn"], n, 4, duration_s=9.0,
                                             workers=2)]
    assert one == two and len(one) == n
