"""Benchmark: batched pairwise overlap + TTC (maple.geometry) against a per-pair shapely loop.

Random but realistic traffic (cars, some trucks, pedestrians within ~60 m, vehicles roughly
aligned with a road grid, speeds 0-20 m/s), ``scenes x steps x agents`` boxes. The torch kernels
run on the whole batch; the shapely loop (the reference semantics: overlap means a positive
intersection area) runs on sampled pairs and its per-pair time is extrapolated to every pair.
Reports the speed ratio and the number of disagreements, then one line of JSON.

    .venv/bin/python benchmarks/bench_geometry.py [--scenes 64 --agents 41 --steps 8]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np
import torch
from shapely import affinity
from shapely.geometry import Polygon, box

from maple import geometry as g

AREA_EPS = 1e-12  # m^2: shapely says "overlap" when the intersection area exceeds this
MIN_SPEEDUP = 50.0
MIN_OVERLAP_PAIRS = 10_000


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=64, help="number of scenes")
    p.add_argument("--agents", type=int, default=41, help="agents per scene")
    p.add_argument("--steps", type=int, default=8, help="time steps per scene (0.5 s apart)")
    p.add_argument("--overlap-pairs", type=int, default=20_000,
                   help="pairs checked with the shapely overlap loop (half of them near pairs)")
    p.add_argument("--ttc-pairs", type=int, default=1_500,
                   help="pairs checked with the shapely TTC loop (half of them near pairs)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats of the torch kernels")
    p.add_argument("--dtype", choices=["float64", "float32"], default="float64",
                   help="dtype of the torch kernels (disagreements are counted for this one)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--threads", type=int, default=0,
                   help="torch threads (0: every core this process may use)")
    return p.parse_args(argv)


def make_traffic(rng: np.random.Generator, scenes: int, steps: int, agents: int) -> dict:
    """Boxes (S, T, A): x, y, yaw, speed, length, width as float64 numpy arrays."""
    shape = (scenes, agents)
    kind = rng.choice(3, size=shape, p=[0.75, 0.1, 0.15])  # car, truck, pedestrian
    length = np.choose(kind, [rng.normal(4.5, 0.2, shape), rng.uniform(7.0, 12.0, shape),
                              rng.uniform(0.5, 0.8, shape)])
    width = np.choose(kind, [rng.normal(2.0, 0.08, shape), rng.uniform(2.4, 2.6, shape),
                             rng.uniform(0.5, 0.8, shape)])
    road = rng.integers(0, 4, shape) * (math.pi / 2)
    yaw0 = np.where(kind == 2, rng.uniform(-math.pi, math.pi, shape),
                    road + rng.normal(0.0, 0.15, shape))
    speed = np.where(kind == 2, rng.uniform(0.0, 2.0, shape), rng.uniform(0.0, 20.0, shape))
    radius = 60.0 * np.sqrt(rng.random(shape))
    ang = rng.uniform(-math.pi, math.pi, shape)
    x0, y0 = radius * np.cos(ang), radius * np.sin(ang)
    x0[:, 0], y0[:, 0], yaw0[:, 0] = 0.0, 0.0, 0.0  # the ego at the origin
    # Constant-speed tracks with a gentle yaw drift, 0.5 s per step.
    yaw_rate = rng.normal(0.0, 0.05, shape)
    t = np.arange(steps)[None, :, None] * 0.5
    yaw = yaw0[:, None] + yaw_rate[:, None] * t
    x = x0[:, None] + speed[:, None] * t * np.cos(yaw)
    y = y0[:, None] + speed[:, None] * t * np.sin(yaw)
    tile = lambda a: np.broadcast_to(a[:, None], (scenes, steps, agents)).copy()  # noqa: E731
    return {"x": x, "y": y, "yaw": yaw, "speed": tile(speed), "length": tile(length),
            "width": tile(width)}


def shapely_polygon(x: float, y: float, yaw: float, length: float, width: float) -> Polygon:
    b = box(x - length / 2, y - width / 2, x + length / 2, y + width / 2)
    return affinity.rotate(b, yaw, origin=(x, y), use_radians=True)


def shapely_overlap(pa: Polygon, pb: Polygon) -> bool:
    return pa.intersects(pb) and pa.intersection(pb).area > AREA_EPS


def shapely_ttc(pa: Polygon, pb: Polygon, va: tuple, vb: tuple, horizon=3.0, dt=0.1) -> float:
    """Plain loop over projected steps; each polygon translated by its velocity * t."""
    for k in range(int(round(horizon / dt)) + 1):
        t = k * dt
        qa = affinity.translate(pa, va[0] * t, va[1] * t)
        qb = affinity.translate(pb, vb[0] * t, vb[1] * t)
        if shapely_overlap(qa, qb):
            return t
    return math.inf


def sample_pairs(rng: np.random.Generator, n: int, strata: list[np.ndarray]) -> np.ndarray:
    """(n, 4) int (scene, step, i, j), i < j: an equal share drawn from each stratum.

    Each stratum is an (M, 4) array of candidate pairs (drawn with replacement).
    """
    shares = np.diff(np.linspace(0, n, len(strata) + 1).astype(int))
    return np.concatenate([c[rng.integers(0, len(c), k)] for c, k in zip(strata, shares,
                                                                         strict=True)])


def pair_strata(tr: dict, near: float, flagged: np.ndarray | None = None) -> list[np.ndarray]:
    """Candidate pairs (M, 4): all pairs; pairs with centres within ``near`` metres; and the
    pairs where ``flagged`` (S, T, A, A) holds (upper triangle), when given."""
    s_, t_, a = tr["x"].shape
    iu, ju = np.triu_indices(a, 1)
    every = np.argwhere(np.ones((s_, t_, len(iu)), bool))
    dist = np.hypot(tr["x"][..., iu] - tr["x"][..., ju], tr["y"][..., iu] - tr["y"][..., ju])
    masks = [np.ones_like(dist, bool), dist < near]
    if flagged is not None:
        masks.append(flagged[..., iu, ju])
    out = []
    for m in masks:
        idx = every[m.reshape(-1)]
        out.append(np.column_stack([idx[:, 0], idx[:, 1], iu[idx[:, 2]], ju[idx[:, 2]]]))
    return out


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    threads = args.threads or len(os.sched_getaffinity(0))
    torch.set_num_threads(threads)
    rng = np.random.default_rng(args.seed)
    tr = make_traffic(rng, args.scenes, args.steps, args.agents)
    dtype = getattr(torch, args.dtype)
    tt = {k: torch.tensor(v, dtype=dtype) for k, v in tr.items()}
    center = torch.stack([tt["x"], tt["y"]], -1)  # (S, T, A, 2)
    n_pairs = args.scenes * args.steps * args.agents * (args.agents - 1) // 2

    t_ov, overlap = timed(lambda: g.pairwise_overlap(center, tt["yaw"], tt["length"],
                                                      tt["width"]), args.repeats)
    t_ttc, ttc = timed(lambda: g.time_to_collision(center, tt["yaw"], tt["speed"],
                                                   tt["length"], tt["width"]), args.repeats)
    other = torch.float32 if dtype == torch.float64 else torch.float64
    c_o, t_o = center.to(other), {k: v.to(other) for k, v in tt.items()}
    t_ov_o, _ = timed(lambda: g.pairwise_overlap(c_o, t_o["yaw"], t_o["length"], t_o["width"]),
                      args.repeats)
    t_ttc_o, _ = timed(lambda: g.time_to_collision(c_o, t_o["yaw"], t_o["speed"], t_o["length"],
                                                   t_o["width"]), args.repeats)
    sep_all = g.box_separation(
        center[..., :, None, :], tt["yaw"][..., :, None], tt["length"][..., :, None],
        tt["width"][..., :, None], center[..., None, :, :], tt["yaw"][..., None, :],
        tt["length"][..., None, :], tt["width"][..., None, :])
    t_steps, ttc_steps = timed(lambda: g.time_to_collision(
        center, tt["yaw"], tt["speed"], tt["length"], tt["width"], method="steps"), 1)

    # Shapely: one polygon per box (built once, not counted per pair), then per-pair loops.
    t0 = time.perf_counter()
    polys = np.empty(tr["x"].shape, dtype=object)
    for idx in np.ndindex(tr["x"].shape):
        polys[idx] = shapely_polygon(tr["x"][idx], tr["y"][idx], tr["yaw"][idx],
                                     tr["length"][idx], tr["width"][idx])
    t_build = time.perf_counter() - t0

    # Overlap pairs: a third uniform, a third with centres within 8 m, a third the torch kernel
    # calls near-touching (within 0.2 m either way), where a wrong decision would show.
    near_touch = (sep_all.abs() < 0.2).numpy()
    ov_pairs = sample_pairs(rng, args.overlap_pairs, pair_strata(tr, 8.0, near_touch))
    t0 = time.perf_counter()
    ref_ov = [shapely_overlap(polys[s, t, i], polys[s, t, j]) for s, t, i, j in ov_pairs]
    t_sh_ov = (time.perf_counter() - t0) / len(ov_pairs)
    s_, t_, i_, j_ = (torch.as_tensor(c) for c in ov_pairs.T)
    ours_ov = overlap[s_, t_, i_, j_].numpy()
    ov_disagree = int((ours_ov != np.array(ref_ov)).sum())

    # TTC pairs: a third uniform, a third within 30 m, a third that hit or nearly miss (boxes
    # inflated by 0.5 m collide within 3.5 s), the pairs where the step logic matters.
    near_miss = torch.isfinite(g.time_to_collision(
        center, tt["yaw"], tt["speed"], tt["length"], tt["width"], horizon=3.5, dt=None,
        tol=-0.5)).numpy()
    ttc_pairs = sample_pairs(rng, args.ttc_pairs, pair_strata(tr, 30.0, near_miss))
    vx, vy = tr["speed"] * np.cos(tr["yaw"]), tr["speed"] * np.sin(tr["yaw"])
    t0 = time.perf_counter()
    ref_ttc = [shapely_ttc(polys[s, t, i], polys[s, t, j], (vx[s, t, i], vy[s, t, i]),
                           (vx[s, t, j], vy[s, t, j])) for s, t, i, j in ttc_pairs]
    t_sh_ttc = (time.perf_counter() - t0) / len(ttc_pairs)
    s_, t_, i_, j_ = (torch.as_tensor(c) for c in ttc_pairs.T)
    ours_ttc = ttc[s_, t_, i_, j_].double().numpy()
    ref_ttc = np.array(ref_ttc)
    big = 1e9  # stands for inf in the comparison
    same = np.abs(np.minimum(ours_ttc, big) - np.minimum(ref_ttc, big)) < 1e-6
    ttc_disagree = int((~same).sum())
    steps_disagree = int((ttc != ttc_steps).sum())

    torch_s = t_ov + t_ttc
    shapely_s = (t_sh_ov + t_sh_ttc) * n_pairs
    speedup = shapely_s / torch_s
    speedup_overlap = t_sh_ov * n_pairs / t_ov
    failures = [why for bad, why in (
        (speedup < MIN_SPEEDUP, f"speed ratio below {MIN_SPEEDUP:.0f} x"),
        (ov_disagree > 0, "overlap disagreements"),
        (ttc_disagree > 0, "TTC disagreements"),
        (len(ov_pairs) < MIN_OVERLAP_PAIRS, f"fewer than {MIN_OVERLAP_PAIRS:,} overlap pairs"),
    ) if bad]
    ok = not failures

    print(f"boxes: {args.scenes} scenes x {args.steps} steps x {args.agents} agents "
          f"({n_pairs:,} unique pairs), dtype {args.dtype}, torch threads {threads}")
    print(f"torch  pairwise_overlap     {t_ov * 1e3:9.2f} ms  (median of {args.repeats})")
    print(f"torch  time_to_collision    {t_ttc * 1e3:9.2f} ms  (intervals; 'steps' method: "
          f"{t_steps * 1e3:.2f} ms, {steps_disagree} disagreements)")
    print(f"torch  {str(other).removeprefix('torch.'):<21}{t_ov_o * 1e3:9.2f} ms overlap, "
          f"{t_ttc_o * 1e3:.2f} ms TTC (timing only)")
    print(f"shapely overlap loop        {t_sh_ov * 1e6:9.2f} us/pair over {len(ov_pairs):,} "
          f"pairs (+ {t_build:.2f} s to build {polys.size:,} polygons, not counted)")
    print(f"shapely TTC loop            {t_sh_ttc * 1e6:9.2f} us/pair over {len(ttc_pairs):,} "
          f"pairs (31 steps, stops at the first overlap)")
    print(f"shapely, extrapolated to all {n_pairs:,} pairs: {shapely_s:.1f} s "
          f"(overlap {t_sh_ov * n_pairs:.1f} s + TTC {t_sh_ttc * n_pairs:.1f} s)")
    print(f"speed ratio                 {speedup:9.0f} x  (overlap + TTC; required >= "
          f"{MIN_SPEEDUP:.0f} x; overlap alone {speedup_overlap:.0f} x)")
    print(f"overlap disagreements       {ov_disagree} of {len(ov_pairs):,} pairs "
          f"({int(np.sum(ref_ov))} overlapping)")
    print(f"TTC disagreements           {ttc_disagree} of {len(ttc_pairs):,} pairs "
          f"({int(np.isfinite(ref_ttc).sum())} with a finite TTC)")
    print("PASS" if ok else "FAIL: " + "; ".join(failures))
    print(json.dumps({
        "scenes": args.scenes, "steps": args.steps, "agents": args.agents,
        "dtype": args.dtype, "threads": threads, "pairs": n_pairs,
        "torch_overlap_ms": round(t_ov * 1e3, 3), "torch_ttc_ms": round(t_ttc * 1e3, 3),
        "torch_ttc_steps_ms": round(t_steps * 1e3, 3),
        "shapely_overlap_us_per_pair": round(t_sh_ov * 1e6, 3),
        "shapely_ttc_us_per_pair": round(t_sh_ttc * 1e6, 3),
        "shapely_extrapolated_s": round(shapely_s, 3), "speedup": round(speedup, 1),
        "speedup_overlap_only": round(speedup_overlap, 1),
        f"torch_overlap_ms_{str(other).removeprefix('torch.')}": round(t_ov_o * 1e3, 3),
        f"torch_ttc_ms_{str(other).removeprefix('torch.')}": round(t_ttc_o * 1e3, 3),
        "overlap_pairs_checked": len(ov_pairs), "overlap_disagreements": ov_disagree,
        "overlapping_pairs": int(np.sum(ref_ov)),
        "ttc_pairs_checked": len(ttc_pairs), "ttc_disagreements": ttc_disagree,
        "finite_ttc_pairs": int(np.isfinite(ref_ttc).sum()),
        "ttc_steps_disagreements": steps_disagree, "pass": ok,
    }))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
