"""``maple train``: the stage sequence pretrain -> sft -> (dagger) -> rl of a run
(:mod:`maple.train.runconfig`: the run configuration and loading a checkpoint).

Layout of a run folder ``<out_dir>/<name>/``: one folder per stage (``pretrain/``, ``sft/``,
``dagger/`` (with ``windows/``, the DAgger windows it trained on), ``rl/``) with its
checkpoints (``step_<n>.json`` + ``step_<n>.<hash>.safetensors``, see
:mod:`maple.train.checkpoint`) and ``metrics.jsonl``; ``model.json`` + its tensor file: the
newest finished stage's weights with the full run config (what ``maple eval`` and
``maple-workbench`` load, given the file or the run folder); ``eval.json``: the held-out
evaluation after each stage. A stage starts from the previous stage's final weights when they
exist (``rl`` also keeps a frozen copy of them as the reference policy for the KL term).
"""

from __future__ import annotations

import copy
import json
import logging
import os
from pathlib import Path

import torch

from maple.configio import config_to_dict
from maple.errors import MapleInputError
from maple.fileio import atomic_write_text
from maple.train.checkpoint import (
    Checkpoint,
    apply_model_state,
    load_checkpoint,
    load_newest_good,
    save_checkpoint,
)
from maple.train.data import batch_stream, build_datasets, eval_batches
from maple.train.distributed import DistInfo, StageCall, init_distributed, shutdown
from maple.train.evaluate import open_loop, rollout_eval
from maple.train.hooks import ObserverList, wants_trace
from maple.train.loop import StepOutput, run_loop, seed_everything
from maple.train.runconfig import (  # noqa: F401  (re-exported: the names users import)
    _EARLIER_DEFAULTS,
    STAGES,
    Stage,
    TrainConfig,
    _stored_config,
    build_model,
    find_checkpoint,
    load_model,
    load_train_config,
    upgrade_config,
)
from maple.train.stages import pretrain_step, rl_step, sft_step

logger = logging.getLogger(__name__)

def check_run_dir(cfg: TrainConfig) -> Path:
    """Create the run folder ``<out_dir>/<name>`` once every part is checked: an existing
    file in the way or a folder that cannot be written raises :class:`MapleInputError`
    (nothing is created then). Returns the run folder."""
    run = cfg.run_dir
    for p, key in ((Path(cfg.out_dir), "out_dir"), (run, "name")):
        if p.exists() and not p.is_dir():
            raise MapleInputError("exists and is not a folder", source=p, field=key)
    probe = run
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise MapleInputError(f"{probe} is not a writable folder", source=run, field="out_dir")
    try:
        run.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MapleInputError(f"cannot create the run folder ({e.strerror or e})", source=run,
                              field="out_dir") from None
    return run


def _detached(fn):
    """Wraps a stage step so that only the loss keeps its graph: under DDP with unused
    parameters, every tensor returned by forward counts as an output to back-propagate."""
    def run(model, *args, **kwargs):
        loss, terms, trace = fn(model, *args, **kwargs)
        return loss, {k: v.detach() if torch.is_tensor(v) else v for k, v in terms.items()}, \
            trace.detach()
    return run


