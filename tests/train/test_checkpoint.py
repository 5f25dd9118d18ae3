# ruff: noqa: NPY002 (the checkpoint saves numpy's global RNG, so the tests use it)
from __future__ import annotations

import json
import os
import random
import re

import numpy as np
import pytest
import torch
from torch import nn

from maple.errors import MapleInputError
from maple.train import checkpoint as ckpt_mod
from maple.train.checkpoint import (
    apply_model_state,
    apply_optimizer_state,
    checkpoint_stem,
    keep_last,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    restore_rng,
    save_checkpoint,
)
from maple.train.optim import build_optimizer

from .helpers import regression_data, tiny_mlp


def train_steps(model, opt, x, y, steps):
    for _ in range(steps):
        loss = ((model(x) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def make(seed=0):
    model = tiny_mlp(seed)
    return model, build_optimizer(model, lr=1e-2, weight_decay=0.1, betas=(0.9, 0.99))


def test_round_trip_continues_bit_identically(tmp_path):
    x, y = regression_data()
    model_a, opt_a = make()
    train_steps(model_a, opt_a, x, y, 6)

    model_b, opt_b = make()
    train_steps(model_b, opt_b, x, y, 3)
    path = save_checkpoint(tmp_path / "c", model_b.state_dict(), opt_b, {"stage": "t", "step": 3})
    assert path == tmp_path / "c.json"

    model_c, opt_c = make(seed=5)  # different initial weights: all must come from the file
    ck = load_checkpoint(tmp_path / "c")
    apply_model_state(model_c, ck.model_state, ck.path)
    apply_optimizer_state(opt_c, ck.optim_state, ck.path)
    assert ck.meta == {"stage": "t", "step": 3} and ck.step == 3
    train_steps(model_c, opt_c, x, y, 3)
    for pa, pc in zip(model_a.parameters(), model_c.parameters(), strict=True):
        assert torch.equal(pa, pc)


def test_files_and_layout(tmp_path):
    model, opt = make()
    train_steps(model, opt, *regression_data(), 1)
    wrapped = {f"module.{k}": v for k, v in model.state_dict().items()}
    path = save_checkpoint(tmp_path / "c", wrapped, opt, {"config": {"a": (1, 2)}, "p": tmp_path})
    weights = weights_of(path)
    assert sorted(os.listdir(tmp_path)) == sorted(["c.json", weights.name])  # no temporaries
    assert re.fullmatch(r"c\.[0-9a-f]{12}\.safetensors", weights.name)
    ck = load_checkpoint(weights)
    assert set(ck.model_state) == set(model.state_dict())  # "module." stripped
    record = json.loads((tmp_path / "c.json").read_text())
    assert record["version"] == 2 and len(record["sha256"]) == 64
    assert weights.name == f"c.{record['sha256'][:12]}.safetensors"
    assert record["meta"]["config"] == {"a": [1, 2]}
    assert record["optimizer"]["param_groups"][0]["betas"] == [0.9, 0.99]
    assert ck.optim_state["param_groups"][0]["betas"] == (0.9, 0.99)
    assert set(ck.optim_state["state"][0]) == {"step", "exp_avg", "exp_avg_sq"}


def test_rng_round_trip(tmp_path):
    torch.manual_seed(1)
    np.random.seed(2)
    random.seed(3)
    save_checkpoint(tmp_path / "c", {}, None, {})
    expected = (torch.rand(3), np.random.rand(3), random.random())
    torch.manual_seed(9)
    np.random.seed(9)
    random.seed(9)
    ck = load_checkpoint(tmp_path / "c")
    assert ck.optim_state is None
    restore_rng(ck)
    assert torch.equal(torch.rand(3), expected[0])
    assert np.array_equal(np.random.rand(3), expected[1])
    assert random.random() == expected[2]


def saved(tmp_path):
    model, opt = make()
    path = save_checkpoint(tmp_path / "c", model.state_dict(), opt, {"step": 1})
    return weights_of(path), path


def weights_of(json_path):
    """The tensor file a checkpoint's JSON names."""
    return json_path.parent / json.loads(json_path.read_text())["weights"]


def test_truncated_weights(tmp_path):
    weights, _ = saved(tmp_path)
    weights.write_bytes(weights.read_bytes()[:-10])
    with pytest.raises(MapleInputError) as e:
        load_checkpoint(tmp_path / "c")
    assert e.value.source == str(weights) and "truncated" in str(e.value)


def test_corrupted_weights(tmp_path):
    weights, _ = saved(tmp_path)
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(MapleInputError, match="does not match") as e:
        load_checkpoint(tmp_path / "c")
    assert e.value.source == str(weights)


def test_garbage_safetensors_with_matching_hash(tmp_path):
    weights, json_path = saved(tmp_path)
    header = b'{"x": {"dtype": "F32", "shape": [3], "data_offsets": [0, 8]}}'
    weights.write_bytes(len(header).to_bytes(8, "little") + header + b"\x00" * 8)
    record = json.loads(json_path.read_text())
    covered = {k: record[k] for k in ("meta", "optimizer", "rng")}
    record["sha256"] = ckpt_mod._digest(weights.read_bytes(), covered)
    json_path.write_text(json.dumps(record))
    with pytest.raises(MapleInputError, match="not a valid safetensors") as e:
        load_checkpoint(json_path)
    assert e.value.source == str(weights)


def test_hash_of_another_checkpoint(tmp_path):
    weights, _ = saved(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    model, _ = make(seed=3)
    weights.write_bytes(weights_of(save_checkpoint(other / "c", model.state_dict(), None, {}))
                        .read_bytes())
    with pytest.raises(MapleInputError, match="does not match"):
        load_checkpoint(tmp_path / "c")


def test_garbage_json_missing_files_and_version(tmp_path):
    weights, json_path = saved(tmp_path)
    good = json_path.read_text()
    json_path.write_text(good[: len(good) // 2])
    with pytest.raises(MapleInputError, match="not valid JSON") as e:
        load_checkpoint(tmp_path / "c")
    assert e.value.source == str(json_path)
    record = json.loads(good)
    record["version"] = 99
    json_path.write_text(json.dumps(record))
    with pytest.raises(MapleInputError, match="unknown checkpoint format version 99"):
        load_checkpoint(tmp_path / "c")
    json_path.write_text(good)
    weights.unlink()
    with pytest.raises(MapleInputError, match="missing") as e:
        load_checkpoint(tmp_path / "c")
    assert e.value.source == str(weights)
    with pytest.raises(MapleInputError, match="not found"):
        load_checkpoint(tmp_path / "nothing")


def test_shape_mismatch_lists_names(tmp_path):
    model = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 2))
    save_checkpoint(tmp_path / "c", model.state_dict(), None, {})
    other = nn.Sequential(nn.Linear(4, 6), nn.Tanh(), nn.Linear(6, 2), nn.Linear(2, 2))
    ck = load_checkpoint(tmp_path / "c")
    with pytest.raises(MapleInputError) as e:
        apply_model_state(other, ck.model_state, ck.path)
    msg = str(e.value)
    assert str(ck.path) in msg
    assert "0.weight: checkpoint (8, 4) vs model (6, 4)" in msg and "2.weight" in msg
    assert "missing: 3.weight, 3.bias" in msg


def test_mismatch_listing_is_capped():
    big = {f"extra.{i}": torch.zeros(1) for i in range(30)}
    model = tiny_mlp()
    with pytest.raises(MapleInputError, match=r"30 unexpected: .*\(and 10 more\)"):
        apply_model_state(model, {**model.state_dict(), **big}, "x")


def test_failed_save_keeps_previous_checkpoint(tmp_path, monkeypatch):
    model, opt = make()
    save_checkpoint(tmp_path / "c", model.state_dict(), opt, {"step": 1})
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}

    calls = {"n": 0}
    real_fsync = os.fsync

    def failing_fsync(fd):
        if ".c.json." in os.readlink(f"/proc/self/fd/{fd}"):  # the JSON's temporary file
            calls["n"] += 1
            raise OSError("disk full")
        real_fsync(fd)

    monkeypatch.setattr(ckpt_mod.os, "fsync", failing_fsync)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(tmp_path / "c", model.state_dict(), opt, {"step": 2})
    monkeypatch.undo()
    assert calls["n"] == 1
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before  # temporaries removed
    assert load_checkpoint(tmp_path / "c").meta == {"step": 1}


def test_latest_and_keep_last(tmp_path):
    assert latest_checkpoint(tmp_path) is None
    assert latest_checkpoint(tmp_path / "missing") is None
    model = tiny_mlp()
    for step in (5, 10, 100, 20):
        save_checkpoint(checkpoint_stem(tmp_path, step), model.state_dict(), None, {"step": step})
    (tmp_path / "step_00000200.json").write_text("{}")  # no weights: not a checkpoint
    assert latest_checkpoint(tmp_path) == tmp_path / "step_00000100.json"
    removed = keep_last(tmp_path, 2)
    assert [p.name for p in removed] == ["step_00000005.json", "step_00000010.json"]
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "step_00000020.json",
        "step_00000100.json",
    ]
    assert not list(tmp_path.glob("step_00000005.*"))
    assert keep_last(tmp_path, 0) == []
