"""`maple train` end to end on a tiny model: stages, resume, DDP, CLI errors."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from maple.configio import config_to_dict
from maple.train.checkpoint import load_checkpoint
from maple.train.data import DataConfig
from maple.train.loop import LoopConfig
from maple.train.metrics import read_metrics
from maple.train.stages import StageConfig
from maple.train.trainer import TrainConfig, load_model, train
from tests.model.conftest import TINY_DATA, TINY_MODEL

ROOT_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


def tiny_config(tmp: Path, **loop) -> TrainConfig:
    lc = LoopConfig(steps=6, lr=1e-3, warmup_steps=2, log_every=1, ckpt_every=3, keep_last=0,
                    progress=False, **loop)
    return TrainConfig(
        name="t", out_dir=str(tmp), eval_limit=0, trace_every=0,
        data=DataConfig(types=("HighwayCutIn", "Accident"), scenes=2, eval_scenes=0,
                        window_step=8, batch_size=4, workers=1),
        sample=TINY_DATA, model=TINY_MODEL, pretrain=replace(lc, steps=2), sft=lc,
        rl=replace(lc, steps=2))


def _losses(path: Path) -> list[float]:
    return [r["loss/sft"] for r in read_metrics(path)]


def test_resume_continues_the_same_loss_sequence(tmp_path, monkeypatch):
    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    cfg = tiny_config(tmp_path / "a")
    train(cfg, "sft")
    full = _losses(cfg.run_dir / "sft" / "metrics.jsonl")
    assert len(full) == 6 and all(map(lambda x: x == x, full))
    # a run killed after its step-3 checkpoint, then resumed
    b = replace(cfg, out_dir=str(tmp_path / "b"))
    shutil.copytree(cfg.run_dir, b.run_dir)
    for f in (b.run_dir / "sft").glob("step_00000006.*"):  # the JSON and its tensor file
        f.unlink()
    train(b, "sft", resume=True)
    again = _losses(b.run_dir / "sft" / "metrics.jsonl")
    assert again == pytest.approx(full, rel=1e-6, abs=1e-7)


def _ddp_worker(rank: int, world: int, port: int, cfg_json: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from maple.configio import config_from_dict

    cfg = config_from_dict(TrainConfig, json.loads(cfg_json), source="test")
    train(cfg, "sft")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_process_ddp_matches_one_process(tmp_path, monkeypatch):
    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    one = tiny_config(tmp_path / "one")
    # deterministic posterior latents: the ranks' RNG streams differ from one process's
    one = replace(one, sft=replace(one.sft, steps=3, ckpt_every=0),
                  stage=StageConfig(sample_posterior=False))
    train(one, "sft")
    two = replace(one, out_dir=str(tmp_path / "two"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, json.dumps(config_to_dict(two))), nprocs=2, join=True)
    a = load_checkpoint(one.run_dir / "model.json").model_state
    b = load_checkpoint(two.run_dir / "model.json").model_state
    worst = max(float((a[k] - b[k]).abs().max()) for k in a)
    # AdamW turns float-rounding differences of near-zero gradients into steps of up to lr
    # (1e-3): the runs agree far below the distance they moved from the initial weights
    init = tiny_config(tmp_path / "init")
    from maple.train.loop import seed_everything
    from maple.train.trainer import build_model

    seed_everything(init.sft.seed)
    w0 = build_model(init).state_dict()
    moved = max(float((a[k] - w0[k]).abs().max()) for k in a)
    assert worst < 5e-4 and moved > 2e-3, (worst, moved)
    # rank 0 alone writes the metrics
    assert len(read_metrics(two.run_dir / "sft" / "metrics.jsonl")) == 3


def _maple(*args, cwd=None):
    exe = Path(sys.executable).with_name("maple")
    return subprocess.run([str(exe), *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_bad_config_key_is_one_clear_error(tmp_path):
    r = _maple("train", "--stage", "sft", "--set", "sft.stepz=3",
               "--set", f"out_dir={tmp_path}")
    assert r.returncode == 2
    assert "sft.stepz" in r.stderr and "steps" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[model]\nbackbone = 'gpt9'\n")
    r = _maple("train", "--config", str(bad))
    assert r.returncode == 2 and "compact" in r.stderr and str(bad) in r.stderr


def test_corrupted_init_checkpoint_is_one_clear_error(tmp_path):
    j = tmp_path / "x.json"
    j.write_text("{not json")
    r = _maple("train", "--stage", "sft", "--init", str(j), "--set", f"out_dir={tmp_path}",
               "--set", "data.scenes=1", "--set", "data.eval_scenes=0")
    assert r.returncode == 2 and "x.json" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_cli_all_stages_leave_a_loadable_checkpoint(tmp_path):
    cfg = tiny_config(tmp_path)
    toml = tmp_path / "tiny.toml"
    toml.write_text(_to_toml(config_to_dict(cfg)))
    r = _maple("train", "--stage", "all", "--config", str(toml), "--set", "eval_limit=4",
               "--set", "data.eval_scenes=1")
    assert r.returncode == 0, r.stderr[-2000:]
    run = Path(cfg.run_dir)
    ev = json.loads((run / "eval.json").read_text())
    assert set(ev) == {"pretrain", "sft", "rl"}
    assert "eval/ego_ade" in ev["sft"]["eval"] and "eval/reward/total" in ev["rl"]["eval"]
    model, loaded = load_model(run / "model.json")
    assert loaded.model == cfg.model and sum(p.numel() for p in model.parameters()) > 0
    assert load_checkpoint(run / "model.json").meta["stage"] == "rl"


def _to_toml(d: dict, prefix: str = "") -> str:
    """Scalars first, then one table per section (nested sections as [a.b])."""
    out = [f"{k} = {json.dumps(v)}" for k, v in d.items()
           if not isinstance(v, dict) and v is not None]
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(f"[{prefix}{k}]")
            out.append(_to_toml(v, f"{prefix}{k}."))
    return "\n".join(out) + "\n"


def test_the_dagger_stage_trains_on_the_policys_drifts(tmp_path, monkeypatch):
    """pretrain -> sft -> dagger -> rl: the dagger stage drives the SFT checkpoint in closed
    loop on the training scenes, writes the branched windows it trains on (relabelled by the
    expert) and rl starts from its weights; a resumed run reads the windows back."""
    from maple.data.recovery import DaggerConfig, read_windows

    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    cfg = tiny_config(tmp_path)
    cfg = replace(cfg, dagger=replace(cfg.sft, steps=2),
                  data=replace(cfg.data, dagger=DaggerConfig(scenes=1, branches=2,
                                                             min_offset=0.0, workers=1)))
    out = train(cfg, "all")
    assert list(out["stages"]) == ["pretrain", "sft", "dagger", "rl"]
    wins = read_windows(cfg.run_dir / "dagger" / "windows")
    assert 1 <= len(wins) <= 2
    sft_ckpt = out["stages"]["sft"]["checkpoint"]
    doc = json.loads((cfg.run_dir / "dagger" / "windows" / "windows.json").read_text())
    assert doc["checkpoint"] == sft_ckpt
    for sc, starts in wins:  # branched from a training scene, where the policy had the ego
        assert sc.meta.scenario_type in cfg.data.types and len(starts) == 1
    assert len(read_metrics(cfg.run_dir / "dagger" / "metrics.jsonl")) >= 2
    assert load_checkpoint(cfg.run_dir / "model.json").meta["stage"] == "rl"


@pytest.mark.parametrize("name", ["tiny", "cpu", "cpu-long", "paper"])
def test_shipped_presets_load_with_the_paper_inputs(name):
    """Every preset parses; none turns on a privileged input (issue 11)."""
    from maple.train.trainer import load_train_config

    cfg = load_train_config(str(ROOT_CONFIGS / f"{name}.toml"))
    assert cfg.sample.route_source == "lanes"
    assert not cfg.model.behavior_input and not cfg.model.light_input
    if name in ("cpu", "cpu-long"):
        assert cfg.model.ego_history == "current" and cfg.sample.num_reactive == 8
        assert cfg.dagger.steps > 0 and cfg.data.recovery.per_scene > 0


@pytest.mark.slow
def test_a_seeded_run_is_deterministic(tmp_path, monkeypatch):
    """The same config and seed twice (scene generation in worker processes, recovery windows,
    batches built in a DataLoader worker, every stage): the same weights, bit for bit."""
    from maple.data.recovery import RecoveryConfig
    from maple.train.checkpoint import read_checkpoint_meta

    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    runs = []
    for k in range(2):
        cfg = tiny_config(tmp_path / f"r{k}")
        cfg = replace(cfg, data=replace(cfg.data, workers=2, loader_workers=1,
                                        recovery=RecoveryConfig(per_scene=1, windows=2)))
        train(cfg, "all")
        runs.append(read_checkpoint_meta(cfg.run_dir / "model.json"))
    a, b = (load_checkpoint(tmp_path / f"r{k}" / "t" / "model.json").model_state
            for k in range(2))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
