"""The training loop every stage runs: seed, model, optimiser, resume, then step after step.

A stage supplies a ``step_fn(model, batch, step) -> StepOutput`` (forward pass and loss) and a
``batches(start_step)`` factory that yields this rank's batches from ``start_step`` on, the
same sequence every time (so a resumed run is the run it continues). The loop owns the rest:
the learning-rate schedule, backward, clipping, the optimizer step, metrics, observers,
checkpoints and resuming.

Step numbers: ``step`` is 0-based; ``step_fn``, traces and metric records carry the step that
produced them. A checkpoint's ``meta["step"]`` is the number of steps done (the next step to
run), and its name is ``step_<that number>``. A metrics record is written after step 0, after
every step with ``(step + 1) % log_every == 0`` and after the last step; it holds the means over
the steps since the previous record, averaged over ranks. With ``ckpt_every`` a multiple of
``log_every``, a resumed run writes the very records the uninterrupted run would have.
"""

from __future__ import annotations

import logging
import math
import random
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from maple.configio import config_to_dict
from maple.errors import MapleError, MapleInputError
from maple.train.checkpoint import (
    Checkpoint,
    apply_model_state,
    apply_optimizer_state,
    checkpoint_stem,
    clean_checkpoint_folder,
    keep_last,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_newest_good,
    restore_rng,
    save_checkpoint,
)
from maple.train.distributed import (
    DistInfo,
    TrainStep,
    all_reduce_mean,
    barrier,
    unwrap,
    wrap_ddp,
)
from maple.train.hooks import ObserverList, RunInfo, TraceInfo
from maple.train.metrics import Meter, MetricsWriter, trim_metrics
from maple.train.optim import build_optimizer, clip_grad, lr_at, set_lr

logger = logging.getLogger(__name__)

METRICS_FILE = "metrics.jsonl"


@dataclass(frozen=True)
class LoopConfig:
    """Optimisation and bookkeeping of one training stage (the paper's values as defaults)."""

    steps: int = 1000
    """Optimizer steps the stage trains to (a resumed run continues up to the same count)."""
    lr: float = 2e-4
    """Peak (base) learning rate of AdamW."""
    weight_decay: float = 0.01
    """AdamW decoupled weight decay on weight matrices (never biases, norms, embeddings)."""
    betas: tuple[float, float] = (0.9, 0.999)
    """AdamW moment decay rates (beta1, beta2)."""
    warmup_steps: int = 500
    """Linear warm-up steps before the cosine annealing."""
    min_lr_ratio: float = 1e-3
    """The cosine annealing ends at lr * min_lr_ratio."""
    grad_clip: float = 1.0
    """Clip the gradients' total L2 norm to this (0: no clipping, the norm is still logged)."""
    log_every: int = 10
    """Write a metrics record every this many steps (and after the first and the last)."""
    ckpt_every: int = 500
    """Save a checkpoint every this many steps (0: only at the end); always at the end."""
    keep_last: int = 3
    """Keep this many newest checkpoints in the output folder (0: keep all)."""
    seed: int = 0
    """Seed of torch, numpy and python RNGs (each rank adds its rank)."""
    progress: bool = True
    """Show a progress bar (main rank on a terminal only)."""
    ddp_find_unused: bool = False
    """Let DDP tolerate parameters that get no gradient in a step (slower)."""

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"lr must be a positive number, got {self.lr}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas must lie in [0, 1), got {self.betas}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"min_lr_ratio must lie in [0, 1], got {self.min_lr_ratio}")
        if self.grad_clip < 0:
            raise ValueError(f"grad_clip must be >= 0, got {self.grad_clip}")
        if self.log_every < 1:
            raise ValueError(f"log_every must be >= 1, got {self.log_every}")
        if self.ckpt_every < 0 or self.keep_last < 0:
            raise ValueError("ckpt_every and keep_last must be >= 0")


@dataclass
class StepOutput:
    """What a stage's ``step_fn`` returns for one step."""

    loss: Tensor
    """Scalar loss to minimise (with its graph)."""
    metrics: dict[str, float] = field(default_factory=dict)
    """Extra slash-named metrics of this step (e.g. ``loss/sft/plan``); same keys on all ranks."""
    traces: list[tuple[object, TraceInfo | Mapping[str, Any]]] = field(default_factory=list)
    """Rollout traces for the observers, each with a TraceInfo or a dict of some of its fields
    (``batch_index``, ``sample_indices``); stage, step and rank are filled in."""
    num_samples: int = 1
    """Samples in this rank's batch (for ``perf/samples_per_s``)."""


