"""Training throughput (samples/s) and peak memory of the pretraining, SFT and RL (GRPO) steps.

One training step = the stage loss (``maple.train.stages``: ``pretrain_step``, ``sft_step``,
``rl_step``), backward, gradient clipping to norm 1 and an AdamW step (as the trainer does),
on a fixed batch of windows spread over generated scenes of different scenario types (default
SampleConfig, BEV rasters on). Each stage is measured in a fresh subprocess of this script
(``--only pretrain|sft|rl``) so that its peak RSS (``getrusage(RUSAGE_SELF).ru_maxrss``, read at
the end) is its own; the increase is over the RSS right after building the model, the optimizer
and the batch. Prints figures, then one line of JSON with every figure.

    .venv/bin/python benchmarks/bench_train.py [--batch 8 --rl-batch 4 --group 4 --steps 5]
    .venv/bin/python benchmarks/bench_train.py --only sft   # one stage, one JSON line
    .venv/bin/python benchmarks/bench_train.py --threads 1 --base 23b33f3 --rounds 3

``--base REV`` also measures the code of git revision REV (checked out into a temporary
worktree, its own copy of this script run with that tree first on ``PYTHONPATH``), the two
interleaved stage by stage for ``--rounds`` rounds, and reports ``*_speedup_vs_base``: the
median over rounds of this code's samples/s over the base's, so that a slow patch of a shared
machine hits both sides.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from maple.data import SampleConfig, SceneWindowDataset, collate
from maple.losses import LossConfig
from maple.model import MapleModel, ModelConfig, count_parameters
from maple.scene.generator import generate_scene, list_scenario_types
from maple.train.optim import build_optimizer, clip_grad
from maple.train.stages import StageConfig, pretrain_step, rl_step, sft_step

STAGES = ("pretrain", "sft", "rl")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=8, help="samples per SFT and pretraining step")
    p.add_argument("--rl-batch", type=int, default=4, help="scenes per RL step")
    p.add_argument("--group", type=int, default=4, help="RL group size (rollouts per scene)")
    p.add_argument("--steps", type=int, default=3, help="timed steps per stage (median)")
    p.add_argument("--warmup", type=int, default=1, help="untimed steps before timing")
    p.add_argument("--model-d", type=int, default=128, help="d_model of the compact backbone")
    p.add_argument("--scenes", type=int, default=8, help="generated scenes (different types)")
    p.add_argument("--seed", type=int, default=0, help="scene and model seed")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu",
                   help="cpu or cuda (default: cuda when available; timings synchronise)")
    p.add_argument("--only", choices=STAGES, default=None,
                   help="measure one stage in this process (what the subprocesses run)")
    p.add_argument("--stages", default=",".join(STAGES),
                   help="comma-separated stages to measure (default: all three)")
    p.add_argument("--base", default=None,
                   help="a git revision to measure beside this code (interleaved rounds)")
    p.add_argument("--rounds", type=int, default=3,
                   help="with --base: interleaved rounds per stage (median of the ratios)")
    return p.parse_args(argv)


def rss_kib() -> int:
    """Current resident set size (KiB), from /proc/self/status."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def max_rss_kib() -> int:
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # KiB on Linux


def make_batch(n: int, scenes_n: int, seed: int, cfg: SampleConfig):
    types = list_scenario_types()
    pick = [types[int(i)] for i in np.linspace(0, len(types) - 1, scenes_n).round()]
    scenes = [generate_scene(t, seed + i) for i, t in enumerate(pick)]
    ds = SceneWindowDataset(scenes, cfg)
    idx = np.linspace(0, len(ds) - 1, n).round().astype(int)
    return collate([ds[int(i)] for i in idx]).validate()