def _stage_fn(stage: str, cfg: TrainConfig, ref_model=None, rank: int = 0,
              device: torch.device | str = "cpu"):
    sc, lc, rc = cfg.stage, cfg.loss, cfg.reward
    state: dict = {}
    k = max(1, sc.rl_inner_iters)
    # RL draws on the model's device (a CUDA rollout needs a CUDA generator)
    gen = torch.Generator(device=device).manual_seed(cfg.data.seed * 1000 + 7 + rank)

    def step_fn(model, batch, step: int) -> StepOutput:
        # through the loop's TrainStep (model here) so that a DDP wrapper sees the forward pass
        if stage == "pretrain":
            loss, terms, trace = model(StageCall(_detached(pretrain_step)), batch, lc, sc)
        elif stage in ("sft", "dagger"):
            loss, terms, trace = model(StageCall(_detached(sft_step)), batch, lc, sc)
        else:
            replay = old = None
            if k > 1 and step % k != 0 and "trace" in state:
                replay, old = state["trace"], state["old_logp"]
            loss, terms, trace = model(StageCall(_detached(rl_step)), batch, lc, sc, rc,
                                       ref_model=ref_model, generator=gen, replay=replay,
                                       old_logp=old)
            if k > 1 and replay is None:
                from maple.train.stages import rl_parts

                B, G, R = batch.batch_size, sc.rl_group_size, trace.horizon + 1
                state["trace"] = trace
                state["old_logp"] = {p: v.view(B, G, R) for p, v in rl_parts(trace, sc).items()}
        metrics = {f"loss/{stage}/{name}": float(v.detach() if torch.is_tensor(v) else v)
                   for name, v in terms.items()
                   if not name.startswith(("reward/", "rollout/", "descriptor/"))}
        metrics.update({name: float(v.detach() if torch.is_tensor(v) else v)
                        for name, v in terms.items()
                        if name.startswith(("reward/", "rollout/", "descriptor/"))})
        traces = []
        if cfg.trace_every and wants_trace(step, cfg.trace_every):
            traces.append((trace, {"batch_index": step,
                                            "sample_indices": list(range(batch.batch_size))}))
        return StepOutput(loss=loss, metrics=metrics, traces=traces,
                          num_samples=batch.batch_size)

    return step_fn


def evaluate(model, cfg: TrainConfig, held) -> dict[str, float]:
    """Open-loop ADE against constant velocity, and greedy / sampled rollout rewards."""
    if held is None or cfg.eval_limit <= 0:
        return {}
    batches = list(eval_batches(held, cfg.data.eval_batch_size, cfg.eval_limit))  # built once
    out = open_loop(model, batches)
    out.update(rollout_eval(model, batches, reward_config=cfg.reward))
    sc = cfg.stage
    samp = rollout_eval(model, batches, policy="sample", group_size=sc.rl_group_size,
                        ego_mode="scorer" if "mode" in sc.rl_actions else "command",
                        select_planners="planner" in sc.rl_actions, reward_config=cfg.reward)
    out.update({k.replace("eval/", "eval_sample/"): v for k, v in samp.items()})
    model.train()
    return out


def _write_json(path: Path, data: dict) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True))


