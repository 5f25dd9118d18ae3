"""Hostile and damaged checkpoints (issue 13, items 6, 7 and 11): the weights are confined to
the checkpoint's folder and bounded by their header, the config is hashed with the tensors
and bounded unless trusted, a crash between the writes keeps the older checkpoint, resume
falls back past a damaged one, and a run folder is accepted wherever a checkpoint is."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import pytest
import safetensors.torch
import torch

from maple.configio import config_to_dict
from maple.errors import MapleInputError
from maple.train.checkpoint import (
    clean_checkpoint_folder,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from maple.train.loop import LoopConfig, run_loop
from maple.train.trainer import TrainConfig, build_model, find_checkpoint, load_model
from maple.train.trust import MAX_PARAMS
from tests.model.conftest import TINY_DATA, TINY_MODEL

from .helpers import cycling_batches, mse_step, regression_data, tiny_mlp

ROOT = Path(__file__).resolve().parents[2]


def saved(folder: Path, stem: str = "c", step: int = 1) -> tuple[Path, Path]:
    model = tiny_mlp(step)
    path = save_checkpoint(folder / stem, model.state_dict(), None, {"step": step})
    return path, folder / json.loads(path.read_text())["weights"]


def edit(json_path: Path, **changes) -> None:
    record = json.loads(json_path.read_text())
    record.update(changes)
    json_path.write_text(json.dumps(record))


# ----------------------------------------------------------------------------- item 6: confinement


@pytest.mark.parametrize("name", ["../other/c.safetensors", "/dev/zero", "sub/c.safetensors",
                                  "..", "c.bin", "", 7, None, ".hidden.safetensors"])
def test_weights_must_be_a_plain_name_in_the_folder(tmp_path, name):
    json_path, _ = saved(tmp_path)
    edit(json_path, weights=name)
    with pytest.raises(MapleInputError) as e:
        load_checkpoint(json_path)
    assert e.value.field == "weights" and e.value.source == str(json_path)


def test_a_link_out_of_the_folder_is_refused_one_inside_is_followed(tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    _, outside = saved(other)
    folder = tmp_path / "ck"
    folder.mkdir()
    json_path, weights = saved(folder)
    # same name, now a link to a file elsewhere (even one that would verify)
    weights.unlink()
    weights.symlink_to(outside)
    with pytest.raises(MapleInputError, match="link out of"):
        load_checkpoint(json_path)
    # a link to a file in the same folder is fine
    real = folder / "real.safetensors"
    saved(folder, "d")
    (folder / json.loads((folder / "d.json").read_text())["weights"]).rename(real)
    d_weights = folder / json.loads((folder / "d.json").read_text())["weights"]
    d_weights.symlink_to(real.name)
    assert load_checkpoint(folder / "d.json").step == 1


def test_a_fifo_or_device_as_weights_fails_fast(tmp_path):
    json_path, weights = saved(tmp_path)
    weights.unlink()
    os.mkfifo(weights)  # opening it for reading would block forever
    t0 = time.monotonic()
    with pytest.raises(MapleInputError, match="not a regular file"):
        load_checkpoint(json_path)
    assert time.monotonic() - t0 < 5
    weights.unlink()
    weights.symlink_to("/dev/zero")  # a link out of the folder, and an unbounded read
    with pytest.raises(MapleInputError):
        load_checkpoint(json_path)


# ----------------------------------------------------------------------------- item 6: size bound


def test_size_must_match_the_header(tmp_path):
    json_path, weights = saved(tmp_path)
    data = weights.read_bytes()
    weights.write_bytes(data + b"\0" * 1000)  # appended bytes
    with pytest.raises(MapleInputError, match="header describes"):
        load_checkpoint(json_path)
    weights.write_bytes(data[:-1])  # cut short
    with pytest.raises(MapleInputError, match="header describes"):
        load_checkpoint(json_path)
    weights.write_bytes((2**62).to_bytes(8, "little") + data[8:])  # an absurd header length
    with pytest.raises(MapleInputError, match="header claims"):
        load_checkpoint(json_path)
    weights.write_bytes(b"\x01\x02")
    with pytest.raises(MapleInputError, match="too short"):
        load_checkpoint(json_path)
    header = b'{"x": {"dtype": "F32", "shape": [1], "data_offsets": [0, 1099511627776]}}'
    weights.write_bytes(len(header).to_bytes(8, "little") + header + b"\0" * 4)
    with pytest.raises(MapleInputError, match="header describes 1099511627"):
        load_checkpoint(json_path)  # claims a terabyte: refused before any data is read


def test_an_oversized_json_is_refused(tmp_path, monkeypatch):
    from maple.train import checkpoint as ck

    json_path, _ = saved(tmp_path)
    monkeypatch.setattr(ck, "MAX_JSON_BYTES", 100)
    with pytest.raises(MapleInputError, match="larger than"):
        load_checkpoint(json_path)


# ----------------------------------------------------------------------------- item 6: the hash


@pytest.mark.parametrize("key, value", [
    ("meta", {"step": 1, "config": {"model": {"d_model": 4096}}}),
    ("meta", {"step": 2}),
    ("rng", {"numpy": None, "python": None}),
    ("optimizer", {"param_groups": [], "state": {}}),
])
def test_the_hash_covers_meta_optimizer_and_rng(tmp_path, key, value):
    json_path, _ = saved(tmp_path)
    edit(json_path, **{key: value})
    with pytest.raises(MapleInputError, match="does not match"):
        load_checkpoint(json_path)


def write_v1(folder: Path, stem: str, state: dict, meta: dict) -> Path:
    """A checkpoint as maple wrote it before issue 13 (version 1)."""
    tensors = {f"model/{k}": v.contiguous() for k, v in state.items()}
    tensors["rng/torch"] = torch.get_rng_state()
    data = safetensors.torch.save(tensors, metadata={"format": "maple.checkpoint"})
    (folder / f"{stem}.safetensors").write_bytes(data)
    record = {"format": "maple.checkpoint", "version": 1, "weights": f"{stem}.safetensors",
              "sha256": hashlib.sha256(data).hexdigest(), "meta": meta, "optimizer": None,
              "rng": {"numpy": None, "python": None}}
    path = folder / f"{stem}.json"
    path.write_text(json.dumps(record))
    return path


def test_version_1_checkpoints_still_load_and_are_replaced_by_version_2(tmp_path):
    model = tiny_mlp(4)
    path = write_v1(tmp_path, "c", model.state_dict(), {"step": 3})
    ck = load_checkpoint(path)
    assert ck.step == 3
    assert all(torch.equal(ck.model_state[k], v) for k, v in model.state_dict().items())
    save_checkpoint(tmp_path / "c", model.state_dict(), None, {"step": 4})  # over it
    names = sorted(p.name for p in tmp_path.iterdir())
    assert "c.safetensors" not in names and len(names) == 2  # v1 tensor file gone
    assert json.loads(path.read_text())["version"] == 2 and load_checkpoint(path).step == 4
    edit(write_v1(tmp_path, "d", model.state_dict(), {}), weights="../c.safetensors")
    with pytest.raises(MapleInputError, match="plain file name"):
        load_checkpoint(tmp_path / "d.json")  # version 1 is confined too


# ----------------------------------------------------------------------------- item 6: config size


def tiny_cfg(tmp: Path, **model) -> TrainConfig:
    return TrainConfig(name="r", out_dir=str(tmp), sample=TINY_DATA,
                       model=replace(TINY_MODEL, **model))


def model_checkpoint(run: Path, cfg: TrainConfig, stored: dict | None = None) -> Path:
    """``run/model.json`` with the tiny model's random weights and ``stored`` as its config."""
    torch.manual_seed(0)
    model = build_model(cfg)
    meta = {"config": stored or config_to_dict(cfg), "stage": "sft", "step": 0}
    return save_checkpoint(run / "model", model.state_dict(), None, meta)