def run_stage(args: argparse.Namespace) -> dict:
    """Times ``args.only`` in this process; returns its figures."""
    stage = args.only
    if args.threads:
        torch.set_num_threads(args.threads)
    rss_start = rss_kib()
    cfg = SampleConfig()
    dev = torch.device(getattr(args, "device", "cpu"))
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    B = args.rl_batch if stage == "rl" else args.batch
    batch = make_batch(B, args.scenes, args.seed, cfg).to(dev)
    torch.manual_seed(args.seed)
    mcfg = ModelConfig(d_model=args.model_d)
    model = MapleModel(mcfg, cfg).to(dev).train()
    optimizer = build_optimizer(model, lr=2e-4, weight_decay=0.01, betas=(0.9, 0.999))
    loss_cfg = LossConfig()
    stage_cfg = StageConfig(rl_group_size=args.group)
    gen = torch.Generator(device=dev).manual_seed(args.seed)
    fn = {"pretrain": lambda: pretrain_step(model, batch, loss_cfg, stage_cfg),
          "sft": lambda: sft_step(model, batch, loss_cfg, stage_cfg),
          "rl": lambda: rl_step(model, batch, loss_cfg, stage_cfg, generator=gen)}[stage]
    rss_built = rss_kib()
    max_built = max_rss_kib()

    def step() -> float:
        loss, _, _ = fn()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad(model, 1.0)
        optimizer.step()
        return float(loss.detach())

    losses = []
    for _ in range(args.warmup):
        losses.append(step())
    times = []
    for _ in range(args.steps):
        sync()
        t0 = time.perf_counter()
        losses.append(step())
        sync()
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    peak = max_rss_kib()
    out = {
        "stage": stage, "batch": B, "group": args.group if stage == "rl" else 1,
        "d_model": args.model_d, "parameters": count_parameters(model),
        "threads": torch.get_num_threads(), "steps": args.steps, "warmup": args.warmup,
        "device": str(dev),
        "step_ms": round(t * 1e3, 2), "step_ms_min": round(min(times) * 1e3, 2),
        "step_ms_max": round(max(times) * 1e3, 2), "samples_per_s": round(B / t, 3),
        "valid_agents": int(batch.agent_mask.sum()),
        "rss_start_mib": round(rss_start / 1024, 1),
        "rss_built_mib": round(rss_built / 1024, 1),
        "max_rss_built_mib": round(max_built / 1024, 1),
        "peak_rss_mib": round(peak / 1024, 1),
        "peak_increase_mib": round((peak - rss_built) / 1024, 1),
        "loss_first": round(losses[0], 4), "loss_last": round(losses[-1], 4),
        "finite": bool(all(np.isfinite(losses))),
    }
    if stage == "rl":
        out["scenes_per_s"] = out["samples_per_s"]
        out["rollouts_per_s"] = round(B * args.group / t, 3)
    return out


def child_argv(args: argparse.Namespace, stage: str, script: str | None = None) -> list[str]:
    return [sys.executable, script or __file__, "--only", stage, "--batch", str(args.batch),
            "--rl-batch", str(args.rl_batch), "--group", str(args.group),
            "--steps", str(args.steps), "--warmup", str(args.warmup),
            "--model-d", str(args.model_d), "--scenes", str(args.scenes),
            "--seed", str(args.seed), "--threads", str(args.threads)] + (
                ["--device", args.device] if args.device != "cpu" else [])


def describe(r: dict) -> str:
    s = r["stage"]
    if s == "rl":
        rate = (f"{r['scenes_per_s']:7.2f} scenes/s, {r['rollouts_per_s']:7.2f} rollouts/s "
                f"(batch {r['batch']} x group {r['group']})")
    else:
        rate = f"{r['samples_per_s']:7.2f} samples/s (batch {r['batch']})"
    return (f"{s:<9} {r['step_ms']:9.1f} ms/step (min {r['step_ms_min']:.0f}, max "
            f"{r['step_ms_max']:.0f}; median of {r['steps']})  {rate}\n"
            f"{'':<9} peak RSS {r['peak_rss_mib']:7.1f} MiB, +{r['peak_increase_mib']:.1f} MiB "
            f"over {r['rss_built_mib']:.1f} MiB after building model, optimizer and batch; "
            f"loss {r['loss_first']:.3f} -> {r['loss_last']:.3f}")


