"""Latent rollout throughput (agent-steps/s), horizon linearity, the cached step against
re-encoding the whole sequence, and achieved GFLOP/s against the machine's matmul GFLOP/s.

A batch of ``--batch`` windows spread over the windows of ``--scenes`` generated scenes of
different scenario types (default SampleConfig: N_R = 8 reactive and 32 background slots,
A = 41, 2 Hz). The model runs in eval mode under ``torch.no_grad()``; greedy rollouts. Ratios
are measured in interleaved pairs (A then B in every repeat) and reported as the median of the
per-repeat ratios, so that a slow patch of a shared machine hits both sides. Prints figures with
their targets (PASS/MISS), then one line of JSON.

    .venv/bin/python benchmarks/bench_rollout.py [--batch 32 --repeats 7]
    .venv/bin/python benchmarks/bench_rollout.py --backbone qwen2 --qwen-preset tiny
    .venv/bin/python benchmarks/bench_rollout.py --threads 1 --compile   # + torch.compile
    .venv/bin/python benchmarks/bench_rollout.py --device cuda            # on a GPU

The efficiency figure the issue tracks is ``achieved_over_matmul_1thread``: the rollout's
GFLOP/s over a float32 matmul's on one thread (measured in the same run). With ``--compile``
the same rollout also runs compiled (``rollout(..., compiled=True)``), interleaved with the
eager one after a first (compiling) call whose time is reported; the traces agree (checked).
On a GPU (``--device cuda``) timings synchronise the device; the matmul reference is then the
GPU's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from maple.data import SampleConfig, SceneWindowDataset, collate
from maple.model import MapleModel, ModelConfig, count_parameters
from maple.rollout import rollout
from maple.scene.generator import generate_scene, list_scenario_types

MAX_LINEARITY = 2.2  # time(T = 16) / time(T = 8)
MIN_CACHE_SPEEDUP = 3.0  # full re-encoding / cached step
AGREE_ATOL = 1e-4  # cached step vs re-encoding, on valid slots
# FlopCounterMode has no formula for the CPU attention kernel (torch 2.13): count it like the
# other SDPA kernels (both matmuls, full rectangle, causal masks not discounted).
def _sdpa_cpu_flops(query, key, value, *args, out_shape=None, **kwargs) -> int:
    return sdpa_flop_count(query, key, value)  # shapes (FlopCounterMode maps tensors to them)


def _grouped_mm_flops(a_shape, b_shape, *args, out_shape=None, **kwargs) -> int:
    """``torch._grouped_mm`` of rows (R, K) by per-group weights (n, K, O): each row is
    multiplied by its own group's matrix only, 2 R K O (FlopCounterMode has no formula)."""
    return 2 * a_shape[0] * a_shape[1] * b_shape[-1]


SDPA_CPU = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: _sdpa_cpu_flops}
if hasattr(torch.ops.aten, "_grouped_mm"):
    SDPA_CPU[torch.ops.aten._grouped_mm] = _grouped_mm_flops


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=32, help="windows in the batch (B)")
    p.add_argument("--scenes", type=int, default=8, help="generated scenes (different types)")
    p.add_argument("--seed", type=int, default=0, help="scene seed and model init seed")
    p.add_argument("--horizon", type=int, default=8, help="rollout horizon T of the throughput")
    p.add_argument("--long-horizon", type=int, default=16,
                   help="the longer horizon of the linearity check (same windows)")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats (median)")
    p.add_argument("--step-repeats", type=int, default=10,
                   help="timed repeats of the cached step / re-encoding comparison")
    p.add_argument("--backbone", choices=["compact", "qwen2"], default="compact")
    p.add_argument("--qwen-preset", choices=["tiny", "qwen2.5-0.5b", "qwen2.5-1.5b"],
                   default="tiny", help="Qwen2 backbone preset (random weights)")
    p.add_argument("--threads", type=int, default=0,
                   help="torch threads of the model timings (0: torch's default)")
    p.add_argument("--matmul-size", type=int, default=1024,
                   help="n of the float32 n x n matmuls that measure the machine's GFLOP/s")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                   help="cpu or cuda (default: cuda when available)")
    p.add_argument("--compile", action="store_true",
                   help="also time the compiled rollout (torch.compile of each frame)")
    return p.parse_args(argv)


SYNC = lambda: None  # noqa: E731  (torch.cuda.synchronize on a GPU)


