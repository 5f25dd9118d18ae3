"""Closed-loop cost against the number of agents: one route of a generated scene with its
non-ego agents cloned (shifted copies of their logs, so every clone is a reactive vehicle with a
real path) to 500 / 1,000 / 2,000 agents, driven by constant velocity (the cheapest policy, so
the simulator's own cost is what is timed).

    .venv/bin/python benchmarks/bench_sim_agents.py [--agents 500,1000,2000] [--steps 150]
        [--dense]

``--dense`` also runs every size with the leader search's dense pair test only (the code
before the k-d tree), for the ratio in the same run.

Each size runs in its own process; printed: wall seconds, seconds per step, peak RSS (MiB) and
the fitted exponent of time against agents (1: linear, 2: quadratic), with the load average.
Issue 13's target: near-linear per-step cost.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time


def scene_with(n_agents: int, seed: int = 0):
    import numpy as np

    from maple.scene.generator import generate_scene
    from maple.scene.types import AgentTracks

    sc = generate_scene("HighwayCutIn", seed)
    ag = sc.agents
    others = [i for i in range(ag.num_agents) if i != sc.ego_index]
    rng = np.random.default_rng(seed)
    picks, shifts = [], []
    while len(picks) < n_agents - ag.num_agents:
        i = int(rng.choice(others))
        picks.append(i)
        # a copy somewhere within 600 m: dense near the ego, most of them far away
        shifts.append(rng.normal(0.0, 200.0, 2))
    if picks:
        extra = ag.select(np.array(picks))
        st = extra.states.copy()
        st[..., :2] += np.array(shifts)[:, None, :]
        extra = AgentTracks(ids=[f"clone_{k}" for k in range(len(picks))], types=extra.types,
                            length=extra.length, width=extra.width, states=st,
                            valid=extra.valid, behavior=extra.behavior, role=extra.role,
                            planner=extra.planner)
        cat = {f: (getattr(ag, f) + getattr(extra, f) if f == "ids" else
                   np.concatenate([getattr(ag, f), getattr(extra, f)]))
               for f in ("ids", "types", "length", "width", "states", "valid", "behavior",
                         "role", "planner")}
        sc = type(sc)(**{**sc.__dict__, "agents": AgentTracks(**cat)})
    return sc


def one(n_agents: int, steps: int, dense: bool) -> dict:
    import maple.eval.agents as agents_mod
    from maple.eval.sim import ConstantVelocityPolicy, run_route

    if dense:
        agents_mod.DENSE_PAIRS = 1 << 62

    sc = scene_with(n_agents)
    t0 = time.perf_counter()
    run_route(sc, ConstantVelocityPolicy(), agents="reactive", max_steps=steps)
    sec = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"agents": sc.agents.num_agents, "sec": sec, "peak_mib": peak}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", default="500,1000,2000")
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--dense", action="store_true")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--dense-only", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(one(a.one, a.steps, a.dense_only)))
        return
    print("load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    for dense in ([False, True] if a.dense else [False]):
        rows = []
        label = "dense pair test" if dense else "k-d tree beyond 40k pairs"
        for n in (int(x) for x in a.agents.split(",")):
            cmd = [sys.executable, __file__, "--one", str(n), "--steps", str(a.steps)]
            out = subprocess.run(cmd + (["--dense-only"] if dense else []),
                                 capture_output=True, text=True, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append(r)
            print(f"[{label}] {r['agents']:6d} agents: {r['sec']:7.2f} s for {a.steps} steps "
                  f"({1000 * r['sec'] / a.steps:6.1f} ms/step), peak RSS "
                  f"{r['peak_mib']:7.0f} MiB", flush=True)
        if len(rows) >= 2:
            xs = [math.log(r["agents"]) for r in rows]
            ys = [math.log(r["sec"]) for r in rows]
            mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
            k = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
                (x - mx) ** 2 for x in xs)
            print(f"[{label}] time ~ agents^{k:.2f}")
    print("load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