@dataclass
class LoopResult:
    """How a :func:`run_loop` call ended."""

    step: int
    """Steps done in total (resumed ones included)."""
    start_step: int
    """The step this call started from (0 unless resumed)."""
    metrics: dict[str, float]
    """The last metrics record (empty if none was written)."""
    checkpoint: Path | None
    """The newest checkpoint's JSON file."""
    losses: list[float]
    """This rank's loss at every step this call ran."""


class TrainingDiverged(MapleError):
    """The loss (or the gradient norm) became non-finite; nothing was saved for that step."""

    def __init__(self, what: str, step: int, stage: str, checkpoint: Path | None):
        self.step = step
        self.stage = stage
        self.checkpoint = checkpoint
        last = f"the last good checkpoint is {checkpoint}" if checkpoint else "no checkpoint yet"
        super().__init__(f"non-finite {what} at step {step} (stage {stage}); {last}")


StepFn = Callable[[nn.Module, Any, int], StepOutput]
BatchFactory = Callable[[int], Iterable[Any]]


def seed_everything(seed: int) -> None:
    """Seed python's ``random``, numpy's global RNG and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (code that uses the global RNG)
    torch.manual_seed(seed)


def run_loop(
    cfg: LoopConfig,
    model: nn.Module,
    step_fn: StepFn,
    batches: BatchFactory,
    *,
    out_dir: str | Path,
    stage: str,
    dist: DistInfo | None = None,
    observers: ObserverList | None = None,
    resume: bool | str | Path = False,
    meta: Mapping[str, Any] | None = None,
) -> LoopResult:
    """Train ``model`` for ``cfg.steps`` steps (see the module docstring).

    ``resume``: False starts from scratch (refused if ``out_dir`` already holds checkpoints);
    True continues from the newest good checkpoint in ``out_dir`` if there is one (a damaged
    newer one is skipped with a warning), else starts from scratch; a path names the checkpoint
    (or a folder of them). ``meta``
    goes into every checkpoint (put the full run config under ``"config"``).
    Raises :class:`TrainingDiverged` on a non-finite loss or gradient norm.
    """
    dist = dist or DistInfo()
    observers = observers if observers is not None else ObserverList()
    out_dir = Path(out_dir)
    meta = dict(meta or {})
    meta["config"] = config_to_dict(meta.get("config", cfg))  # a dataclass or a dict

    # Seed, model, optimiser.
    seed_everything(cfg.seed + dist.rank)
    model.to(dist.device)
    model.train()
    optimizer = build_optimizer(model, cfg.lr, cfg.weight_decay, cfg.betas)

    # Resume: model, optimizer, RNG and step from a checkpoint.
    if dist.is_main:
        clean_checkpoint_folder(out_dir)  # what crashed saves left behind
    found = _resume_from(resume, out_dir)
    if found is None and resume is False and latest_checkpoint(out_dir) is not None:
        raise MapleInputError(
            "the output folder already holds checkpoints of an earlier run: resume it, or "
            "train into another folder",
            source=out_dir,
        )
    start_step = 0
    last_ckpt = None
    if found is not None:
        start_step = _resume(found, model, optimizer, stage, cfg, dist)
        last_ckpt = found.path
    ddp_model = wrap_ddp(TrainStep(model), dist, find_unused_parameters=cfg.ddp_find_unused)

    metrics_path = out_dir / METRICS_FILE
    if dist.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        trim_metrics(metrics_path, stage, start_step)  # records a crashed run wrote past it
    writer = MetricsWriter(metrics_path, enabled=dist.is_main)
    run_id = str(meta.get("run_id", f"{out_dir.resolve().name}-{stage}"))
    if start_step > 0:  # a resumed run's recording says where its steps begin
        run_id = f"{run_id}.from_step_{start_step}"
    observers.on_start(
        RunInfo(
            stage=stage,
            run_id=run_id,
            out_dir=out_dir,
            rank=dist.rank,
            world_size=dist.world_size,
            start_step=start_step,
            total_steps=cfg.steps,
            config=dict(meta["config"]),
        )
    )
    show_bar = cfg.progress and dist.is_main and sys.stderr.isatty()
    bar = tqdm(
        total=cfg.steps,
        initial=start_step,
        desc=stage,
        unit="step",
        disable=not show_bar,
        dynamic_ncols=True,
    )
    meter = Meter()
    window = {"samples": 0, "seconds": 0.0, "data_s": 0.0}
    batch_iter = None
    losses: list[float] = []
    last_metrics: dict[str, float] = {}
    done = start_step
    try:
        batch_iter = iter(batches(start_step))
        for step in range(start_step, cfg.steps):
            t0 = time.perf_counter()
            lr = lr_at(step, cfg.lr, cfg.warmup_steps, cfg.steps, cfg.min_lr_ratio)
            set_lr(optimizer, lr)
            batch = next(batch_iter, _END)
            if batch is _END:
                raise MapleError(f"the batch iterator of stage {stage} ended at step {step}")
            data_s = time.perf_counter() - t0  # waiting for the batch (loader or building)
            if dist.device.type != "cpu" and hasattr(batch, "to"):
                batch = batch.to(dist.device, non_blocking=True)

            # Forward, check, backward, clip, update.
            out = step_fn(ddp_model, batch, step)
            loss = float(out.loss.detach())
            if not _finite_on_all_ranks(loss, dist):
                raise TrainingDiverged("loss", step, stage, last_ckpt)
            optimizer.zero_grad(set_to_none=True)
            out.loss.backward()
            grad_norm = clip_grad(model, cfg.grad_clip)
            if not math.isfinite(grad_norm):  # the same on every rank (DDP averaged grads)
                raise TrainingDiverged("gradient norm", step, stage, last_ckpt)
            optimizer.step()
            step_s = time.perf_counter() - t0
            losses.append(loss)

            # Traces, metrics, progress.
            for trace, info in out.traces:
                observers.on_trace(trace, _trace_info(info, stage, step, dist.rank))
            meter.update({f"loss/{stage}": loss, "opt/lr": lr, "opt/grad_norm": grad_norm})
            meter.update(out.metrics)
            meter.update({"perf/step_s": step_s, "perf/data_wait_s": data_s})
            window["samples"] += out.num_samples
            window["seconds"] += step_s
            window["data_s"] += data_s
            done = step + 1
            if step == 0 or done % cfg.log_every == 0 or done == cfg.steps:
                last_metrics = _log(step, stage, meter, window, dist, writer, observers,
                                    log_line=not show_bar)
                bar.set_postfix_str(
                    f"loss {last_metrics[f'loss/{stage}']:.4g}, "
                    f"{last_metrics['perf/samples_per_s']:.1f} samples/s, data wait "
                    f"{100 * last_metrics['perf/data_wait_share']:.0f}%, lr {lr:.2g}",
                    refresh=False)
            bar.update(1)

            # Checkpoint (main rank writes, the others wait).
            if (cfg.ckpt_every and done % cfg.ckpt_every == 0) or done == cfg.steps:
                last_ckpt = _save(out_dir, done, model, optimizer, meta, stage, cfg, dist)
    finally:
        if batch_iter is not None and hasattr(batch_iter, "close"):
            batch_iter.close()  # stops loader workers now
        bar.close()
        writer.close()
        observers.on_end()
    return LoopResult(
        step=done,
        start_step=start_step,
        metrics=last_metrics,
        checkpoint=last_ckpt,
        losses=losses,
    )


_END = object()


def _finite_on_all_ranks(value: float, dist: DistInfo) -> bool:
    ok = 1.0 if math.isfinite(value) else 0.0
    if dist.active:
        ok = float(all_reduce_mean(torch.tensor([ok], device=dist.device), dist)[0])
    return ok == 1.0


def _trace_info(
    info: TraceInfo | Mapping[str, Any] | None, stage: str, step: int, rank: int
) -> TraceInfo:
    if isinstance(info, TraceInfo):
        return info
    fields = {"stage": stage, "step": step, "rank": rank, **dict(info or {})}
    fields["sample_indices"] = tuple(int(i) for i in fields.get("sample_indices", ()))
    return TraceInfo(**fields)


def _log(
    step: int,
    stage: str,
    meter: Meter,
    window: dict[str, float],
    dist: DistInfo,
    writer: MetricsWriter,
    observers: ObserverList,
    log_line: bool = True,
) -> dict[str, float]:
    """Reduce the window's means over ranks, write them and tell the observers; a log line
    unless a progress bar shows the same (``log_line``)."""
    local = meter.means()
    seconds = max(window["seconds"], 1e-12)
    local["perf/samples_per_s"] = window["samples"] * dist.world_size / seconds
    local["perf/data_wait_share"] = window["data_s"] / seconds
    metrics = all_reduce_mean(local, dist)
    meter.reset()
    window["samples"], window["seconds"], window["data_s"] = 0, 0.0, 0.0
    writer.write(step, stage, metrics)
    if dist.is_main:
        observers.on_metrics(step, stage, metrics)
        if log_line:
            logger.info(
                "%s step %d: loss %.4g, lr %.3g, %.1f samples/s, data wait %.0f%%",
                stage,
                step,
                metrics[f"loss/{stage}"],
                metrics["opt/lr"],
                metrics["perf/samples_per_s"],
                100 * metrics["perf/data_wait_share"],
            )
    return metrics


def _save(
    out_dir: Path,
    done: int,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    meta: dict[str, Any],
    stage: str,
    cfg: LoopConfig,
    dist: DistInfo,
) -> Path:
    stem = checkpoint_stem(out_dir, done)
    path = stem.with_suffix(".json")
    if dist.is_main:
        ckpt_meta = {**meta, "stage": stage, "step": done, "loop": config_to_dict(cfg)}
        path = save_checkpoint(stem, unwrap(model).state_dict(), optimizer, ckpt_meta)
        keep_last(out_dir, cfg.keep_last)
    barrier(dist)
    return path


def _resume_from(resume: bool | str | Path, out_dir: Path) -> Checkpoint | None:
    """The checkpoint to resume from: with ``resume=True`` the newest good one in ``out_dir``
    (a damaged newer one is skipped with a warning; None when the folder holds none), with a
    folder its newest good one, with a file that checkpoint."""
    if resume is False or resume is None:
        return None
    folder = out_dir if resume is True else Path(resume)
    if resume is not True and not folder.is_dir():
        return load_checkpoint(folder)
    ckpt = load_newest_good(folder)
    if ckpt is None and list_checkpoints(folder):
        raise MapleInputError("every checkpoint in this folder is damaged (see the warnings "
                              "above); move them away to start from scratch", source=folder)
    if ckpt is None and resume is not True:
        raise MapleInputError("no checkpoint (step_*.json) in this folder", source=folder)
    if ckpt is None:
        logger.info("no checkpoint in %s: starting from scratch", out_dir)
    return ckpt


def _resume(
    ckpt: Checkpoint,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    stage: str,
    cfg: LoopConfig,
    dist: DistInfo,
) -> int:
    """Load model, optimizer and RNG state from ``ckpt``; returns the step to continue from."""
    path = ckpt.path
    saved_stage = ckpt.meta.get("stage")
    if saved_stage != stage:
        raise MapleInputError(
            f"checkpoint of stage {saved_stage!r} cannot resume stage {stage!r}",
            source=ckpt.path,
            field="meta.stage",
        )
    if ckpt.optim_state is None:
        raise MapleInputError(
            "checkpoint has no optimizer state, so training cannot resume from it",
            source=ckpt.path,
            field="optimizer",
        )
    apply_model_state(model, ckpt.model_state, ckpt.path)
    apply_optimizer_state(optimizer, ckpt.optim_state, ckpt.path)
    if dist.world_size == 1:
        restore_rng(ckpt)
    else:  # the checkpoint holds rank 0's RNG only: every rank re-seeds from (seed, rank, step)
        seed_everything(cfg.seed + dist.rank + 7919 * ckpt.step)
    if ckpt.step > cfg.steps:
        logger.warning("checkpoint %s is at step %d, past steps = %d", path, ckpt.step, cfg.steps)
    logger.info("resumed stage %s from %s at step %d", stage, ckpt.path, ckpt.step)
    return ckpt.step