def timed(fn, repeats: int, warmup: int = 1) -> tuple[float, list[float]]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        SYNC()
        t0 = time.perf_counter()
        fn()
        SYNC()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def paired(fa, fb, repeats: int, warmup: int = 1) -> tuple[float, float, float]:
    """Interleaved timings of ``fa`` and ``fb``: (median a, median b, median of b / a)."""
    for _ in range(warmup):
        fa()
        fb()
    ta, tb = [], []
    for _ in range(repeats):
        SYNC()
        t0 = time.perf_counter()
        fa()
        SYNC()
        t1 = time.perf_counter()
        fb()
        SYNC()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    ratio = statistics.median(b / a for a, b in zip(ta, tb, strict=True))
    return statistics.median(ta), statistics.median(tb), ratio


def matmul_gflops(n: int, repeats: int = 15, device: str = "cpu") -> float:
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    t, _ = timed(lambda: torch.mm(a, b), repeats, warmup=3)
    return 2.0 * n ** 3 / t / 1e9


def build_batches(args: argparse.Namespace, long_cfg: SampleConfig, cfg: SampleConfig):
    """The same (scene, t) windows under the long-horizon config and the default config.

    Windows are spread evenly over the long-horizon dataset (every window that fits the long
    horizon fits the short one too)."""
    types = list_scenario_types()
    pick = [types[int(i)] for i in np.linspace(0, len(types) - 1, args.scenes).round()]
    scenes = [generate_scene(t, args.seed + i) for i, t in enumerate(pick)]
    ds_long = SceneWindowDataset(scenes, long_cfg)
    idx = np.linspace(0, len(ds_long) - 1, args.batch).round().astype(int)
    items = [ds_long.items[int(i)] for i in idx]
    long_batch = collate([ds_long[int(i)] for i in idx]).validate()
    ds = SceneWindowDataset(scenes, cfg)
    pos = {it: k for k, it in enumerate(ds.items)}
    batch = collate([ds[pos[it]] for it in items]).validate()
    return scenes, pick, batch, long_batch, len(ds_long)


def verdict(ok: bool) -> str:
    return "PASS" if ok else "MISS"


