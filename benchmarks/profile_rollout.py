"""Where the time goes: ``torch.profiler`` tables of the workbench's rollout and the training
steps, and the number of dispatched ops per rollout frame.

Cases (``--case``, any of them, comma-separated):

- ``workbench``: the workbench's edit path, one scene window with every slot filled (41 agents,
  the scene of ``bench_workbench.py``), two setups batched as one rollout (B = 1, G = 2: the
  behaviour planners and the RL selector), the default model ``ModelConfig()``, greedy, with
  rewards, under ``torch.inference_mode``;
- ``sft``: one SFT step (teacher-forced rollout, losses, backward), batch 8, d_model 128;
- ``rl``: one GRPO step, 4 scenes x 4 rollouts.

Prints, per case, the median time of ``--repeats`` runs, the ops dispatched (aten calls seen
by a ``TorchDispatchMode``, per rollout frame for the workbench case) and the top ``--rows``
ops by self CPU time. Uses only the public entry points (``rollout``, ``sft_step``,
``rl_step``), so the same script profiles an older checkout (``PYTHONPATH=<tree>``), which is
how README's "before" tables were made.

    .venv/bin/python benchmarks/profile_rollout.py --threads 1 [--case workbench,sft,rl]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode

sys.path.insert(0, str(Path(__file__).resolve().parent))


class OpCount(TorchDispatchMode):
    """Counts the aten ops dispatched inside the block."""

    def __init__(self):
        super().__init__()
        self.n = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.n += 1
        return func(*args, **(kwargs or {}))


def workbench_case():
    from bench_workbench import dense_scene

    from maple.data.dataset import collate
    from maple.data.samples import make_sample
    from maple.rollout import rollout
    from workbench.session import default_model

    lm = default_model()
    scene, t = dense_scene(lm.sample, 1 + lm.sample.num_reactive + lm.sample.max_background)
    batch = collate([make_sample(scene, t, lm.sample)])
    G = 2
    po = torch.full((G, batch.num_reactive), -1, dtype=torch.long)
    kw = dict(group_size=G, policy="greedy", background="motion",
              ego_mode=torch.tensor([False, False]), select_planners=torch.tensor([False, True]),
              planner_override=po)

    def fn():
        with torch.inference_mode():
            rollout(lm.model, batch, **kw)

    frames = batch.rollout_steps.shape[1]
    return fn, frames, f"B = 1, G = {G}, {int(batch.agent_mask.sum())} slots filled"


def train_case(stage: str):
    from bench_train import make_batch

    from maple.data import SampleConfig
    from maple.losses import LossConfig
    from maple.model import MapleModel, ModelConfig
    from maple.train.optim import build_optimizer, clip_grad
    from maple.train.stages import StageConfig, rl_step, sft_step

    cfg = SampleConfig()
    B = 4 if stage == "rl" else 8
    batch = make_batch(B, 8, 0, cfg)
    torch.manual_seed(0)
    model = MapleModel(ModelConfig(d_model=128), cfg).train()
    opt = build_optimizer(model, lr=2e-4, weight_decay=0.01, betas=(0.9, 0.999))
    gen = torch.Generator().manual_seed(0)
    lc, sc = LossConfig(), StageConfig()

    def fn():
        if stage == "sft":
            loss, _, _ = sft_step(model, batch, lc, sc)
        else:
            loss, _, _ = rl_step(model, batch, lc, sc, generator=gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad(model, 1.0)
        opt.step()

    what = (f"batch {B}" + (f" x group {sc.rl_group_size}" if stage == "rl" else "")
            + ", d_model 128, forward + backward + AdamW")
    return fn, None, what


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="workbench,sft,rl")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rows", type=int, default=12, help="ops shown per table")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_start = os.getloadavg()[0]
    out = {"bench": "profile", "threads": args.threads}
    for case in [c for c in args.case.split(",") if c]:
        fn, frames, what = workbench_case() if case == "workbench" else train_case(case)
        for _ in range(2):
            fn()
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        with OpCount() as oc:
            fn()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            fn()
        ms = 1000 * statistics.median(times)
        per_frame = f", {oc.n / frames:.0f} per rollout frame" if frames else ""
        print(f"\n## {case}: {what}")
        print(f"median {ms:.1f} ms of {args.repeats}; {oc.n} ops dispatched{per_frame}")
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows,
                                        max_name_column_width=48))
        out[f"{case}_ms"] = round(ms, 2)
        out[f"{case}_ops"] = oc.n
        if frames:
            out[f"{case}_ops_per_frame"] = round(oc.n / frames, 1)
    out["loadavg_start"] = round(load_start, 2)
    out["loadavg_end"] = round(os.getloadavg()[0], 2)
    print(f"\nload average {out['loadavg_start']} at the start, {out['loadavg_end']} at the end")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
