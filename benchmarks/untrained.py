"""The floor a learned planner starts from: an untrained model of a preset saved as a
checkpoint (its decoders start near their anchors, :data:`maple.model.planner.OUTPUT_INIT_SCALE`),
to drive in closed loop with ``maple eval`` (one row per ego anchor: the route-following
profile or constant velocity).

    .venv/bin/python benchmarks/untrained.py --config configs/cpu.toml --out runs/untrained \\
        --set model.ego_anchor=cv --name cv
    .venv/bin/maple eval --checkpoint runs/untrained/cv --suite b2d-lite --workers 2

Writes ``<out>/<name>/model.json`` (+ its tensor file), a run folder ``maple eval`` accepts.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from maple.configio import config_to_dict
from maple.train.checkpoint import save_checkpoint
from maple.train.trainer import build_model, load_train_config


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/cpu.toml")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="runs/untrained")
    ap.add_argument("--name", default="untrained")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cfg = load_train_config(args.config, [*args.overrides, f"name={args.name}",
                                          f"out_dir={args.out}"])
    torch.manual_seed(args.seed)
    model = build_model(cfg)
    path = save_checkpoint(Path(args.out) / args.name / "model", model.state_dict(), None,
                           {"config": config_to_dict(cfg), "stage": "untrained", "step": 0})
    print(f"wrote {path} (untrained, ego anchor {cfg.model.ego_anchor!r}, seed {args.seed})")
    return path


if __name__ == "__main__":
    main()
