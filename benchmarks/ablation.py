"""The paper's ablation rows that apply at this scale, trained and evaluated in closed loop:

    .venv/bin/python benchmarks/ablation.py [--out runs/ablation] [--config configs/cpu.toml]
        [--suite b2d-lite] [--limit N] [--workers 2] [--set KEY=VALUE ...] [--rows a,b,...]

Rows (``--rows`` picks some by key):

- ``t1``: no rollout (T = 1), pretraining + SFT;
- ``sft``: rollout SFT (T as in the config), pretraining + SFT;
- ``rl``: rollout SFT + GRPO (the config's N_R reactive agents, multi-planner, diversity on),
  from ``sft``'s checkpoint;
- ``single``: one behaviour planner for every reactive agent, SFT + RL;
- ``nodiv``: RL without the diversity reward (``reward.w_diversity = 0``: G + r), from
  ``sft``'s checkpoint;
- ``g``: RL with the global reward alone (``w_vehicle = w_diversity = 0``), from ``sft``'s
  checkpoint (with ``nodiv`` and ``rl``: the reward terms switched on in turn, G, + r, + D);
- ``nr0`` / ``nr2``: 0 or 2 reactive agents, SFT + RL.

Every row runs the real entry points (``maple train`` then ``maple eval``) in subprocesses,
with the config plus the row's overrides plus ``--set`` (for budgets: ``--set sft.steps=1500``).
Runs are resumed when their checkpoints exist, so an interrupted ablation continues. Prints and
writes ``<out>/ablation.json`` and ``<out>/ablation.md`` (the paper's table layout).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
ROWS: dict[str, tuple[str, list[str], str]] = {
    # key: (label, overrides, what is trained)
    "t1": ("no rollout (T = 1), SFT", ["sample.horizon=1"], "sft"),
    "sft": ("rollout SFT", [], "sft"),
    "rl": ("rollout SFT + RL", [], "rl-from-sft"),
    "single": ("single planner, SFT + RL", ["model.num_planners=1"], "rl"),
    "g": ("SFT + RL, global reward G only", ["reward.w_vehicle=0", "reward.w_diversity=0"],
          "rl-from-sft"),
    "nodiv": ("SFT + RL, G + r (no diversity reward)", ["reward.w_diversity=0"], "rl-from-sft"),
    "nr0": ("0 reactive agents, SFT + RL", ["sample.num_reactive=0"], "rl"),
    "nr2": ("2 reactive agents, SFT + RL", ["sample.num_reactive=2"], "rl"),
}


def run(cmd: list[str]) -> None:
    print("$", " ".join(cmd), flush=True)
    r = subprocess.run(cmd)
    if r.returncode != 0:
        sys.exit(f"error: {cmd[0]} failed ({r.returncode})")


def train(out: Path, name: str, config: str, sets: list[str], stage: str,
          init: str | None = None) -> dict:
    cmd = [str(BIN / "maple"), "train", "--stage", stage, "--config", config, "--resume",
           "--quiet", "--set", f"out_dir={out}", "--set", f"name={name}"]
    for s in sets:
        cmd += ["--set", s]
    if init:
        cmd += ["--init", init]
    run(cmd)
    return json.loads((out / name / "summary.json").read_text())


def _write(out: Path, args: argparse.Namespace, ckpts: dict, table: dict) -> str:
    from maple.eval.metrics import markdown_table

    md = markdown_table(table)
    doc = {"suite": args.suite, "limit": args.limit, "config": args.config, "sets": args.sets,
           "checkpoints": ckpts, "rows": table}
    for path, text in ((out / "ablation.json", json.dumps(doc, indent=1)),
                       (out / "ablation.md", md + "\n")):
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return md


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument("--config", default="configs/cpu.toml")
    ap.add_argument("--suite", default="b2d-lite")
    ap.add_argument("--limit", type=int, default=None, help="routes of the suite")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--rows", default=",".join(ROWS))
    args = ap.parse_args()
    keys = [k for k in args.rows.split(",") if k]
    bad = [k for k in keys if k not in ROWS]
    if bad:
        sys.exit(f"error: unknown rows {bad}; choose from {list(ROWS)}")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ckpts: dict[str, str] = {}
    table: dict[str, dict] = {}
    for key in keys:  # each row trained, evaluated and written before the next one starts
        label, over, what = ROWS[key]
        sets = [*args.sets, *over]
        if what == "sft":
            s = train(out, key, args.config, sets, "pretrain")
            s = train(out, key, args.config, sets, "sft")
            ckpts[key] = s["checkpoint"]
        elif what == "rl":
            s = train(out, key, args.config, sets, "all")
            ckpts[key] = s["checkpoint"]
        else:  # RL from the plain rollout-SFT checkpoint
            base = train(out, "sft", args.config, args.sets, "pretrain")
            base = train(out, "sft", args.config, args.sets, "sft")
            s = train(out, key, args.config, sets, "rl", init=base["checkpoint"])
            ckpts[key] = s["checkpoint"]
        ev = out / "eval" / key
        if not (ev / "results.json").exists():  # an interrupted ablation keeps finished rows
            cmd = [str(BIN / "maple"), "eval", "--checkpoint", ckpts[key], "--suite", args.suite,
                   "--workers", str(args.workers), "--out", str(ev), "--name", label]
            if args.limit:
                cmd += ["--limit", str(args.limit)]
            run(cmd)
        table[label] = json.loads((ev / "results.json").read_text())["summary"]
        md = _write(out, args, ckpts, table)
    print(md)


if __name__ == "__main__":
    main()