def run_child(argv: list[str], stage: str, tree: Path | None = None) -> dict:
    """One stage measured in a subprocess (``tree``: the checkout imported first)."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.run(argv, capture_output=True, text=True, env=env,
                       cwd=str(tree) if tree is not None else None)
    if p.returncode != 0:
        sys.stderr.write(p.stdout + p.stderr)
        raise SystemExit(f"stage {stage} failed (exit {p.returncode})"
                         + (f" in the base tree {tree}" if tree is not None else ""))
    return json.loads(p.stdout.strip().splitlines()[-1])


def base_tree(rev: str) -> Path:
    """A temporary detached worktree of ``rev`` of this repository."""
    repo = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="maple-base-"))
    tree = tmp / "tree"
    p = subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(tree), rev],
                       capture_output=True, text=True)
    if p.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise SystemExit(f"--base {rev}: git worktree add failed: {p.stderr.strip()}")
    return tree


def remove_tree(tree: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)],
                   capture_output=True, text=True)
    shutil.rmtree(tree.parent, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.only:
        print(json.dumps(run_stage(args)))
        return 0
    stages = [s for s in args.stages.split(",") if s]
    bad = set(stages) - set(STAGES)
    if bad:
        raise SystemExit(f"--stages: unknown {sorted(bad)} (valid: {', '.join(STAGES)})")
    results: dict[str, dict] = {}
    base: dict[str, dict] = {}
    ratios: dict[str, list[float]] = {s: [] for s in stages}
    load_start = os.getloadavg()[0]
    t_start = time.perf_counter()
    tree = base_tree(args.base) if args.base else None
    try:
        for stage in stages:
            if tree is None:
                results[stage] = run_child(child_argv(args, stage), stage)
                continue
            heads, bases = [], []
            for _ in range(max(1, args.rounds)):
                heads.append(run_child(child_argv(args, stage), stage))
                script = str(tree / "benchmarks" / "bench_train.py")
                bases.append(run_child(child_argv(args, stage, script), stage, tree))
                ratios[stage].append(heads[-1]["samples_per_s"] / bases[-1]["samples_per_s"])
            pick = lambda rs: sorted(rs, key=lambda r: r["step_ms"])[len(rs) // 2]  # noqa: E731
            results[stage], base[stage] = pick(heads), pick(bases)
    finally:
        if tree is not None:
            remove_tree(tree)
    wall = time.perf_counter() - t_start
    load_end = os.getloadavg()[0]
    cores = len(os.sched_getaffinity(0))
    r0 = results[stages[0]]
    print(f"model: compact backbone, d_model {args.model_d}, {r0['parameters'] / 1e6:.2f} M "
          f"parameters; torch threads {r0['threads']}; forward + backward + clip + AdamW; "
          f"each stage in a fresh subprocess ({wall:.0f} s in all)")
    for stage in stages:
        print(describe(results[stage]))
        if stage in base:
            b = base[stage]
            sp = statistics.median(ratios[stage])
            print(f"{'':<9} base {args.base}: {b['step_ms']:.1f} ms/step, "
                  f"{b['samples_per_s']:.2f} samples/s -> speed-up {sp:.2f}x (median of "
                  f"{len(ratios[stage])} interleaved rounds: "
                  f"{', '.join(f'{r:.2f}' for r in ratios[stage])})")
    print(f"load average {load_start:.2f} at the start, {load_end:.2f} at the end, "
          f"{cores} cores")
    if max(load_start, load_end) > cores and r0["threads"] > 1:
        print(f"warning: the machine is busy (load above {cores} cores): {r0['threads']} "
              "OpenMP threads wait for each other at every op; compare with --threads 1")
    ok = all(r["finite"] for r in results.values())
    print("PASS" if ok else "FAIL: non-finite loss")
    flat = {"bench": "train", "d_model": args.model_d, "parameters": r0["parameters"],
            "threads": r0["threads"], "steps": args.steps, "wall_s": round(wall, 1),
            "loadavg_start": round(load_start, 2), "loadavg_end": round(load_end, 2),
            "cores": cores, "base": args.base}
    for stage, r in results.items():
        for k, v in r.items():
            if k not in ("stage", "d_model", "parameters", "threads", "steps"):
                flat[f"{stage}_{k}"] = v
        if stage in base:
            flat[f"{stage}_base_samples_per_s"] = base[stage]["samples_per_s"]
            flat[f"{stage}_base_step_ms"] = base[stage]["step_ms"]
            flat[f"{stage}_speedup_vs_base"] = round(statistics.median(ratios[stage]), 3)
    for stage, key in (("sft", "sft_samples_per_s"), ("rl", "rl_scenes_per_s")):
        if stage in results:
            flat[key] = results[stage]["samples_per_s"]
    flat["pass"] = ok
    print(json.dumps(flat))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
