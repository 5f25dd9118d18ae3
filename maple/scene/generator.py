"""The built-in scenario generator: the embedded default data source.

Public API::

    SCENARIO_TYPES: dict[str, ScenarioSpec]          # name -> ability, layout, description
    list_scenario_types() -> list[str]
    generate_scene(scenario_type, seed, *, duration_s=15.0, randomize_pose=True,
                   reject_unsafe=True) -> Scene
    generate_scene_report(scenario_type, seed, **same) -> (Scene, report dict)
    scene_plan(types, n, seed) -> list[(scenario_type, seed)]   # scene i of a batch
    iter_scene_plan(types, n, seed) -> Iterator[(scenario_type, seed)]  # the same, streamed
    generate_scenes(types, n, seed, *, duration_s=15.0, workers=1) -> Iterator[Scene]
    generate_batch(plan, *, duration_s=15.0, randomize_pose=True, reject_unsafe=True)
        -> list[(Scene, report dict)]                # the scenes of a plan, stepped together
    perturbed_scenes(items, *, duration_s=15.0) -> list[Scene]   # the ego's state changed at
                                                     # one step, the expert driving on from it
    scene_seed(scenario_type, seed) -> int           # the stable per-scene RNG seed

A scene is seeded by a stable hash (BLAKE2b) of ``(scenario_type, seed)`` into a
``numpy.random.Generator(PCG64)``; no global random state is used, so the same arguments give
the same scene byte for byte (:func:`maple.scene.io.dumps`), whatever the number of worker
processes. Logged values are quantized (positions to 1 mm, yaw to 1e-4 rad, speed and
acceleration to 1e-3) so that JSON files stay small and round trips are exact. The scene is
simulated in the layout's canonical frame and then placed with a random rigid transform
(``randomize_pose``).

Safety of the logs: the expert alone is collision free in almost every scene (the raw rate is
measured by the slow test and ``benchmarks/bench_generate.py``). As a last line of defence,
``reject_unsafe`` re-draws a scene whose log still has a collision or a red-light run, with up
to ``MAX_ATTEMPTS - 1`` deterministic sub-seeds of ``(scenario_type, seed)``; the scene keeps
its id and seed. ``reject_unsafe=False`` returns the first draw (the raw expert).

Speed: the expert's cost is the number of numpy calls per 0.1 s step, so :func:`generate_batch`
(used by :func:`generate_scenes` for each chunk of ``CHUNK`` scenes) steps all the scenes of a
chunk through one expert call per step (:func:`maple.scene.batch.simulate_batch`), and the
re-draws of its unsafe scenes together after them. A scene is the same byte for byte whether
it is generated alone or in a batch (``tests/scene/test_reference.py``).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import itertools
import multiprocessing as mp
from collections.abc import Iterator

import numpy as np

from maple.errors import MapleInputError
from maple.geometry.planar import wrap_angle_half_open
from maple.scene import roads
from maple.scene.batch import EgoPerturbation, simulate_batch
from maple.scene.checks import count_violations
from maple.scene.scenarios import SCENARIOS, ScenarioContext, ScenarioSpec
from maple.scene.types import (
    DT,
    AgentTracks,
    AgentType,
    Command,
    Lane,
    Scene,
    SceneMap,
    SceneMeta,
    StopLine,
    StopSign,
    TrafficLight,
)
from maple.scene.world import ExpertWorld, build_world

SCENARIO_TYPES: dict[str, ScenarioSpec] = {s.name: s for s in SCENARIOS}
DEFAULT_DURATION_S = 15.0
MIN_DURATION_S = 8.5  # 4 history frames at 2 Hz + 8 rollout steps at 2 Hz + 3 s supervision
MAX_ATTEMPTS = 4  # draws of one scene under ``reject_unsafe``
CHUNK = 16  # scenes per task of the worker pool, stepped together through the expert


def list_scenario_types() -> list[str]:
    """The scenario type names, in catalogue order."""
    return list(SCENARIO_TYPES)


def scene_seed(scenario_type: str, seed: int, attempt: int = 0) -> int:
    """A stable 64-bit seed for ``(scenario_type, seed)`` (BLAKE2b, not Python's ``hash``);
    ``attempt`` > 0 gives the sub-seeds of re-draws."""
    key = f"{scenario_type}:{int(seed)}" + (f"#{int(attempt)}" if attempt else "")
    h = hashlib.blake2b(key.encode(), digest_size=8)
    return int.from_bytes(h.digest(), "little")


_WORLDS: dict[int, tuple[roads.RoadLayout, ExpertWorld]] = {}


def _world_for(layout: roads.RoadLayout) -> ExpertWorld:
    """The expert world of a (cached, immutable) layout; light states are set per scene."""
    key = id(layout)
    hit = _WORLDS.get(key)
    if hit is not None and hit[0] is layout:
        return hit[1]
    m = _with_lights(layout, np.zeros((len(layout.light_groups), 1), np.int8))
    world = build_world(m, list(layout.walk_paths.values()), num_steps=1)
    _WORLDS[key] = (layout, world)
    return world


def _with_lights(layout: roads.RoadLayout, states: np.ndarray) -> SceneMap:
    lights = [TrafficLight(id=i, position=np.asarray(g.position, float),
                           stop_point=np.asarray(g.stop_point, float), lane_ids=list(g.lane_ids),
                           states=np.asarray(states[i], np.int8))
              for i, g in enumerate(layout.light_groups)]
    return dataclasses.replace(layout.map, traffic_lights=lights)


def _check_type(scenario_type: str, field: str) -> ScenarioSpec:
    spec = SCENARIO_TYPES.get(scenario_type)
    if spec is None:
        raise MapleInputError(f"unknown scenario type {scenario_type!r}; valid types: "
                              f"{', '.join(SCENARIO_TYPES)}", field=field)
    return spec


def _check_duration(duration_s: float) -> None:
    if not (duration_s >= MIN_DURATION_S and np.isfinite(duration_s)):
        raise MapleInputError(f"duration must be at least {MIN_DURATION_S} s, got {duration_s}",
                              field="duration_s")


def _draws(items: list[tuple[ScenarioSpec, int, int]], duration_s: float,
           randomize_pose: bool, perturb: list[EgoPerturbation | None] | None = None
           ) -> list[Scene]:
    """The scenes of ``(spec, seed, attempt)`` items, simulated together (``perturb``: per
    item a change of its ego's state, :class:`~maple.scene.batch.EgoPerturbation`)."""
    S = int(round(duration_s / DT)) + 1
    ctxs = []
    for spec, seed, attempt in items:
        rng = np.random.Generator(np.random.PCG64(scene_seed(spec.name, seed, attempt)))
        ctx = ScenarioContext(rng, S, _world_for)
        spec.setup(ctx)
        ctxs.append(ctx)
    sims = simulate_batch(ctxs, perturb)
    return [_assemble(spec, seed, ctx, states, valid, log, randomize_pose)
            for (spec, seed, _), ctx, (states, valid, _, log) in zip(items, ctxs, sims,
                                                                    strict=True)]


def _unsafe(counts: dict[str, int]) -> bool:
    return counts["collisions"] > 0 or counts["red_light_runs"] > 0


def generate_batch(plan: list[tuple[str, int]], *, duration_s: float = DEFAULT_DURATION_S,
                   randomize_pose: bool = True, reject_unsafe: bool = True
                   ) -> list[tuple[Scene, dict]]:
    """``(scene, report)`` of :func:`generate_scene_report` for each ``(scenario_type, seed)``
    of ``plan``, with all of them stepped together through the expert (and the re-draws of
    the unsafe ones together after them); the scenes are the same as one by one."""
    specs = [_check_type(t, "scenario_type") for t, _ in plan]
    _check_duration(duration_s)
    n = len(plan)
    scenes: list = [None] * n
    raw: list = [None] * n
    final: list = [None] * n
    attempts = [0] * n
    todo = list(range(n))
    for attempt in range(MAX_ATTEMPTS if reject_unsafe else 1):
        if not todo:
            break
        drawn = _draws([(specs[i], plan[i][1], attempt) for i in todo], duration_s,
                       randomize_pose)
        left = []
        for i, sc in zip(todo, drawn, strict=True):
            counts = count_violations(sc)
            raw[i] = counts if raw[i] is None else raw[i]
            scenes[i], final[i], attempts[i] = sc, counts, attempt + 1
            if _unsafe(counts):
                left.append(i)
        todo = left
    return [(scenes[i], {"attempts": attempts[i], "raw": raw[i], "final": final[i]})
            for i in range(n)]


def generate_scene_report(scenario_type: str, seed: int, *,
                          duration_s: float = DEFAULT_DURATION_S, randomize_pose: bool = True,
                          reject_unsafe: bool = True) -> tuple[Scene, dict]:
    """:func:`generate_scene` plus a report ``{"attempts", "raw", "final"}``: the number of
    draws, and the :func:`~maple.scene.checks.count_violations` of the first draw (the raw
    expert) and of the returned scene."""
    return generate_batch([(scenario_type, seed)], duration_s=duration_s,
                          randomize_pose=randomize_pose, reject_unsafe=reject_unsafe)[0]


def generate_scene(scenario_type: str, seed: int, *, duration_s: float = DEFAULT_DURATION_S,
                   randomize_pose: bool = True, reject_unsafe: bool = True) -> Scene:
    """Generates one scene of ``scenario_type`` (see :func:`list_scenario_types`).

    ``duration_s`` must be at least 8.5 s (a 4-frame history, an 8-step rollout at 2 Hz and
    3 s of supervision beyond it). ``reject_unsafe`` re-draws a scene whose log has a
    collision or a red-light run (see the module docstring). Raises
    :class:`~maple.errors.MapleInputError` for an unknown type or a too-short duration.
    """
    spec = _check_type(scenario_type, "scenario_type")
    if not reject_unsafe:
        _check_duration(duration_s)
        return _draws([(spec, seed, 0)], duration_s, randomize_pose)[0]
    return generate_scene_report(scenario_type, seed, duration_s=duration_s,
                                 randomize_pose=randomize_pose)[0]


def perturbed_scenes(items: list[tuple[str, int, int, EgoPerturbation]], *,
                     duration_s: float = DEFAULT_DURATION_S, randomize_pose: bool = True
                     ) -> list[Scene]:
    """Scenes re-simulated with their ego's state changed at one step: per item
    ``(scenario_type, seed, attempt, perturbation)``, where ``attempt`` is the draw the scene
    came from (its report's ``attempts - 1``). Until the perturbation's step each scene is the
    original byte for byte; from there the expert drives the changed ego (and every other
    agent reacts to it). Simulated together in chunks of :data:`CHUNK`; nothing is re-drawn
    (check the result, e.g. :func:`maple.scene.checks.collision_pairs`)."""
    _check_duration(duration_s)
    out: list[Scene] = []
    for lo in range(0, len(items), CHUNK):
        chunk = items[lo:lo + CHUNK]
        specs = [(_check_type(t, "scenario_type"), int(seed), int(att)) for t, seed, att, _ in
                 chunk]
        out += _draws(specs, duration_s, randomize_pose, [p for *_, p in chunk])
    return out


def scene_plan(types: list[str] | None, n: int, seed: int) -> list[tuple[str, int]]:
    """The ``(scenario_type, seed)`` of scene ``i`` of a batch of ``n``, round-robin over
    ``types`` (None: all); scene i's seed is a stable hash of ``(seed, i)``."""
    return list(iter_scene_plan(types, n, seed))


def iter_scene_plan(types: list[str] | None, n: int, seed: int) -> Iterator[tuple[str, int]]:
    """:func:`scene_plan` one entry at a time (a plan of 10^8 scenes costs no memory); the
    types are checked at the call, not at the first entry."""
    types = list_scenario_types() if types is None else list(types)
    for t in types:
        _check_type(t, "types")
    if not types:
        raise MapleInputError("no scenario types given", field="types")
    return _plan_entries(types, int(n), int(seed))


def _plan_entries(types: list[str], n: int, seed: int) -> Iterator[tuple[str, int]]:
    for i in range(n):
        h = hashlib.blake2b(f"{seed}/{i}".encode(), digest_size=4)
        yield types[i % len(types)], int.from_bytes(h.digest(), "little")


def _generate_chunk(args: tuple) -> list:
    plan, duration_s, reject_unsafe, with_report = args
    out = generate_batch(plan, duration_s=duration_s, reject_unsafe=reject_unsafe)
    return out if with_report else [sc for sc, _ in out]


def generate_scenes(types: list[str] | None, n: int, seed: int, *,
                    duration_s: float = DEFAULT_DURATION_S, workers: int = 1,
                    reject_unsafe: bool = True, with_report: bool = False) -> Iterator:
    """``n`` scenes of :func:`scene_plan` in order (``(scene, report)`` pairs with
    ``with_report``, see :func:`generate_scene_report`).

    Each chunk of ``CHUNK`` scenes is generated together (:func:`generate_batch`);
    ``workers`` > 1 generates the chunks in a pool of spawned processes. The scenes are the
    same whatever the number of workers. The plan is streamed: memory does not grow with
    ``n`` (at most ``2 * workers`` chunks are in flight).
    """
    plan = iter_scene_plan(types, n, seed)
    _check_duration(duration_s)
    return _iter_scenes(plan, int(n), duration_s, int(workers), reject_unsafe, with_report)


def _iter_scenes(plan: Iterator[tuple[str, int]], n: int, duration_s: float, workers: int,
                 reject_unsafe: bool, with_report: bool) -> Iterator:
    def jobs() -> Iterator[tuple]:
        while chunk := list(itertools.islice(plan, CHUNK)):
            yield chunk, duration_s, reject_unsafe, with_report

    n_jobs = -(-n // CHUNK)
    if workers <= 1 or n_jobs <= 1:
        for job in jobs():
            yield from _generate_chunk(job)
        return
    with mp.get_context("spawn").Pool(min(workers, n_jobs)) as pool:
        pending: collections.deque = collections.deque()
        for job in jobs():
            pending.append(pool.apply_async(_generate_chunk, (job,)))
            if len(pending) >= 2 * workers:
                yield from pending.popleft().get()
        while pending:
            yield from pending.popleft().get()


# -------------------------------------------------------------------------------------------
# Assembly


def _point_index(world: ExpertWorld, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The route point ``(N,)`` at or before arc lengths ``s`` on routes ``r`` (both ``(N,)``),
    clipped to the route."""
    last = world.n_pts[r] - 1
    return np.minimum(np.maximum(s / (world.length[r] / last), 0), last).astype(np.int64)


def _commands(world: ExpertWorld, route: np.ndarray, s: np.ndarray, v: np.ndarray,
              lc_side: np.ndarray) -> np.ndarray:
    """Ego navigation command per step ``(S,)`` int8 from its logged route and arc length: the
    turn of the first junction lane within ``max(20, 3 v)`` m ahead, else the lane change under
    way, else LANEFOLLOW."""
    r = np.asarray(route, np.int64)
    k0 = _point_index(world, r, s)
    k1 = _point_index(world, r, s + np.maximum(20.0, 3.0 * v))
    # per route point: the next point (at or after it) on a junction lane
    lanes = world.lane_at
    junction = (lanes >= 0) & world.lane_is_junction[np.maximum(lanes, 0)]
    cols = np.arange(lanes.shape[1])
    nxt = np.minimum.accumulate(np.where(junction, cols, len(cols))[:, ::-1], axis=1)[:, ::-1]
    first = nxt[r, k0]
    has = first <= k1
    turn = world.lane_turn[lanes[r, np.minimum(first, len(cols) - 1)]]
    change = np.where(lc_side > 0, int(Command.CHANGELANELEFT),
                      np.where(lc_side < 0, int(Command.CHANGELANERIGHT),
                               int(Command.LANEFOLLOW)))
    return np.where(has, turn, change).astype(np.int8)


def _q(x: np.ndarray, digits: int) -> np.ndarray:
    return np.round(np.asarray(x, float), digits) + 0.0


def _assemble(spec: ScenarioSpec, seed: int, ctx: ScenarioContext, states: np.ndarray,
              valid: np.ndarray, log: dict, randomize_pose: bool) -> Scene:
    world, layout, rng = ctx.world, ctx.layout, ctx.rng
    keep = np.flatnonzero(valid.any(axis=1))
    keep = keep[keep != 0]
    order = np.concatenate([[0], keep])
    ag = ctx.agents
    # ego route: lanes followed, then the rest of the final route; polyline: path + beyond
    ego_r, ego_s = log["route"][0], log["s"][0]
    on = valid[0]
    r_on = ego_r[on].astype(np.int64)
    lane_ids = np.array([ln.id for ln in world.map.lanes], np.int64)
    lids = lane_ids[world.lane_at[r_on, _point_index(world, r_on, ego_s[on])]]
    seq: list[int] = [int(x) for x in lids[np.concatenate([[True], lids[1:] != lids[:-1]])]]
    last = int(np.flatnonzero(valid[0])[-1])
    r_end = int(ego_r[last])
    for lid in world.routes[r_end]:
        if lid in seq:
            continue
        if world.lane_start[r_end, world.map.lane_index()[lid]] >= ego_s[last] - 1e-6:
            seq.append(lid)
    path = states[0, valid[0], :2]
    step = max(int(len(path) / 60), 1)
    path = path[::step]
    h = world.length[r_end] / (world.n_pts[r_end] - 1)
    k_end = int(min(max(ego_s[last] / h, 0), world.n_pts[r_end] - 1))
    beyond = world.pts[r_end, k_end + 3:world.n_pts[r_end]:3]
    beyond = beyond[: int(60.0 / (3 * h)) + 1]
    route_pts = np.concatenate([path, beyond], axis=0)
    if len(route_pts) < 2:
        route_pts = np.concatenate([route_pts, route_pts + [[1.0, 0.0]]])
    commands = _commands(world, ego_r, ego_s, states[0, :, 3], log["lc_side"][0])
    m = _with_lights(layout, ctx.lights if ctx.lights is not None
                     else np.zeros((0, ctx.num_steps), np.int8))
    # pose
    if randomize_pose:
        theta = float(rng.uniform(-np.pi, np.pi))
        shift = rng.uniform(-300.0, 300.0, 2)
    else:
        theta, shift = 0.0, np.zeros(2)
    c, s_ = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s_], [s_, c]])

    def tf(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, float)
        return _q(p @ rot.T + shift, 3)

    m = SceneMap(
        lanes=[Lane(id=ln.id, centerline=tf(ln.centerline), left_boundary=tf(ln.left_boundary),
                    right_boundary=tf(ln.right_boundary), lane_type=ln.lane_type,
                    successors=list(ln.successors), predecessors=list(ln.predecessors),
                    left_neighbor=ln.left_neighbor, right_neighbor=ln.right_neighbor,
                    is_intersection=ln.is_intersection, speed_limit=round(ln.speed_limit, 3))
               for ln in m.lanes],
        road_edges=[tf(p) for p in m.road_edges],
        drivable_areas=[tf(p) for p in m.drivable_areas],
        crosswalks=[tf(p) for p in m.crosswalks],
        stop_lines=[StopLine(id=sl.id, points=tf(sl.points), lane_ids=list(sl.lane_ids))
                    for sl in m.stop_lines],
        traffic_lights=[TrafficLight(id=tl.id, position=tf(tl.position),
                                     stop_point=tf(tl.stop_point), lane_ids=list(tl.lane_ids),
                                     states=tl.states.copy()) for tl in m.traffic_lights],
        stop_signs=[StopSign(id=ss.id, position=tf(ss.position), lane_ids=list(ss.lane_ids))
                    for ss in m.stop_signs],
    )
    st = states[order].copy()
    st[..., :2] = st[..., :2] @ rot.T + shift
    st[..., 2] = wrap_angle_half_open(st[..., 2] + theta)
    vd = valid[order]
    st[~vd] = 0.0
    st[..., :2] = _q(st[..., :2], 3)
    st[..., 2] = _q(st[..., 2], 4)
    st[..., 3:] = _q(st[..., 3:], 3)
    ids, n_kind = [], {}
    for a in order:
        spec_a = ag[a]
        if a == 0:
            ids.append("ego")
            continue
        kind = {AgentType.PEDESTRIAN: "ped", AgentType.CYCLIST: "cyc",
                AgentType.STATIC: "obj"}.get(spec_a.type, "veh")
        scripted = any(sc.agent == a for sc in ctx.scripts) or bool(
            spec_a.overrides.get("ignore_lights") or spec_a.overrides.get("ignore_yield"))
        prefix = "actor_" if scripted else ("static_" if spec_a.static and not scripted else "")
        n_kind[kind] = n_kind.get(kind, 0) + 1
        ids.append(f"{prefix}{kind}{n_kind[kind]}")
    agents = AgentTracks.build(
        ids=ids, types=[int(ag[a].type) for a in order],
        length=[round(ag[a].length, 3) for a in order],
        width=[round(ag[a].width, 3) for a in order], states=st, valid=vd,
        behavior=[int(ag[a].behavior) for a in order])
    desc = spec.description.format(**ctx.words)
    meta = SceneMeta(scene_id=f"{spec.name}-{seed}", source="generator",
                     scenario_type=spec.name, ability=spec.ability, description=desc,
                     seed=int(seed), dt=DT, town=layout.name)
    return Scene(meta=meta, map=m, agents=agents, ego_index=0, route_lanes=seq,
                 route=tf(route_pts), commands=commands)
