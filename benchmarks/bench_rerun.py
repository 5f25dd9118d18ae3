"""Cost of Rerun logging during training: SFT steps/s without logging, with `--log-rerun` at its
defaults (the first sample of every 10th batch) and logging every rollout step of every sample,
measured in one run on the same batches (alternating blocks, medians).

    .venv/bin/python benchmarks/bench_rerun.py [--blocks 3] [--steps 20] [--config FILE]

Target (issue 4): with the defaults, at most 10 % slower than without.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from maple.train.data import batch_stream, build_datasets
from maple.train.hooks import RunInfo, TraceInfo
from maple.train.optim import build_optimizer
from maple.train.stages import sft_step
from maple.train.trainer import build_model, load_train_config
from workbench.rerun.observer import RerunObserver
from workbench.rerun.rollout_logger import RolloutLogger


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/tiny.toml")
    ap.add_argument("--blocks", type=int, default=3)
    ap.add_argument("--steps", type=int, default=20, help="training steps per block")
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_train_config(args.config, ["data.scenes=8", "data.eval_scenes=0",
                                          "data.workers=1"])
    ds, _ = build_datasets(cfg.data, cfg.sample)
    scenes = {s.meta.scene_id: s for s in ds.scenes}
    torch.manual_seed(0)
    model = build_model(cfg).train()
    opt = build_optimizer(model, 1e-4, 0.01, (0.9, 0.999))
    stream = batch_stream(ds, cfg.data.batch_size, 0)(0)
    batches = [next(stream) for _ in range(args.steps)]
    tmp = Path(tempfile.mkdtemp(prefix="bench_rerun_"))

    def block(mode: str, k: int) -> float:
        obs = logger = None
        if mode == "default":
            obs = RerunObserver(out_dir=tmp, every=10, scenes=scenes)
            obs.on_start(RunInfo(stage="sft", run_id=f"default{k}", out_dir=tmp, rank=0,
                                 world_size=1, start_step=0, total_steps=args.steps, config={}))
        elif mode == "all":
            logger = RolloutLogger(tmp / f"all{k}.rrd")
        t0 = time.perf_counter()
        for i, b in enumerate(batches):
            loss, _, trace = sft_step(model, b, cfg.loss, cfg.stage)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tr = trace.detach()
            if obs is not None:
                obs.on_trace(tr, TraceInfo(stage="sft", step=i, batch_index=i,
                                           sample_indices=list(range(b.batch_size)), rank=0))
            if logger is not None:
                for s in range(b.batch_size):
                    logger.log_trace(tr, train_step=i, sample=s)
        wall = time.perf_counter() - t0
        if obs is not None:
            obs.on_end()
        if logger is not None:
            logger.close()
        return args.steps / wall

    block("off", -1)  # warm-up
    res: dict[str, list[float]] = {"off": [], "default": [], "all": []}
    for k in range(args.blocks):
        for mode in res:
            res[mode].append(block(mode, k))
    med = {m: statistics.median(v) for m, v in res.items()}
    ratio_default = med["default"] / med["off"]
    ratio_all = med["all"] / med["off"]
    print(f"SFT steps/s without logging        {med['off']:.3f}")
    print(f"SFT steps/s --log-rerun (every 10)  {med['default']:.3f}  "
          f"({(1 - ratio_default) * 100:+.1f} % slower; target <= 10 %: "
          f"{'PASS' if ratio_default >= 0.9 else 'MISS'})")
    print(f"SFT steps/s logging every step of every sample  {med['all']:.3f}  "
          f"({(1 - ratio_all) * 100:+.1f} % slower, batch {cfg.data.batch_size})")
    sizes = sorted(p.stat().st_size for p in tmp.glob("all*.rrd"))
    out = {"bench": "rerun", "steps_per_block": args.steps, "blocks": args.blocks,
           "batch": cfg.data.batch_size, "threads": torch.get_num_threads(),
           "steps_per_s_off": round(med["off"], 3), "steps_per_s_default": round(
               med["default"], 3), "steps_per_s_all": round(med["all"], 3),
           "slowdown_default": round(1 - ratio_default, 4),
           "slowdown_all": round(1 - ratio_all, 4),
           "bytes_per_block_all": sizes[len(sizes) // 2] if sizes else None,
           "pass": ratio_default >= 0.9}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
