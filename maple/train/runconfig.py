"""The run configuration of ``maple train`` and how a checkpoint becomes a model again.

:class:`TrainConfig` is a whole run (``configs/*.toml``; every field can be set with
``--set``); :func:`load_model` builds the model a checkpoint (``model.json`` of a run, any
stage checkpoint, or a run folder: :func:`find_checkpoint`) describes, with the inputs it was
trained with (:func:`upgrade_config`). This module depends on the configs and the checkpoint
format only, not on the training loop (:mod:`maple.train.trainer`), so that the evaluation and
the workbench load checkpoints without importing it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch

from maple.configio import config_from_dict, load_config
from maple.data.config import SampleConfig
from maple.errors import MapleInputError
from maple.losses import LossConfig
from maple.model import MapleModel, ModelConfig
from maple.rewards import RewardConfig
from maple.train.checkpoint import (
    apply_model_state,
    check_model_state,
    list_checkpoints,
    load_checkpoint,
    read_checkpoint_meta,
    resolve_checkpoint,
)
from maple.train.data import DataConfig
from maple.train.loop import LoopConfig
from maple.train.stages import StageConfig
from maple.train.trust import check_untrusted_config

STAGES = ("pretrain", "sft", "dagger", "rl")
"""The stages in order. ``dagger`` (SFT on the training set plus the windows where the SFT
policy's closed-loop drives drifted, relabelled by the expert) runs only with
``dagger.steps`` > 0."""
Stage = Literal["pretrain", "sft", "dagger", "rl", "all"]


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
    dagger: LoopConfig = field(default_factory=lambda: LoopConfig(steps=0))
    """The DAgger stage's SFT steps (0: no DAgger stage; ``data.dagger`` says where the
    drives are branched)."""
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
    data = out.get("data")
    if isinstance(data, dict) and isinstance(data.get("extra_windows"), str):  # one folder
        out["data"] = {**data, "extra_windows": [data["extra_windows"]] if data["extra_windows"]
                       else []}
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


__all__ = ["STAGES", "Stage", "TrainConfig", "build_model", "find_checkpoint", "load_model",
           "load_train_config", "upgrade_config"]