def train(cfg: TrainConfig, stage: Stage = "all", *, resume: bool = False,
          observers: ObserverList | None = None, dist: DistInfo | None = None,
          init: str | Path | None = None) -> dict:
    """Runs ``stage`` (or all three in order). ``init``: a checkpoint to start the first stage
    from (default: the previous stage's weights in the run folder, if any). Returns a summary
    with the final checkpoint and the held-out evaluation of every stage run."""
    if stage not in (*STAGES, "all"):
        raise MapleInputError(f"unknown stage {stage!r} (valid: pretrain, sft, dagger, rl, "
                              "all)", field="--stage")
    if stage == "dagger" and cfg.dagger.steps <= 0:
        raise MapleInputError("the dagger stage has no steps: set dagger.steps",
                              field="--stage")
    run = check_run_dir(cfg)  # before anything is written
    own_dist = dist is None
    dist = dist or init_distributed(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    todo = ([st for st in STAGES if st != "dagger" or cfg.dagger.steps > 0] if stage == "all"
            else [stage])
    summary: dict = {"run_dir": str(run), "stages": {}}
    try:
        train_ds, held = build_datasets(cfg.data, cfg.sample)
        if observers is not None:  # observers that draw maps look scenes up by id
            lookup = {sc.meta.scene_id: sc for sc in train_ds.scenes}
            for o in observers.observers:
                if getattr(o, "scenes", False) is None:
                    o.scenes = lookup
        seed_everything(getattr(cfg, todo[0]).seed)  # the same initial weights on every rank
        model = build_model(cfg)
        meta = {"config": config_to_dict(cfg)}
        for st in todo:
            if init is not None and st == todo[0]:
                start = load_checkpoint(find_checkpoint(init))
            else:
                start = _previous(run, st)
            if start is not None:
                apply_model_state(model, start.model_state, source=start.path)
                logger.info("stage %s starts from %s", st, start.path)
            ref = None
            if st == "rl" and cfg.loss.kl_beta > 0:
                ref = copy.deepcopy(model).to(dist.device).eval()
                for p in ref.parameters():
                    p.requires_grad_(False)
            loop_cfg = getattr(cfg, st)
            if dist.world_size > 1 and not loop_cfg.ddp_find_unused:
                from dataclasses import replace

                loop_cfg = replace(loop_cfg, ddp_find_unused=True)  # heads idle in a stage
            repeat = cfg.stage.rl_inner_iters if st == "rl" else 1
            stage_ds = train_ds
            if st == "dagger":  # the policy as it stands drives; its drifts join the data
                stage_ds = train_ds.with_extra(_dagger_windows(cfg, run, train_ds, dist, start))
            batches = batch_stream(stage_ds, cfg.data.batch_size, cfg.data.seed, dist, repeat,
                                   workers=cfg.data.loader_workers, prefetch=cfg.data.prefetch,
                                   pin_memory=dist.device.type == "cuda")
            res = run_loop(loop_cfg, model, _stage_fn(st, cfg, ref, dist.rank, dist.device),
                           batches,
                           out_dir=run / st, stage=st, dist=dist, observers=observers,
                           resume=resume, meta={**meta, "run_id": f"{cfg.name}-{st}"})
            entry = {"checkpoint": str(res.checkpoint), "steps": res.step,
                     "final_metrics": res.metrics}
            if dist.is_main:
                entry["eval"] = evaluate(model, cfg, held)
                save_checkpoint(run / "model", model.state_dict(), None,
                                {**meta, "stage": st, "step": res.step})
                summary["stages"][st] = entry
                _write_json(run / "eval.json", _merge_eval(run / "eval.json", st, entry))
        summary["checkpoint"] = str(run / "model.json")
        return summary
    finally:
        if own_dist:
            shutdown(dist)


def _dagger_windows(cfg: TrainConfig, run: Path, train_ds, dist: DistInfo,
                    start: Checkpoint | None) -> list:
    """The DAgger stage's windows (:mod:`maple.eval.dagger`): the policy of checkpoint
    ``start`` (the SFT stage's) driven on the training scenes, branched and relabelled by the
    expert, written once to ``<run>/dagger/windows/`` (a resumed run reads them back). The
    main rank collects; the others wait for it."""
    from maple.data.recovery import WINDOWS_FILE, read_windows, write_windows

    folder = run / "dagger" / "windows"
    if start is None:
        raise MapleInputError("the dagger stage needs a trained policy: run sft first (or "
                              "give --init)", field="--stage")
    if cfg.data.source != "generator":
        raise MapleInputError("the dagger stage needs generated training scenes (the "
                              "generator's expert labels the drives)", field="data.source")
    if dist.is_main and not (folder / WINDOWS_FILE).is_file():
        from maple.eval.dagger import dagger_windows

        n = train_ds.num_base
        logger.info("dagger: driving %s in closed loop on %d training scenes", start.path, n)
        done = [0]

        def progress(_outcome) -> None:
            done[0] += 1
            if done[0] % 50 == 0 or done[0] == n:
                logger.info("dagger: %d / %d drives", done[0], n)

        wins = dagger_windows(str(start.path), train_ds.scenes[:n], train_ds.attempts,
                              cfg.data.dagger, cfg.sample, duration_s=cfg.data.duration_s,
                              trust_config=True, progress=progress)
        write_windows(folder, wins, {"checkpoint": str(start.path)})
        logger.info("dagger: %d windows from %d drives -> %s",
                    sum(len(w) for _, w in wins), n, folder)
    if dist.world_size > 1:
        from maple.train.distributed import barrier

        barrier(dist)
    return read_windows(folder, field="dagger")


def _previous(run: Path, stage: str) -> Checkpoint | None:
    """The newest good checkpoint of the stage before ``stage`` in this run folder, if any."""
    i = STAGES.index(stage)
    for prev in reversed(STAGES[:i]):
        ckpt = load_newest_good(run / prev)
        if ckpt is not None:
            return ckpt
    return None


def _merge_eval(path: Path, stage: str, entry: dict) -> dict:
    data = {}
    if path.is_file():
        try:
            data = json.loads(path.read_text())
        except ValueError:
            data = {}
    data[stage] = entry
    return data
