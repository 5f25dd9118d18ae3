from __future__ import annotations

import json
import logging
import math

import pytest
import torch
from torch import nn

from maple.errors import MapleInputError
from maple.train.hooks import (
    BaseObserver,
    ObserverList,
    RunInfo,
    TraceInfo,
    TrainObserver,
    load_observer,
    wants_trace,
)
from maple.train.metrics import Meter, MetricsWriter, read_metrics, trim_metrics
from maple.train.optim import build_optimizer, clip_grad, lr_at, set_lr


def test_lr_schedule():
    kw = {"base_lr": 1.0, "warmup_steps": 500, "total_steps": 1500, "min_lr_ratio": 1e-3}
    assert lr_at(0, **kw) == pytest.approx(1 / 500)
    assert lr_at(499, **kw) == pytest.approx(1.0)
    assert lr_at(500, **kw) == pytest.approx(1.0)
    assert lr_at(1000, **kw) == pytest.approx((1 + 1e-3) / 2)  # half-way down the cosine
    assert lr_at(1500, **kw) == pytest.approx(1e-3)
    assert lr_at(5000, **kw) == pytest.approx(1e-3)
    values = [lr_at(s, **kw) for s in range(500, 1501)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))
    assert lr_at(3, 2.0, 0, 0, 0.1) == 2.0


class WithEmbedding(nn.Module):
    def __init__(self):
        super().__init__()
        self.emb = nn.Embedding(10, 4)
        self.lin = nn.Linear(4, 4)
        self.norm = nn.LayerNorm(4)
        self.head = nn.Linear(4, 10, bias=False)
        self.head.weight = self.emb.weight  # tied


def test_weight_decay_groups():
    model = WithEmbedding()
    opt = build_optimizer(model, lr=1e-3, weight_decay=0.1, betas=(0.9, 0.95))
    decay, no_decay = opt.param_groups
    assert decay["weight_decay"] == 0.1 and no_decay["weight_decay"] == 0.0
    assert [id(p) for p in decay["params"]] == [id(model.lin.weight)]
    ids = {id(p) for p in no_decay["params"]}
    assert ids == {
        id(model.emb.weight),
        id(model.lin.bias),
        id(model.norm.weight),
        id(model.norm.bias),
    }
    set_lr(opt, 0.5)
    assert all(g["lr"] == 0.5 for g in opt.param_groups)


def test_clip_grad_returns_norm_before_clipping():
    model = nn.Linear(2, 1, bias=False)
    model.weight.grad = torch.tensor([[3.0, 4.0]])
    assert clip_grad(model, 1.0) == pytest.approx(5.0)
    assert model.weight.grad.norm().item() == pytest.approx(1.0, rel=1e-5)
    model.weight.grad = torch.tensor([[3.0, 4.0]])
    assert clip_grad(model, 0.0) == pytest.approx(5.0)
    assert model.weight.grad.norm().item() == pytest.approx(5.0)


def test_metrics_writer_and_reader(tmp_path):
    path = tmp_path / "m" / "metrics.jsonl"
    with MetricsWriter(path) as w:
        w.write(0, "sft", {"loss/sft": 1.5, "opt/grad_norm": math.nan})
        assert len(path.read_text().splitlines()) == 1  # flushed at once
        w.write(1, "sft", {"loss/sft": torch.tensor(0.5).item(), "x/inf": math.inf})
    lines = path.read_text().splitlines()
    assert json.loads(lines[0]) == {
        "step": 0,
        "stage": "sft",
        "loss/sft": 1.5,
        "opt/grad_norm": None,
    }
    records = read_metrics(path)
    assert records[1]["x/inf"] is None and records[1]["loss/sft"] == 0.5
    with path.open("a") as f:
        f.write('{"step": 2, "sta')  # cut off mid-write
    assert len(read_metrics(path)) == 2
    trim_metrics(path, "sft", 1)
    assert [r["step"] for r in read_metrics(path)] == [0]
    MetricsWriter(tmp_path / "other.jsonl", enabled=False).write(0, "sft", {"a": 1.0})
    assert not (tmp_path / "other.jsonl").exists()
    (tmp_path / "bad.jsonl").write_text("nope\n{}\n")
    with pytest.raises(MapleInputError, match="line 1"):
        read_metrics(tmp_path / "bad.jsonl")


def test_meter():
    m = Meter()
    m.update({"a": 1.0, "b": 2.0})
    m.update({"a": 3.0})
    assert m.means() == {"a": 2.0, "b": 2.0}
    m.reset()
    assert m.means() == {} and len(m) == 0


class Recorder(BaseObserver):
    def __init__(self, tag: str = ""):
        self.tag = tag
        self.events: list = []

    def on_start(self, info):
        self.events.append(("start", info.stage))

    def on_trace(self, trace, info):
        self.events.append(("trace", trace, info.step))

    def on_metrics(self, step, stage, metrics):
        self.events.append(("metrics", step))

    def on_end(self):
        self.events.append(("end",))


class Broken(BaseObserver):
    def on_trace(self, trace, info):
        raise RuntimeError("observer bug")


def test_observer_list_fans_out_and_survives_errors(caplog):
    rec = Recorder()
    obs = ObserverList([Broken(), rec])
    assert isinstance(rec, TrainObserver) and len(obs) == 2
    obs.on_start(RunInfo(stage="sft", run_id="r", out_dir=__import__("pathlib").Path(".")))
    with caplog.at_level(logging.WARNING, logger="maple.train.hooks"):
        obs.on_trace("t1", TraceInfo(stage="sft", step=3))
        obs.on_trace("t2", TraceInfo(stage="sft", step=4))
    obs.on_end()
    assert rec.events == [("start", "sft"), ("trace", "t1", 3), ("trace", "t2", 4), ("end",)]
    assert obs.failures == [2, 0]
    assert "observer bug" in caplog.text and "Broken" in caplog.text
    with pytest.raises(RuntimeError):
        ObserverList([Broken()], strict=True).on_trace("t", TraceInfo(stage="s", step=0))


def test_load_observer():
    obs = load_observer("tests.train.test_optim_metrics_hooks:Recorder", tag="x")
    assert isinstance(obs, Recorder) and obs.tag == "x"
    for spec, match in [
        ("no_colon", "package.module:Name"),
        ("a b:C", "package.module:Name"),
        ("maple.nothing_here:X", "cannot import"),
        ("maple.errors:Missing", "has no"),
        ("maple.errors:MapleInputError", "lacks"),
    ]:
        with pytest.raises(MapleInputError, match=match):
            load_observer(spec, reason="r") if "errors:Maple" in spec else load_observer(spec)


def test_wants_trace():
    assert wants_trace(0, 5) and wants_trace(10, 5) and not wants_trace(3, 5)
    assert not wants_trace(0, 0)
