"""``maple train``: the run configuration and the stage sequence pretrain -> sft -> rl.

Layout of a run folder ``<out_dir>/<name>/``: one folder per stage (``pretrain/``, ``sft/``,
``rl/``) with its checkpoints (``step_<n>.json`` + ``step_<n>.<hash>.safetensors``, see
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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch

from maple.configio import config_from_dict, config_to_dict, load_config
from maple.data.config import SampleConfig
from maple.errors import MapleInputError
from maple.fileio import atomic_write_text
from maple.losses import LossConfig
from maple.model import MapleModel, ModelConfig
from maple.rewards import RewardConfig
from maple.train.checkpoint import (
    Checkpoint,
    apply_model_state,
    check_model_state,
    list_checkpoints,
    load_checkpoint,
    load_newest_good,
    read_checkpoint_meta,
    resolve_checkpoint,
    save_checkpoint,
)
from maple.train.data import DataConfig, batch_stream, build_datasets, eval_batches
from maple.train.distributed import DistInfo, StageCall, init_distributed, shutdown
from maple.train.evaluate import open_loop, rollout_eval
from maple.train.hooks import ObserverList, wants_trace
from maple.train.loop import LoopConfig, StepOutput, run_loop, seed_everything
from maple.train.stages import StageConfig, pretrain_step, rl_step, sft_step
from maple.train.trust import check_untrusted_config

logger = logging.getLogger(__name__)

STAGES = ("pretrain", "sft", "rl")
Stage = Literal["pretrain", "sft", "rl", "all"]


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run (``configs/*.toml``; every field can be set with ``--set``)."""

    name: str = "run"
    """Run name: the run folder is <out_dir>/<name>."""
    out_dir: str = "runs"
    """Folder that holds the run folders."""
    device: str = "auto"
    """'auto' (CUDA when available), 'cpu' or 'cuda'."""
    threads: int = 0
    """torch CPU threads (0: torch's default)."""
    trace_every: int = 10
    """Hand a rollout trace to the observers every n-th step (0: never)."""
    eval_limit: int = 256
    """Held-out windows evaluated after each stage (0: no evaluation)."""
    data: DataConfig = field(default_factory=DataConfig)
    sample: SampleConfig = field(default_factory=SampleConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    stage: StageConfig = field(default_factory=StageConfig)
    pretrain: LoopConfig = field(default_factory=lambda: LoopConfig(steps=200))
    sft: LoopConfig = field(default_factory=lambda: LoopConfig(steps=400))
    rl: LoopConfig = field(default_factory=lambda: LoopConfig(steps=100, lr=1e-4))

    def __post_init__(self) -> None:
        name = self.name
        if (not name or name in (".", "..") or any(c in name for c in "/\\\0")
                or len(name) > MAX_NAME_CHARS):
            raise MapleInputError(
                f"must be a single folder name (no '/', '\\', NUL, not '.' or '..', at most "
                f"{MAX_NAME_CHARS} characters), got {name[:80]!r}", field="name")
        if not self.out_dir or "\0" in self.out_dir:
            raise MapleInputError(f"must be a folder path, got {self.out_dir[:80]!r}",
                                  field="out_dir")

    @property
    def run_dir(self) -> Path:
        return Path(self.out_dir) / self.name


MAX_NAME_CHARS = 200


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


def load_train_config(path: str | Path | None, overrides: Sequence[str] = ()) -> TrainConfig:
    """The run config of a TOML file (None: the defaults) with ``--set`` overrides."""
    return load_config(TrainConfig, path, overrides)


def build_model(cfg: TrainConfig) -> MapleModel:
    return MapleModel(cfg.model, cfg.sample)


# Options added after checkpoints were written: a stored config without the key was trained
# with the value given here (the privileged inputs before issue 11), not with today's default.
_EARLIER_DEFAULTS = {"model": {"behavior_input": True, "light_input": True,
                               "speed_limit_input": False, "ego_anchor": "cv"},
                     "sample": {"route_source": "driven"}}


def upgrade_config(raw: dict) -> dict:
    """A checkpoint's stored run config with the options it predates set to what it was
    trained with (:data:`_EARLIER_DEFAULTS`); a new dict, ``raw`` is left alone."""
    out = dict(raw)
    for section, keys in _EARLIER_DEFAULTS.items():
        sec = out.get(section)
        if isinstance(sec, dict):
            out[section] = {**{k: v for k, v in keys.items() if k not in sec}, **sec}
        elif sec is None and section == "sample":
            out[section] = dict(keys)
    return out


def load_model(path: str | Path, device: str | torch.device = "cpu", *,
               trust_config: bool = False) -> tuple[MapleModel, TrainConfig]:
    """A model and its run config from a checkpoint: ``model.json``, any stage checkpoint, or a
    folder (:func:`find_checkpoint`); the checkpoint carries its own config, so no other file is
    needed. Unless ``trust_config``, a config beyond the limits of :mod:`maple.train.trust` is
    refused before anything is built or the tensors are read."""
    json_path = find_checkpoint(path)
    raw = read_checkpoint_meta(json_path).get("config")
    cfg = _stored_config(raw, json_path)
    if not trust_config:
        check_untrusted_config(cfg, json_path)
    ckpt = load_checkpoint(json_path)
    if ckpt.meta.get("config") != raw:
        raise MapleInputError("the checkpoint changed while it was being loaded", source=json_path)
    if not cfg.model.qwen_path:  # names and shapes first, on the meta device (no memory)
        with torch.device("meta"):
            check_model_state(build_model(cfg), ckpt.model_state, json_path)
    model = build_model(cfg)
    apply_model_state(model, ckpt.model_state, source=json_path)
    return model.to(device).eval(), cfg


def _stored_config(raw: object, source: Path) -> TrainConfig:
    if not isinstance(raw, dict) or "model" not in raw:
        raise MapleInputError("checkpoint has no run config (meta.config)", source=source)
    return config_from_dict(TrainConfig, upgrade_config(raw), source=f"{source}: meta.config")


def find_checkpoint(path: str | Path) -> Path:
    """The checkpoint JSON ``path`` names: a checkpoint's stem, JSON or tensor file; a run
    folder (its ``model.json``, else the newest good checkpoint of its last stage folder with
    one); a stage folder (its newest good checkpoint)."""
    path = Path(path)
    if path.is_dir() and not (path / "model.json").is_file() and not list_checkpoints(path):
        for st in reversed(STAGES):
            if list_checkpoints(path / st):
                return resolve_checkpoint(path / st)
    return resolve_checkpoint(path)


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
        elif stage == "sft":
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
        raise MapleInputError(f"unknown stage {stage!r} (valid: pretrain, sft, rl, all)",
                              field="--stage")
    run = check_run_dir(cfg)  # before anything is written
    own_dist = dist is None
    dist = dist or init_distributed(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    todo = list(STAGES) if stage == "all" else [stage]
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
            batches = batch_stream(train_ds, cfg.data.batch_size, cfg.data.seed, dist, repeat,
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
