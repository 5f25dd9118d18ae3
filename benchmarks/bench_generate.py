"""Benchmark the built-in scenario generator: scenes/s, agents per scene, safety of the logs.

Generates N scenes round-robin over all scenario types (``generate_scenes``), optionally in
several worker processes, counts collisions / red-light runs / stop-sign violations in the
expert's logs (:func:`maple.scene.checks.count_violations`), prints the figures and ends with
one JSON line.

    .venv/bin/python benchmarks/bench_generate.py --n 1000 [--workers 2] [--no-checks]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import time

import numpy as np


def _generate_range(start: int, stop: int, seed: int, checks: bool) -> tuple[list[dict], float]:
    """Scenes ``start..stop`` of ``generate_scenes(None, n, seed)`` (same per-scene seeds) and
    the time spent generating them."""
    from maple.scene.checks import count_violations
    from maple.scene.generator import generate_scene, list_scenario_types

    types = list_scenario_types()
    recs, t_gen = [], 0.0
    for i in range(start, stop):
        h = hashlib.blake2b(f"{int(seed)}/{i}".encode(), digest_size=4)
        t = time.perf_counter()
        scene = generate_scene(types[i % len(types)], int.from_bytes(h.digest(), "little"))
        t_gen += time.perf_counter() - t
        rec = {"type": scene.meta.scenario_type, "agents": scene.agents.num_agents}
        if checks:
            rec.update(count_violations(scene))
        recs.append(rec)
    return recs, t_gen


def _chunk(args):
    return _generate_range(*args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of scenes")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--workers", type=int, default=1, help="worker processes")
    ap.add_argument("--no-checks", action="store_true", help="skip the violation counts")
    args = ap.parse_args()
    checks = not args.no_checks
    t0 = time.perf_counter()
    if args.workers <= 1:
        recs, t_gen = _generate_range(0, args.n, args.seed, checks)
    else:
        bounds = np.linspace(0, args.n, 4 * args.workers + 1).astype(int)
        jobs = [(int(a), int(b), args.seed, checks)
                for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        with mp.get_context("fork").Pool(args.workers) as pool:
            parts = pool.map(_chunk, jobs)
        recs = [r for p, _ in parts for r in p]
        t_gen = sum(t for _, t in parts)
    wall = time.perf_counter() - t0
    agents = np.array([r["agents"] for r in recs])
    res = {
        "scenes": len(recs),
        "workers": args.workers,
        "wall_s": round(wall, 2),
        "scenes_per_s": round(len(recs) / wall, 2),
        "gen_ms_per_scene": round(1000 * t_gen / len(recs), 1),
        "agents_mean": round(float(agents.mean()), 1),
        "agents_min": int(agents.min()),
        "agents_max": int(agents.max()),
    }
    if checks:
        for k in ("collisions", "red_light_runs", "stop_sign_violations"):
            tot = int(sum(r[k] for r in recs))
            res[k] = tot
            res[f"{k}_per_scene"] = round(tot / len(recs), 4)
        res["scenes_with_collision"] = int(sum(r["collisions"] > 0 for r in recs))
    print(f"generated {res['scenes']} scenes in {res['wall_s']} s with {args.workers} "
          f"worker(s): {res['scenes_per_s']} scenes/s "
          f"({res['gen_ms_per_scene']} ms generation per scene)")
    print(f"agents per scene: mean {res['agents_mean']}, min {res['agents_min']}, "
          f"max {res['agents_max']}")
    if checks:
        print(f"expert logs: {res['collisions']} collisions "
              f"({res['scenes_with_collision']} scenes), {res['red_light_runs']} red-light runs, "
              f"{res['stop_sign_violations']} stop-sign violations")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
