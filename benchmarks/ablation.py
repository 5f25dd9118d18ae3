"""The ablation rows that apply at this scale, trained and evaluated in closed loop:

    .venv/bin/python benchmarks/ablation.py [--out runs/ablation] [--config configs/cpu.toml]
        [--suite b2d-lite] [--limit N] [--workers 2] [--set KEY=VALUE ...] [--rows a,b,...]
        [--base RUN]

The recipe (the config, e.g. ``configs/cpu.toml``) is pretraining -> rollout SFT -> DAgger ->
RL. Rows (``--rows`` picks some by key):

- ``sft``, ``dagger``, ``rl``: the recipe's own checkpoints after SFT, after the DAgger stage
  and after RL (one run, ``base``; ``--base RUN`` takes an existing run folder of the recipe
  instead of training it);
- ``t1``: no rollout (T = 1), through the DAgger stage (against ``dagger``);
- ``norecovery``: no recovery windows, through the DAgger stage (against ``dagger``);
- ``cvanchor``: the ego planner anchored on constant velocity instead of its route, through
  the DAgger stage (against ``dagger``);
- ``nolimits``: no speed limits on the map and route tokens, through the DAgger stage (against
  ``dagger``);
- ``g``: RL with the global reward alone (``w_vehicle = w_diversity = 0``), ``nodiv``: RL
  without the diversity reward (G + r), ``dsrl``: RL with the departures of README's table
  (the ego's own advantage, only the ego's latent sampled, the command's ego mode, ego costs
  for collisions, red lights and stop signs, no waiting cost near a leader or stop line):
  each from ``dagger``'s checkpoint (against ``rl``, the paper's form: the reward terms
  switched on in turn, G, + r, + D);
- ``single``: one behaviour planner for every reactive agent, the whole recipe (against
  ``rl``);
- ``nr0`` / ``nr2``: 0 or 2 reactive agents, the whole recipe (against ``rl``).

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
DS_RL = ["stage.rl_ego_advantage=true", "stage.rl_sample_reactive=false",
         'stage.rl_actions=["latent", "planner"]', "reward.ego_collision_cost=20",
         "reward.red_light_cost=10", "reward.stop_sign_cost=5", "reward.excuse_waiting=true"]
ROWS: dict[str, tuple[str, list[str], str]] = {
    # key: (label, overrides, what is trained: a stage of the base run, "through-dagger",
    # "all" (the whole recipe) or "rl-from-dagger")
    "sft": ("rollout SFT", [], "base:sft"),
    "dagger": ("rollout SFT + DAgger", [], "base:dagger"),
    "rl": ("rollout SFT + DAgger + RL (the recipe)", [], "base:rl"),
    "t1": ("no rollout (T = 1), SFT + DAgger", ["sample.horizon=1"], "through-dagger"),
    "norecovery": ("no recovery windows, SFT + DAgger", ["data.recovery.per_scene=0"],
                   "through-dagger"),
    "cvanchor": ("ego anchored on constant velocity, SFT + DAgger", ['model.ego_anchor="cv"'],
                 "through-dagger"),
    "nolimits": ("no speed limits in the input, SFT + DAgger",
                 ["model.speed_limit_input=false"], "through-dagger"),
    "g": ("RL with the global reward G only", ["reward.w_vehicle=0", "reward.w_diversity=0"],
          "rl-from-dagger"),
    "nodiv": ("RL with G + r (no diversity reward)", ["reward.w_diversity=0"],
              "rl-from-dagger"),
    "dsrl": ("RL with the ego's own advantage and DS-priced ego terms", DS_RL,
             "rl-from-dagger"),
    "single": ("single planner, the recipe", ["model.num_planners=1"], "all"),
    "nr0": ("0 reactive agents, the recipe", ["sample.num_reactive=0"], "all"),
    "nr2": ("2 reactive agents, the recipe", ["sample.num_reactive=2"], "all"),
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


def _stage_checkpoint(folder: Path) -> Path:
    """The newest good checkpoint of a stage folder."""
    from maple.train.checkpoint import resolve_checkpoint

    return resolve_checkpoint(folder)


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
    ap.add_argument("--base", default=None, help="an existing run folder of the recipe (its "
                    "sft / dagger / rl checkpoints) instead of training one")
    args = ap.parse_args()
    keys = [k for k in args.rows.split(",") if k]
    bad = [k for k in keys if k not in ROWS]
    if bad:
        sys.exit(f"error: unknown rows {bad}; choose from {list(ROWS)}")
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    ckpts: dict[str, str] = {}
    table: dict[str, dict] = {}

    def base_run() -> Path:  # the recipe's own run: the sft / dagger / rl rows, RL's start
        if args.base:
            return Path(args.base).resolve()
        train(out, "base", args.config, args.sets, "all")
        return out / "base"

    for key in keys:  # each row trained, evaluated and written before the next one starts
        label, over, what = ROWS[key]
        sets = [*args.sets, *over]
        if what.startswith("base:"):
            ckpts[key] = str(_stage_checkpoint(base_run() / what.split(":")[1]))
        elif what == "through-dagger":
            for st in ("pretrain", "sft", "dagger"):
                train(out, key, args.config, sets, st)
            ckpts[key] = str(_stage_checkpoint(out / key / "dagger"))
        elif what == "all":
            ckpts[key] = train(out, key, args.config, sets, "all")["checkpoint"]
        else:  # RL from the recipe's DAgger checkpoint
            start = _stage_checkpoint(base_run() / "dagger")
            ckpts[key] = train(out, key, args.config, sets, "rl", init=str(start))["checkpoint"]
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