@pytest.mark.parametrize("change, field", [
    ({"backbone": "qwen2", "qwen_path": "/no/such/hf/folder"}, "meta.config.model.qwen_path"),
    ({"d_model": 100_000}, "meta.config.model.d_model"),
    ({"n_layers": 10_000}, "meta.config.model.n_layers"),
    ({"raster_widths": [8] * 50}, "meta.config.model.raster_widths"),
    ({"d_model": 4096, "n_layers": 64, "n_heads": 8}, "meta.config.model"),  # ~13e9 params
])
def test_a_config_beyond_the_limits_needs_trust(tmp_path, change, field):
    cfg = tiny_cfg(tmp_path)
    stored = config_to_dict(cfg)
    stored["model"].update(change)
    path = model_checkpoint(tmp_path / "r", cfg, stored)
    t0 = time.monotonic()
    with pytest.raises(MapleInputError, match="--trust-config") as e:
        load_model(path)
    assert e.value.field == field and time.monotonic() - t0 < 30
    if "qwen_path" in change:  # trusted, it goes on (and the folder is missing)
        with pytest.raises(MapleInputError) as e:
            load_model(path, trust_config=True)
        assert e.value.field == "model.qwen_path"  # the backbone's own check: it got that far


def test_a_paper_size_model_is_over_the_parameter_limit():
    from maple.train.trainer import load_train_config
    from maple.train.trust import count_parameters

    assert count_parameters(load_train_config(ROOT / "configs" / "paper.toml")) > MAX_PARAMS
    assert count_parameters(load_train_config(ROOT / "configs" / "tiny.toml")) < MAX_PARAMS


