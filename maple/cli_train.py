"""`maple train`: the three training stages (registered on the `maple` app in maple/cli.py)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer


def train_command(
    stage: Annotated[str, typer.Option(
        help="pretrain, sft, dagger, rl or all (in that order; dagger only with dagger.steps "
             "> 0).")] = "all",
    config: Annotated[Path | None, typer.Option(
        help="TOML run config (e.g. configs/tiny.toml); defaults otherwise.")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a config key: --set sft.steps=50 (repeatable).")] = None,
    resume: Annotated[bool, typer.Option(
        help="Continue from the newest checkpoint of each stage's folder.")] = False,
    init: Annotated[Path | None, typer.Option(
        help="Checkpoint the first stage starts from: a checkpoint's .json or a run / stage "
             "folder (default: the previous stage's).")] = None,
    observer: Annotated[list[str] | None, typer.Option(
        help="Observer receiving rollout traces, 'package.module:Class' (repeatable).")] = None,
    log_rerun: Annotated[bool, typer.Option(
        "--log-rerun", help="Record rollout steps to <rerun-dir>/<run>.rrd (Rerun).")] = False,
    rerun_every: Annotated[int, typer.Option(
        help="With --log-rerun: log the first sample of every N-th batch.")] = 10,
    rerun_dir: Annotated[Path, typer.Option(
        help="With --log-rerun: folder of the recordings.")] = Path("recordings"),
    list_keys: Annotated[bool, typer.Option(
        "--list-keys", help="Print every config key with its doc and exit.")] = False,
    quiet: Annotated[bool, typer.Option(help="No per-stage log lines.")] = False,
) -> None:
    """Train MAPLE: pretraining, rollout SFT, DAgger (optional) and GRPO (each resumable;
    checkpoints in <out_dir>/<name>/)."""
    from maple.configio import field_docs
    from maple.fileio import atomic_write_text
    from maple.train.hooks import ObserverList, load_observer
    from maple.train.trainer import TrainConfig, load_train_config, train

    if list_keys:
        for key, doc in field_docs(TrainConfig).items():
            typer.echo(f"{key:40s} {doc}")
        return
    logging.basicConfig(level=logging.WARNING if quiet else logging.INFO,
                        format="[%(name)s] %(message)s", stream=sys.stderr)
    cfg = load_train_config(config, set_ or ())
    obs = [load_observer(s) for s in observer or ()]
    if log_rerun:
        from maple.errors import MapleInputError

        if rerun_every < 1:
            raise MapleInputError("must be at least 1", field="--rerun-every")
        if rerun_dir.exists() and not rerun_dir.is_dir():
            raise MapleInputError("exists and is not a folder", source=rerun_dir,
                                  field="--rerun-dir")
        # the Rerun logger lives in workbench/ and is imported lazily (maple/ never imports it)
        obs.append(load_observer("workbench.rerun.observer:RerunObserver", out_dir=str(rerun_dir),
                                 every=rerun_every))
        cfg = _with_trace_every(cfg)
    observers = ObserverList(obs)
    summary = train(cfg, stage, resume=resume, observers=observers, init=init)  # type: ignore[arg-type]
    for st, entry in summary["stages"].items():
        ev = entry.get("eval", {})
        line = ", ".join(f"{k.replace('eval_sample/', 'sampled ').replace('eval/', '')} {v:.3g}"
                         for k, v in ev.items()
                         if k in ("eval/ego_ade", "eval/cv_ade", "eval/reward/total",
                                  "eval/rollout/collision_rate", "eval_sample/reward/total"))
        typer.echo(f"{st}: {entry['steps']} steps -> {entry['checkpoint']}"
                   + (f" | held-out {line}" if line else ""))
    typer.echo(f"model: {summary['checkpoint']}")
    atomic_write_text(Path(summary["run_dir"]) / "summary.json", json.dumps(summary, indent=2))


def _with_trace_every(cfg):
    """With --log-rerun every step's trace goes to the observer, which keeps every N-th."""
    from dataclasses import replace

    return replace(cfg, trace_every=1)
