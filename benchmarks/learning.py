"""Learning check: train the tiny preset through pretrain -> SFT -> RL on generated scenes and
evaluate on held-out seeds after each stage.

    .venv/bin/python benchmarks/learning.py [--set key=value ...] [--out runs/learning]

Goals (issue 3), reported as measured whatever they turn out to be:
- after SFT, the ego's open-loop ADE over 3 s is at most 0.6x the constant-velocity baseline's;
- after RL, the mean total return on held-out scenes is higher than after SFT, and the rollout
  collision rate is not higher (both with the RL policy: sampled latents, the ego mode scorer
  and the planner selector, 4 rollouts per scene; the greedy figures are printed too).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from maple.train.trainer import load_train_config, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/tiny.toml")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="runs", help="folder of the run folder 'learning'")
    args = ap.parse_args()
    cfg = load_train_config(args.config, [f"out_dir={args.out}", "name=learning",
                                          *args.overrides])
    t0 = time.perf_counter()
    summary = train(cfg, "all", resume=True)
    wall = time.perf_counter() - t0
    ev = {st: e.get("eval", {}) for st, e in summary["stages"].items()}
    sft, rl = ev.get("sft", {}), ev.get("rl", {})
    rows = []
    for st in ("pretrain", "sft", "rl"):
        e = ev.get(st, {})
        if not e:
            continue
        rows.append(f"{st:9s} ego ADE {e['eval/ego_ade']:6.2f} m (CV {e['eval/cv_ade']:.2f}, "
                    f"ratio {e['eval/ade_ratio_vs_cv']:.2f}) | return greedy "
                    f"{e['eval/reward/total']:8.2f} sampled {e['eval_sample/reward/total']:8.2f} "
                    f"| collisions greedy {e['eval/rollout/collision_rate']:.3f} sampled "
                    f"{e['eval_sample/rollout/collision_rate']:.3f}")
    print("\n".join(rows))
    goals = {}
    if sft:
        goals["sft_ade_ratio_le_0.6"] = sft["eval/ade_ratio_vs_cv"] <= 0.6
    if sft and rl:
        goals["rl_return_gt_sft"] = (rl["eval_sample/reward/total"]
                                     > sft["eval_sample/reward/total"])
        goals["rl_collisions_not_higher"] = (rl["eval_sample/rollout/collision_rate"]
                                             <= sft["eval_sample/rollout/collision_rate"])
    for k, ok in goals.items():
        print(f"{k:28s} {'PASS' if ok else 'MISS'}")
    print(f"wall time {wall:.0f} s")
    out = {"bench": "learning", "config": args.config, "overrides": args.overrides,
           "wall_s": round(wall, 1), "goals": goals, "eval": ev}
    Path(cfg.run_dir, "learning.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