def test_a_checkpoint_within_the_limits_loads_and_the_run_folder_is_accepted(tmp_path):
    cfg = tiny_cfg(tmp_path)
    run = tmp_path / "r"
    path = model_checkpoint(run, cfg)
    model, loaded = load_model(run)  # the run folder
    assert loaded.model == cfg.model and find_checkpoint(run) == path
    ref = load_checkpoint(path).model_state
    assert all(torch.equal(v, ref[k]) for k, v in model.state_dict().items())
    from workbench.session import load_checkpoint as wb_load

    assert wb_load(run).source == str(run)
    # a run folder without model.json (killed in its first stage): its stage checkpoint
    path.unlink()
    stage = run / "pretrain"
    save_checkpoint(stage / "step_00000002", build_model(cfg).state_dict(), None,
                    {"config": config_to_dict(cfg), "stage": "pretrain", "step": 2})
    assert find_checkpoint(run) == stage / "step_00000002.json"
    assert load_model(run)[1].model == cfg.model
    (tmp_path / "empty").mkdir()
    with pytest.raises(MapleInputError, match="no checkpoint"):
        load_model(tmp_path / "empty")


def test_cli_eval_takes_a_run_folder_and_refuses_an_untrusted_config(tmp_path):
    cfg = tiny_cfg(tmp_path)
    stored = config_to_dict(cfg)
    stored["model"]["qwen_path"] = str(tmp_path / "hf")
    model_checkpoint(tmp_path / "r", cfg, stored)
    exe = Path(sys.executable).with_name("maple")
    r = subprocess.run([str(exe), "eval", "--suite", "smoke", "--limit", "1", "--checkpoint",
                        str(tmp_path / "r"), "--out", str(tmp_path / "ev")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "qwen_path" in r.stderr and "--trust-config" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "ev").exists()


# ----------------------------------------------------------------------------- item 7: crash


CRASH = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import torch
    from maple.train import checkpoint
    from maple.train.loop import LoopConfig, run_loop
    from tests.train.helpers import cycling_batches, mse_step, regression_data, tiny_mlp

    stem, kind = sys.argv[1], sys.argv[2]
    real = os.replace

    def dying_replace(src, dst):
        # SIGKILL just before the JSON's rename: the new tensor file is in place, the JSON
        # not yet, the single commit point never happens
        if str(dst).endswith(stem + ".json"):
            os.kill(os.getpid(), signal.SIGKILL)
        real(src, dst)

    os.replace = dying_replace
    if kind == "save":
        with torch.no_grad():
            model = tiny_mlp(99)
        checkpoint.save_checkpoint(Path(sys.argv[3]) / stem, model.state_dict(), None,
                                   {"step": 2})
    else:
        cfg = LoopConfig(steps=8, lr=3e-2, warmup_steps=2, log_every=1, ckpt_every=2,
                         keep_last=0, progress=False)
        x, y = regression_data()
        run_loop(cfg, tiny_mlp(), mse_step, cycling_batches(x, y, 16),
                 out_dir=sys.argv[3], stage="test")
""")


def _crash(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CRASH, *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def test_a_kill_between_the_writes_keeps_the_older_checkpoint(tmp_path):
    json_path, weights = saved(tmp_path, "model", step=1)
    before = load_checkpoint(json_path)
    r = _crash("model", "save", str(tmp_path))
    assert r.returncode == -9, r.stderr
    names = {p.name for p in tmp_path.iterdir()}
    assert len(names - {json_path.name, weights.name}) >= 1  # the new tensor file, a temp
    after = load_checkpoint(json_path)  # intact: the JSON still names its own tensor file
    assert after.step == 1 and after.model_state.keys() == before.model_state.keys()
    assert all(torch.equal(after.model_state[k], v) for k, v in before.model_state.items())
    # the leftovers go once they are old enough (the writer is dead)
    old = time.time() - 3600
    for p in tmp_path.iterdir():
        os.utime(p, (old, old), follow_symlinks=False)
    clean_checkpoint_folder(tmp_path)
    removed = names - {p.name for p in tmp_path.iterdir()}
    assert removed and {p.name for p in tmp_path.iterdir()} == {json_path.name, weights.name}


def test_a_run_killed_while_saving_resumes_to_the_uninterrupted_weights(tmp_path):
    cfg = LoopConfig(steps=8, lr=3e-2, warmup_steps=2, log_every=1, ckpt_every=2, keep_last=0,
                     progress=False)
    x, y = regression_data()
    full = tiny_mlp()
    run_loop(cfg, full, mse_step, cycling_batches(x, y, 16), out_dir=tmp_path / "a",
             stage="test")
    folder = tmp_path / "b"
    r = _crash("step_00000004", "loop", str(folder))  # dies committing the step-4 checkpoint
    assert r.returncode == -9, r.stderr
    assert [p.name for p in list_checkpoints(folder)] == ["step_00000002.json"]
    model = tiny_mlp(7)
    res = run_loop(cfg, model, mse_step, cycling_batches(x, y, 16), out_dir=folder,
                   stage="test", resume=True)
    assert res.start_step == 2 and res.step == 8
    for a, b in zip(full.parameters(), model.parameters(), strict=True):
        assert torch.equal(a, b)


def test_resume_skips_a_damaged_latest_checkpoint_and_says_so(tmp_path, caplog):
    cfg = LoopConfig(steps=6, lr=3e-2, warmup_steps=2, log_every=1, ckpt_every=2, keep_last=0,
                     progress=False)
    x, y = regression_data()
    run_loop(cfg, tiny_mlp(), mse_step, cycling_batches(x, y, 16), out_dir=tmp_path,
             stage="test")
    latest = tmp_path / "step_00000006.json"
    weights = tmp_path / json.loads(latest.read_text())["weights"]
    weights.write_bytes(weights.read_bytes()[:-7])  # truncated
    more = replace(cfg, steps=8)
    with caplog.at_level(logging.WARNING, logger="maple.train.checkpoint"):
        res = run_loop(more, tiny_mlp(), mse_step, cycling_batches(x, y, 16), out_dir=tmp_path,
                       stage="test", resume=True)
    assert res.start_step == 4
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("step_00000006" in m and "step_00000004.json instead" in m for m in warned)
    for p in list_checkpoints(tmp_path):  # every damaged one: an error, not a silent restart
        p.write_text("{")
    with pytest.raises(MapleInputError, match="every checkpoint in this folder is damaged"):
        run_loop(more, tiny_mlp(), mse_step, cycling_batches(x, y, 16), out_dir=tmp_path,
                 stage="test", resume=True)
