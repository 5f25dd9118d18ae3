"""Training samples per second (with BEV rasters), one process.

Scenes come from the built-in generator when it exists (``maple.scene.generator``), else from a
synthetic multi-lane road with many agents. Prints figures, then one JSON line.

    .venv/bin/python benchmarks/bench_samples.py --scenes 8 --samples 2000
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from maple.data.config import SampleConfig
from maple.data.samples import make_sample, scene_cache, valid_windows
from maple.scene.types import (
    Ability,
    AgentTracks,
    Behavior,
    Command,
    Lane,
    LightState,
    Scene,
    SceneMap,
    SceneMeta,
    StopSign,
    TrafficLight,
)


def synthetic_scene(seed: int, num_agents: int = 36, num_lanes: int = 4, steps: int = 200
                    ) -> Scene:
    """A straight road of ``num_lanes`` eastbound lanes with agents at random gaps and speeds."""
    rng = np.random.default_rng(seed)
    width, x0, x1 = 3.5, -100.0, 500.0
    lanes = []
    for i in range(num_lanes):
        xs = np.linspace(x0, x1, 61)
        c = np.stack([xs, np.full_like(xs, i * width)], 1)
        lanes.append(Lane(id=i, centerline=c, left_boundary=c + [0, width / 2],
                          right_boundary=c - [0, width / 2],
                          left_neighbor=i + 1 if i + 1 < num_lanes else None,
                          right_neighbor=i - 1 if i > 0 else None))
    t = np.arange(steps) * 0.1
    states = np.zeros((num_agents, steps, 5))
    lane_of = rng.integers(0, num_lanes, num_agents)
    lane_of[0] = 0
    xs0 = rng.uniform(-40.0, 80.0, num_agents)
    xs0[0] = 0.0
    speed = rng.uniform(6.0, 14.0, num_agents)
    states[:, :, 0] = xs0[:, None] + speed[:, None] * t
    states[:, :, 1] = (lane_of * width)[:, None]
    states[:, :, 3] = speed[:, None]
    valid = np.ones((num_agents, steps), bool)
    valid[1::7, :40] = False  # some agents appear late, some vanish
    valid[2::9, 150:] = False
    top = num_lanes * width - width / 2
    light = TrafficLight(id=0, position=np.array([300.0, -3.0]), stop_point=np.array([300.0, 0.0]),
                         lane_ids=[0, 1], states=np.where(np.arange(steps) < 100,
                                                          int(LightState.GREEN),
                                                          int(LightState.RED)).astype(np.int8))
    m = SceneMap(
        lanes=lanes,
        road_edges=[np.array([[x0, -width / 2], [x1, -width / 2]]), np.array([[x0, top],
                                                                              [x1, top]])],
        drivable_areas=[np.array([[x0, -width / 2], [x1, -width / 2], [x1, top], [x0, top]])],
        crosswalks=[np.array([[200.0, -width / 2], [204.0, -width / 2], [204.0, top],
                              [200.0, top]])],
        traffic_lights=[light],
        stop_signs=[StopSign(id=0, position=np.array([400.0, top + 2]), lane_ids=[2])],
    )
    agents = AgentTracks.build(
        ids=["ego"] + [f"a{i}" for i in range(1, num_agents)], types=np.zeros(num_agents),
        length=rng.uniform(4.0, 5.5, num_agents), width=rng.uniform(1.8, 2.2, num_agents),
        states=states, valid=valid, behavior=np.full(num_agents, int(Behavior.RULE_COMPLIANT)))
    return Scene(meta=SceneMeta(scene_id=f"synthetic-{seed}", source="test",
                                ability=Ability.NONE, description="multi-lane road"),
                 map=m, agents=agents, ego_index=0, route_lanes=[0],
                 route=lanes[0].centerline.copy(),
                 commands=np.full(steps, int(Command.LANEFOLLOW), np.int8))


def load_scenes(n: int, seed: int) -> tuple[list[Scene], str]:
    """Generator scenes if ``maple.scene.generator`` exists, else synthetic ones."""
    try:
        from maple.scene.generator import generate_scenes  # type: ignore[import-not-found]
    except ImportError:
        return [synthetic_scene(seed + i) for i in range(n)], "synthetic"
    return list(generate_scenes(None, n, seed)), "generator"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8, help="number of scenes")
    ap.add_argument("--samples", type=int, default=1000, help="samples to time")
    ap.add_argument("--seed", type=int, default=0, help="scene seed")
    ap.add_argument("--no-raster", action="store_true", help="time samples without rasters")
    ap.add_argument("--synthetic", action="store_true", help="synthetic scenes even if the "
                    "generator exists")
    args = ap.parse_args()
    config = SampleConfig(render_raster=not args.no_raster)
    if args.synthetic:
        scenes, source = [synthetic_scene(args.seed + i) for i in range(args.scenes)], "synthetic"
    else:
        scenes, source = load_scenes(args.scenes, args.seed)
    items = [(sc, t) for sc in scenes for t in valid_windows(sc, config)]
    if not items:
        raise SystemExit("no valid windows in the benchmark scenes")
    agents = [sc.agents.num_agents for sc in scenes]
    t0 = time.perf_counter()
    for sc in scenes:
        scene_cache(sc, config)
    t_cache = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    order = rng.integers(0, len(items), args.samples)
    make_sample(*items[0], config)  # warm-up
    t0 = time.perf_counter()
    filled = 0
    for i in order:
        s = make_sample(*items[i], config)
        filled += int(s.agent_mask.sum())
    dt = time.perf_counter() - t0
    rate = args.samples / dt
    print(f"scenes: {len(scenes)} ({source}), agents per scene {min(agents)}..{max(agents)}, "
          f"windows {len(items)}")
    print(f"per-scene cache build: {1e3 * t_cache / len(scenes):.1f} ms")
    print(f"samples: {args.samples} in {dt:.2f} s -> {rate:.0f} samples/s "
          f"({1e3 / rate:.2f} ms each), mean filled slots {filled / args.samples:.1f}")
    print(json.dumps({"bench": "samples", "source": source, "raster": not args.no_raster,
                      "samples_per_s": round(rate, 1), "ms_per_sample": round(1e3 / rate, 3),
                      "scenes": len(scenes), "agents_min": min(agents),
                      "agents_max": max(agents)}))


if __name__ == "__main__":
    main()
