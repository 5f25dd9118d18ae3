"""`maple train`: the three training stages (registered on the `maple` app in maple/cli.py)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer


def train_command(
    stage: Annotated[str, typer.Option(help="pretrain, sft, rl or all (in that order).")] = "all",
    config: Annotated[Path | None, typer.Option(
        help="TOML run config (e.g. configs/tiny.toml); defaults otherwise.")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a config key: --set sft.steps=50 (repeatable).")] = None,
    resume: Annotated[bool, typer.Option(
        help="Continue from the newest checkpoint of each stage's folder.")] = False,
    init: Annotated[Path | None, typer.Option(
        help="Checkpoint the first stage starts from (default: the previous stage's).")] = None,
    observer: Annotated[list[str] | None, typer.Option(
        help="Observer receiving rollout traces, 'package.module:Class' (repeatable).")] = None,
    list_keys: Annotated[bool, typer.Option(
        "--list-keys", help="Print every config key with its doc and exit.")] = False,
    quiet: Annotated[bool, typer.Option(help="No per-stage log lines.")] = False,
) -> None:
    """Train MAPLE: pretraining, rollout SFT and GRPO (each resumable; checkpoints in
    <out_dir>/<name>/)."""
    from maple.configio import field_docs
    from maple.train.hooks import ObserverList, load_observer
    from maple.train.trainer import TrainConfig, load_train_config, train

    if list_keys:
        for key, doc in field_docs(TrainConfig).items():
            typer.echo(f"{key:40s} {doc}")
        return
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="[%(name)s] %(message)s", stream=sys.stderr)
    cfg = load_train_config(config, set_ or ())
    observers = ObserverList([load_observer(s) for s in observer or ()])
    summary = train(cfg, stage, resume=resume, observers=observers, init=init)  # type: ignore[arg-type]
    for st, entry in summary["stages"].items():
        ev = entry.get("eval", {})
        line = ", ".join(f"{k.split('/', 1)[1]} {v:.3g}" for k, v in ev.items()
                         if k in ("eval/ego_ade", "eval/cv_ade", "eval/reward/total",
                                  "eval/rollout/collision_rate", "eval_sample/reward/total"))
        typer.echo(f"{st}: {entry['steps']} steps -> {entry['checkpoint']}"
                   + (f" | held-out {line}" if line else ""))
    typer.echo(f"model: {summary['checkpoint']}")
    (Path(summary["run_dir"]) / "summary.json").write_text(json.dumps(summary, indent=2))
