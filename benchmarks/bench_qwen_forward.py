"""Latency of one MAPLE forward pass (rollout off, batch 1) with the Qwen2.5-1.5B preset and 8
planners, the measurement of the paper's appendix "Inference Computation Analysis" (487.7 ms
mean on one H100: 10 warm-up batches, 50 timed, torch.cuda.synchronize()).

    .venv/bin/python benchmarks/bench_qwen_forward.py [--device cuda] [--dtype bfloat16]

Random weights (nothing is downloaded); the timing covers encoding (raster CNN + Q-Former, map,
text, route), the backbone over the prefix and one agent step, and every head and planner
decode of the single-step path (``MapleModel.forward``). Prints mean / p50 / p90 and a JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from maple.data.config import SampleConfig
from maple.data.dataset import SceneWindowDataset, collate
from maple.model import MapleModel, ModelConfig, count_parameters
from maple.rollout import rollout
from maple.scene.generator import generate_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--dtype", default="bfloat16" if torch.cuda.is_available() else "float32")
    ap.add_argument("--preset", default="qwen2.5-1.5b")
    ap.add_argument("--warmup", type=int, default=10)
    ap.add_argument("--iters", type=int, default=50)
    args = ap.parse_args()
    dev = torch.device(args.device)
    dtype = getattr(torch, args.dtype)
    data = SampleConfig()
    cfg = ModelConfig(backbone="qwen2", qwen_preset=args.preset, num_planners=8, d_model=256,
                      image_tokens=32, det_queries=64, map_queries=64)
    torch.manual_seed(0)
    model = MapleModel(cfg, data).to(dev, dtype).eval()
    ds = SceneWindowDataset([generate_scene("SignalizedJunctionLeftTurn", 0)], data)
    batch = collate([ds[len(ds) // 2]]).to(dev)
    for name in ("history", "rollout", "future", "dyn", "perceived", "route", "ref_route",
                 "map_points", "map_left", "map_right", "edge_points", "size"):
        setattr(batch, name, getattr(batch, name).to(dtype))
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    times = []
    with torch.no_grad():
        for i in range(args.warmup + args.iters):
            sync()
            t = time.perf_counter()
            rollout(model, batch, horizon=0, policy="greedy", rewards=False)
            sync()
            if i >= args.warmup:
                times.append((time.perf_counter() - t) * 1000)
    times.sort()
    res = {"bench": "qwen_forward", "device": str(dev), "gpu": (torch.cuda.get_device_name(dev)
           if dev.type == "cuda" else None), "dtype": args.dtype, "preset": args.preset,
           "planners": 8, "parameters": count_parameters(model), "iters": args.iters,
           "mean_ms": round(statistics.mean(times), 2), "p50_ms": round(times[len(times) // 2], 2),
           "p90_ms": round(times[int(0.9 * (len(times) - 1))], 2), "paper_mean_ms_h100": 487.7}
    print(f"{args.preset} + 8 planners on {res['gpu'] or 'CPU'} ({args.dtype}): mean "
          f"{res['mean_ms']} ms, p50 {res['p50_ms']} ms, p90 {res['p90_ms']} ms "
          f"(paper: 487.7 ms on an H100); {res['parameters'] / 1e9:.2f} B parameters")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
