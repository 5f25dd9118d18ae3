"""Benchmark the built-in scenario generator: scenes/s, agents per scene, safety of the logs.

Generates N scenes of ``scene_plan(None, N, seed)`` (round-robin over all scenario types) with
:func:`maple.scene.generator.generate_scenes`: once in one process (with the per-scene safety
report: the raw expert's counts of collisions / red-light runs / stop-sign violations, before
any re-draw, and the final counts), then with ``--workers`` processes (throughput only; the
scenes are the same). Prints the figures and ends with one JSON line.

    .venv/bin/python benchmarks/bench_generate.py --n 1000 [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

KINDS = ("collisions", "red_light_runs", "stop_sign_violations")


def main() -> None:
    from maple.scene.generator import generate_scenes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of scenes")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the second run "
                    "(0: skip it)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    agents, raw, final, attempts = [], dict.fromkeys(KINDS, 0), dict.fromkeys(KINDS, 0), 0
    raw_bad = 0
    for scene, rep in generate_scenes(None, args.n, args.seed, with_report=True):
        agents.append(scene.agents.num_agents)
        attempts += rep["attempts"]
        raw_bad += rep["raw"]["collisions"] > 0
        for k in KINDS:
            raw[k] += rep["raw"][k]
            final[k] += rep["final"][k]
    wall1 = time.perf_counter() - t0
    n = len(agents)
    agents = np.array(agents)
    res = {"scenes": n, "wall_s_1proc": round(wall1, 2), "scenes_per_s_1proc": round(n / wall1, 2),
           "agents_mean": round(float(agents.mean()), 1), "agents_min": int(agents.min()),
           "agents_max": int(agents.max()), "draws": attempts,
           "raw_scenes_with_collision": int(raw_bad),
           **{f"raw_{k}": raw[k] for k in KINDS}, **{f"final_{k}": final[k] for k in KINDS}}
    print(f"1 process: {n} scenes in {wall1:.1f} s: {n / wall1:.2f} scenes/s "
          f"({1000 * wall1 / n:.1f} ms per scene, {attempts} draws)")
    if args.workers > 1:
        t0 = time.perf_counter()
        m = sum(1 for _ in generate_scenes(None, args.n, args.seed, workers=args.workers))
        wall2 = time.perf_counter() - t0
        res.update({"workers": args.workers, "wall_s_workers": round(wall2, 2),
                    "scenes_per_s_workers": round(m / wall2, 2)})
        print(f"{args.workers} workers: {m} scenes in {wall2:.1f} s: {m / wall2:.2f} scenes/s")
    print(f"agents per scene: mean {res['agents_mean']}, min {res['agents_min']}, "
          f"max {res['agents_max']}")
    print(f"raw expert logs: {raw['collisions']} collisions ({raw_bad} scenes, "
          f"{100 * raw_bad / n:.2f}%), {raw['red_light_runs']} red-light runs, "
          f"{raw['stop_sign_violations']} stop-sign violations")
    print(f"final logs: {final['collisions']} collisions, {final['red_light_runs']} red-light "
          f"runs, {final['stop_sign_violations']} stop-sign violations")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