def main(argv: list[str] | None = None) -> int:
    global SYNC
    args = parse_args(argv)
    dev = torch.device(args.device)
    if dev.type == "cuda":
        SYNC = torch.cuda.synchronize
    default_threads = torch.get_num_threads()
    threads = args.threads or default_threads
    T, TL = args.horizon, args.long_horizon
    cfg = SampleConfig(horizon=T)
    long_cfg = SampleConfig(horizon=TL)

    load_start = os.getloadavg()[0]
    t_start = t0 = time.perf_counter()
    scenes, types, batch, long_batch, n_windows = build_batches(args, long_cfg, cfg)
    batch, long_batch = batch.to(dev), long_batch.to(dev)
    t_data = time.perf_counter() - t0
    mcfg = ModelConfig(backbone=args.backbone, qwen_preset=args.qwen_preset)
    torch.manual_seed(args.seed)
    model = MapleModel(mcfg, cfg).to(dev).eval()
    B, A = batch.agent_mask.shape
    n_valid = int(batch.agent_mask.sum())

    # machine matmul GFLOP/s (torch's default threads; the benchmark's, when different; and
    # one thread's, the reference of the efficiency figure)
    mm = lambda: matmul_gflops(args.matmul_size, device=args.device)  # noqa: E731
    peak = mm()
    torch.set_num_threads(threads)
    peak_bench = peak if threads == default_threads else mm()
    torch.set_num_threads(1)
    peak_1 = peak_bench if threads == 1 else (peak if default_threads == 1 else mm())
    torch.set_num_threads(threads)

    with torch.no_grad():
        # 1. throughput, rewards off and on (interleaved pairs)
        t_off, t_on, on_over_off = paired(
            lambda: rollout(model, batch, horizon=T, policy="greedy", rewards=False),
            lambda: rollout(model, batch, horizon=T, policy="greedy", rewards=True),
            args.repeats)
        reward_share = 1.0 - 1.0 / on_over_off
        steps_all, steps_valid = B * A * T, n_valid * T
        # 2. linearity: T vs TL on the same long-horizon windows
        t_short, t_long, lin = paired(
            lambda: rollout(model, long_batch, horizon=T, policy="greedy", rewards=False),
            lambda: rollout(model, long_batch, horizon=TL, policy="greedy", rewards=False),
            args.repeats)
        # 3. cached step vs re-encoding [prefix | agents]
        ctx = model.encode(batch)
        prefix, pmask, _ = model.prefix(batch)
        x, mask = ctx.queries, ctx.agent_mask
        cached = model.transition(x, mask, ctx.cache)
        full = model.backbone.full(prefix, pmask, x, mask)
        max_diff = float((cached[mask] - full[mask]).abs().max())
        t_step, t_full, full_over_step = paired(
            lambda: model.transition(x, mask, ctx.cache),
            lambda: model.backbone.full(prefix, pmask, x, mask), args.step_repeats, warmup=3)
    # 3b. the compiled rollout (opt-in): first call compiles; then interleaved with eager
    comp = None
    if args.compile:
        with torch.no_grad():
            ref = rollout(model, batch, horizon=T, policy="greedy", rewards=False)
            SYNC()
            t0 = time.perf_counter()
            got = rollout(model, batch, horizon=T, policy="greedy", rewards=False,
                          compiled=True)
            SYNC()
            t_compile = time.perf_counter() - t0
            diff = float((ref.states[ref.valid] - got.states[ref.valid]).abs().max())
            t_eager, t_comp, comp_over_eager = paired(
                lambda: rollout(model, batch, horizon=T, policy="greedy", rewards=False),
                lambda: rollout(model, batch, horizon=T, policy="greedy", rewards=False,
                                compiled=True), args.repeats)
        comp = {"first_call_s": t_compile, "eager_ms": t_eager * 1e3, "compiled_ms": t_comp * 1e3,
                "speedup": 1.0 / comp_over_eager, "max_state_diff": diff}
    # 4. FLOPs of one rollout (rewards off; the counter sees matmuls, convs, attention). With
    # autograd on: FlopCounterMode's module tracker fails under no_grad when a parameter is a
    # module input (torch 2.13); the forward FLOPs are the same.
    def count(fn) -> int:
        with FlopCounterMode(display=False, custom_mapping=SDPA_CPU) as fc:
            fn()
        return int(fc.get_total_flops())

    flops = count(lambda: rollout(model, batch, horizon=T, policy="greedy", rewards=False))
    step_flops = count(lambda: model.transition(x, mask, ctx.cache))
    full_flops = count(lambda: model.backbone.full(prefix, pmask, x, mask))
    load_end = os.getloadavg()[0]
    wall = time.perf_counter() - t_start
    achieved = flops / t_off / 1e9
    efficiency = achieved / peak
    efficiency_bench = achieved / peak_bench
    efficiency_1 = achieved / peak_1
    cores = len(os.sched_getaffinity(0))

    agree_ok = max_diff <= AGREE_ATOL
    lin_ok = lin <= MAX_LINEARITY
    cache_ok = full_over_step >= MIN_CACHE_SPEEDUP
    ok = agree_ok and lin_ok and cache_ok
    L = prefix.shape[1]
    backbone = args.backbone + (f" ({args.qwen_preset})" if args.backbone == "qwen2" else "")

    print(f"model: {backbone} backbone, d_model {mcfg.d_model}, "
          f"{count_parameters(model) / 1e6:.2f} M parameters; torch threads {threads} "
          f"(default {default_threads})")
    print(f"batch: B = {B} windows of {len(scenes)} scenes ({', '.join(types)}), "
          f"spread over {n_windows} horizon-{TL} windows; A = {A} slots "
          f"(N_R = {batch.num_reactive}), {n_valid} valid agents ({n_valid / B:.1f} per "
          f"window); prefix {L} tokens; data {t_data:.1f} s")
    print(f"rollout T = {T}, greedy, rewards off  {t_off * 1e3:9.1f} ms  "
          f"{steps_all / t_off:10.0f} agent-steps/s (all {A} slots: {B} x {A} x {T}), "
          f"{steps_valid / t_off:8.0f} valid agent-steps/s  (median of {args.repeats})")
    print(f"rollout T = {T}, greedy, rewards on   {t_on * 1e3:9.1f} ms  "
          f"{steps_all / t_on:10.0f} agent-steps/s (all slots), "
          f"{steps_valid / t_on:8.0f} valid agent-steps/s")
    print(f"rewards share of the rollout time     {100 * reward_share:9.1f} %  "
          f"(on / off = {on_over_off:.3f}, median of paired repeats)")
    print(f"linearity time(T = {TL}) / time(T = {T})  {lin:9.3f}    target <= "
          f"{MAX_LINEARITY}: {verdict(lin_ok)}  ({t_short * 1e3:.1f} ms vs "
          f"{t_long * 1e3:.1f} ms, horizon-{TL} batch)")
    print(f"cached step (transition)              {t_step * 1e3:9.2f} ms  "
          f"({step_flops / 1e9:.3f} GFLOP)")
    print(f"re-encoding [prefix | agents] (full)  {t_full * 1e3:9.2f} ms  "
          f"({full_flops / 1e9:.3f} GFLOP, {L} + {A} tokens)")
    print(f"re-encoding / cached step             {full_over_step:9.2f} x  target >= "
          f"{MIN_CACHE_SPEEDUP:.0f}: {verdict(cache_ok)}  (median of {args.step_repeats} "
          f"paired repeats; FLOP ratio {full_flops / max(step_flops, 1):.2f})")
    print(f"cached vs re-encoded outputs          max |diff| {max_diff:.2e} on valid slots, "
          f"target <= {AGREE_ATOL:.0e}: {verdict(agree_ok)}")
    print(f"rollout FLOPs (T = {T}, rewards off)   {flops / 1e9:9.3f} GFLOP -> achieved "
          f"{achieved:.2f} GFLOP/s")
    print(f"matmul float32 {args.matmul_size}^2 ({default_threads} threads) "
          f"{peak:9.2f} GFLOP/s" + (f"  ({threads} threads: {peak_bench:.2f})"
                                     if threads != default_threads else ""))
    print(f"achieved / matmul                     {100 * efficiency:9.2f} %" + (
        f"  (/ {threads}-thread matmul: {100 * efficiency_bench:.2f} %)"
        if threads != default_threads else ""))
    print(f"achieved / 1-thread matmul            {100 * efficiency_1:9.2f} %  (1-thread matmul "
          f"{peak_1:.2f} GFLOP/s)")
    if comp is not None:
        print(f"compiled rollout: first call {comp['first_call_s']:.1f} s (compiling), then "
              f"{comp['compiled_ms']:.1f} ms vs eager {comp['eager_ms']:.1f} ms: "
              f"{comp['speedup']:.2f}x; states agree to {comp['max_state_diff']:.1e}")
    print(f"device {dev}; wall time {wall:.0f} s; load average {load_start:.2f} at the start, "
          f"{load_end:.2f} at the end, {cores} cores")
    if max(load_start, load_end) > cores and threads > 1:
        print(f"warning: the machine is busy (load above {cores} cores): {threads} OpenMP "
              "threads wait for each other at every op; compare with --threads 1")
    print("PASS" if ok else "MISS: " + "; ".join(why for bad, why in (
        (not lin_ok, "linearity"), (not cache_ok, "cache speed-up"),
        (not agree_ok, "cached step disagrees")) if bad))
    print(json.dumps({
        "bench": "rollout", "backbone": args.backbone,
        "qwen_preset": args.qwen_preset if args.backbone == "qwen2" else None,
        "d_model": mcfg.d_model, "parameters": count_parameters(model), "threads": threads,
        "default_threads": default_threads, "batch": B, "agents": A,
        "num_reactive": batch.num_reactive, "valid_agents": n_valid, "horizon": T,
        "long_horizon": TL, "prefix_tokens": L, "scenes": len(scenes), "repeats": args.repeats,
        "rollout_ms": round(t_off * 1e3, 2), "rollout_rewards_ms": round(t_on * 1e3, 2),
        "agent_steps_per_s": round(steps_all / t_off, 1),
        "valid_agent_steps_per_s": round(steps_valid / t_off, 1),
        "agent_steps_per_s_rewards": round(steps_all / t_on, 1),
        "valid_agent_steps_per_s_rewards": round(steps_valid / t_on, 1),
        "reward_share": round(reward_share, 4), "rewards_on_over_off": round(on_over_off, 4),
        "rollout_short_ms": round(t_short * 1e3, 2), "rollout_long_ms": round(t_long * 1e3, 2),
        "linearity": round(lin, 4), "linearity_target": MAX_LINEARITY, "linearity_pass": lin_ok,
        "step_ms": round(t_step * 1e3, 3), "full_ms": round(t_full * 1e3, 3),
        "cache_speedup": round(full_over_step, 3), "cache_speedup_target": MIN_CACHE_SPEEDUP,
        "cache_speedup_pass": cache_ok, "step_gflop": round(step_flops / 1e9, 4),
        "full_gflop": round(full_flops / 1e9, 4), "cache_max_abs_diff": max_diff,
        "cache_agree_pass": agree_ok, "rollout_gflop": round(flops / 1e9, 4),
        "achieved_gflops": round(achieved, 3), "matmul_gflops": round(peak, 2),
        "matmul_gflops_bench_threads": round(peak_bench, 2),
        "achieved_over_matmul": round(efficiency, 5),
        "achieved_over_matmul_bench_threads": round(efficiency_bench, 5),
        "matmul_gflops_1thread": round(peak_1, 2),
        "achieved_over_matmul_1thread": round(efficiency_1, 5), "device": str(dev),
        "compiled": None if comp is None else {k: round(v, 6) for k, v in comp.items()},
        "wall_s": round(wall, 1), "loadavg_start": round(load_start, 2),
        "loadavg_end": round(load_end, 2), "cores": cores, "pass": ok,
    }))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
