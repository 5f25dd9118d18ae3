"""Counterfactual sweep cost: a sweep of N points (one batched rollout of N variants) against
one rollout of the scene, measured in the same run on the same model (issue 15's target:
time of a 32-point sweep / time of one rollout <= 4 at 41 agent slots).

    .venv/bin/python benchmarks/bench_sweep.py [--points 8,32,64] [--repeats 3]
        [--checkpoint CKPT]

The model: the checkpoint's, else the default ``ModelConfig()`` untrained (the sizes matter,
not the weights) with ``SampleConfig()`` (1 ego + 8 reactive + 32 background = 41 slots). The
scene: the first generated scenario type (seed 0) whose first window fills every slot, else
``HighwayCutIn`` seed 0 with its agents cloned near the ego (:func:`crowded`). Printed per
N: the sweep's rollout seconds (median of the repeats), one rollout's (median), their ratio,
and the whole ``run_sweep`` (variants, samples, rollout, outcome) seconds; the load average
before and after.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time


def crowded(scene, n_agents: int, spread: float = 20.0, seed: int = 0):
    """``scene`` with its non-ego agents cloned (their logs shifted by N(0, ``spread``) m) up
    to ``n_agents``, so that every agent slot of a sample is in use."""
    import dataclasses

    import numpy as np

    from maple.scene.types import AgentTracks

    ag = scene.agents
    others = [i for i in range(ag.num_agents) if i != scene.ego_index]
    rng = np.random.default_rng(seed)
    picks = rng.choice(others, n_agents - ag.num_agents)
    extra = ag.select(np.asarray(picks))
    st = extra.states.copy()
    st[..., :2] += rng.normal(0.0, spread, (len(picks), 1, 2))
    cat = {f: np.concatenate([getattr(ag, f), getattr(extra, f)])
           for f in ("types", "length", "width", "valid", "behavior", "role", "planner")}
    agents = AgentTracks(ids=[*ag.ids, *(f"clone_{k}" for k in range(len(picks)))],
                         states=np.concatenate([ag.states, st]), **cat)
    return dataclasses.replace(scene, agents=agents)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", default="8,32,64")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()

    import torch

    from maple.data.config import SampleConfig
    from maple.data.dataset import collate
    from maple.data.samples import make_sample, valid_windows
    from maple.model import MapleModel, ModelConfig
    from maple.rollout import rollout
    from maple.scene.generator import generate_scene, list_scenario_types
    from workbench.sweep import SweepSpec, run_sweep

    if args.threads:
        torch.set_num_threads(args.threads)
    if args.checkpoint:
        from maple.train.trainer import load_model

        model, cfg = load_model(args.checkpoint)
        data = cfg.sample
    else:
        torch.manual_seed(0)
        data = SampleConfig()
        model = MapleModel(ModelConfig(), data)
    model.eval()
    slots = 1 + data.num_reactive + data.max_background
    scene = t = None
    for kind in list_scenario_types():
        sc = generate_scene(kind, 0)
        wins = valid_windows(sc, data)
        if wins and sum(1 for a in make_sample(sc, wins[0], data).agent_ids if a) == slots:
            scene, t = sc, wins[0]
            break
    if scene is None:  # no generated scene fills every slot: clone agents near the ego
        scene = crowded(generate_scene("HighwayCutIn", 0), 4 * slots)
        t = valid_windows(scene, data)[0]
    sample = make_sample(scene, t, data)
    used = sum(1 for a in sample.agent_ids if a)
    agent = sample.agent_ids[1]
    one_batch = collate([sample])
    load0 = os.getloadavg()
    print(f"scene {scene.meta.scene_id} at t={t}: {used} of {slots} slots in use; agent "
          f"{agent}; torch threads {torch.get_num_threads()}; load average {load0[0]:.2f}",
          flush=True)

    def timed(fn) -> float:
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    with torch.inference_mode():
        rollout(model, one_batch, policy="greedy", aux=False)  # warm up
        single = timed(lambda: rollout(model, one_batch, policy="greedy", aux=False))
    print(f"one rollout: {single * 1000:.0f} ms", flush=True)
    for n in [int(p) for p in args.points.split(",")]:
        spec = SweepSpec.make(agent, "speed", 2.0, 14.0, n)
        res = [None]

        def go(spec=spec, res=res):
            res[0] = run_sweep(model, data, scene, spec, t)

        whole = timed(go)
        sweep_rollout = statistics.median(
            [run_sweep(model, data, scene, spec, t).rollout_s for _ in range(args.repeats)])
        print(f"{n:3d} points: sweep rollout {sweep_rollout * 1000:.0f} ms = "
              f"{sweep_rollout / single:.2f} x one rollout; run_sweep (variants, samples, "
              f"rollout, outcome) {whole * 1000:.0f} ms = {whole / single:.2f} x", flush=True)
    load1 = os.getloadavg()
    print(f"load average {load0[0]:.2f} -> {load1[0]:.2f}")


if __name__ == "__main__":
    main()
