from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from maple.configio import load_config
from maple.errors import MapleInputError
from maple.train.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint
from maple.train.hooks import BaseObserver, ObserverList
from maple.train.loop import LoopConfig, StepOutput, TrainingDiverged, run_loop
from maple.train.metrics import read_metrics

from .helpers import cycling_batches, mse_step, regression_data, tiny_mlp

CFG = LoopConfig(
    steps=40, lr=3e-2, warmup_steps=4, log_every=5, ckpt_every=10, keep_last=2, progress=False
)


def run(tmp_path, cfg=CFG, step_fn=mse_step, **kw):
    x, y = regression_data()
    kw.setdefault("out_dir", tmp_path)
    kw.setdefault("stage", "test")
    return run_loop(cfg, tiny_mlp(), step_fn, cycling_batches(x, y, 16), **kw)


def test_loss_decreases_and_bookkeeping(tmp_path):
    res = run(tmp_path, meta={"config": {"model": {"width": 8}}})
    assert res.step == 40 and res.start_step == 0 and len(res.losses) == 40
    assert sum(res.losses[-5:]) / 5 < 0.2 * sum(res.losses[:5]) / 5
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "step_00000030.json",
        "step_00000040.json",
    ]
    assert res.checkpoint == latest_checkpoint(tmp_path)
    ck = load_checkpoint(res.checkpoint)
    assert ck.meta["stage"] == "test" and ck.meta["step"] == 40
    assert ck.meta["config"] == {"model": {"width": 8}} and ck.meta["loop"]["lr"] == 3e-2
    records = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in records] == [0, 4, 9, 14, 19, 24, 29, 34, 39]
    keys = {
        "step",
        "stage",
        "loss/test",
        "loss/test/mse",
        "opt/lr",
        "opt/grad_norm",
        "perf/samples_per_s",
        "perf/step_s",
        "perf/data_wait_s",
        "perf/data_wait_share",
    }
    assert all(set(r) == keys for r in records)
    assert res.metrics == {k: v for k, v in records[-1].items() if k not in ("step", "stage")}


class Interrupted(Exception):
    pass


def stop_at(n):
    """An mse step_fn that raises at step n, like a killed run."""

    def step_fn(model, batch, step):
        if step == n:
            raise Interrupted
        return mse_step(model, batch, step)

    return step_fn


@pytest.mark.parametrize("killed_at", [20, 25])
def test_resume_gives_the_same_losses(tmp_path, killed_at):
    full = run(tmp_path / "full")
    with pytest.raises(Interrupted):
        run(tmp_path / "part", step_fn=stop_at(killed_at))
    rest = run(tmp_path / "part", resume=True)  # from step_00000020: steps 20.. are (re)done
    assert rest.start_step == 20 and rest.step == 40
    assert rest.losses == full.losses[20:]  # bit-identical
    a = load_checkpoint(full.checkpoint).model_state
    b = load_checkpoint(rest.checkpoint).model_state
    assert all(torch.equal(a[k], b[k]) for k in a)
    full_records = read_metrics(tmp_path / "full" / "metrics.jsonl")
    part_records = read_metrics(tmp_path / "part" / "metrics.jsonl")
    assert [r["step"] for r in part_records] == [r["step"] for r in full_records]
    assert [r["loss/test"] for r in part_records] == [r["loss/test"] for r in full_records]


def test_non_finite_loss_stops_and_keeps_last_good(tmp_path):
    def nan_at_23(model, batch, step):
        out = mse_step(model, batch, step)
        return StepOutput(loss=out.loss * float("nan")) if step == 23 else out

    with pytest.raises(TrainingDiverged) as e:
        run(tmp_path, step_fn=nan_at_23)
    good = tmp_path / "step_00000020.json"
    assert str(e.value) == (
        f"non-finite loss at step 23 (stage test); the last good checkpoint is {good}"
    )
    assert latest_checkpoint(tmp_path) == good
    ck = load_checkpoint(good)
    assert all(torch.isfinite(t).all() for t in ck.model_state.values())
    resumed = run(tmp_path, resume=True)
    assert resumed.start_step == 20 and resumed.step == 40


def test_non_finite_before_any_checkpoint(tmp_path):
    def always_nan(model, batch, step):
        return StepOutput(loss=mse_step(model, batch, step).loss * float("inf"))

    with pytest.raises(TrainingDiverged, match="step 0 .*no checkpoint yet"):
        run(tmp_path, step_fn=always_nan)
    assert latest_checkpoint(tmp_path) is None


class Collect(BaseObserver):
    def __init__(self):
        self.traces, self.metrics, self.started, self.ended = [], [], None, False

    def on_start(self, info):
        self.started = info

    def on_trace(self, trace, info):
        self.traces.append((trace, info))

    def on_metrics(self, step, stage, metrics):
        self.metrics.append((step, stage, metrics))

    def on_end(self):
        self.ended = True


class Exploding(BaseObserver):
    def on_trace(self, trace, info):
        raise RuntimeError("boom")

    def on_metrics(self, step, stage, metrics):
        raise RuntimeError("boom")


def test_observers_get_traces_and_metrics(tmp_path):
    def traced(model, batch, step):
        out = mse_step(model, batch, step)
        if step % 4 == 0:
            out.traces = [({"step": step}, {"batch_index": 0, "sample_indices": [1, 2]})]
        return out

    collect = Collect()
    cfg = LoopConfig(steps=12, lr=1e-2, warmup_steps=0, log_every=4, ckpt_every=0, progress=False)
    res = run(tmp_path, cfg=cfg, step_fn=traced, observers=ObserverList([Exploding(), collect]))
    assert res.step == 12  # the raising observer did not stop training
    assert collect.started.stage == "test" and collect.started.total_steps == 12
    assert [(t["step"], i.step, i.stage, i.sample_indices) for t, i in collect.traces] == [
        (0, 0, "test", (1, 2)),
        (4, 4, "test", (1, 2)),
        (8, 8, "test", (1, 2)),
    ]
    assert [m[0] for m in collect.metrics] == [0, 3, 7, 11]
    assert "loss/test" in collect.metrics[0][2] and collect.ended


def test_resume_checks(tmp_path):
    run(tmp_path, cfg=replace(CFG, steps=10))
    with pytest.raises(MapleInputError, match="stage 'test' cannot resume stage 'sft'"):
        run(tmp_path, stage="sft", resume=True)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MapleInputError, match="no checkpoint"):
        run(tmp_path / "x", resume=tmp_path / "empty")
    with pytest.raises(MapleInputError, match="not found"):
        run(tmp_path / "x", resume=tmp_path / "step_00000999.json")
    assert run(tmp_path / "fresh", resume=True).start_step == 0  # nothing to resume: fresh
    with pytest.raises(MapleInputError, match="already holds checkpoints"):
        run(tmp_path)  # a fresh run would mix with the earlier run's checkpoints
    again = run(tmp_path, cfg=replace(CFG, steps=10), resume=True)
    assert again.start_step == again.step == 10 and again.losses == []


def test_loop_config_from_toml(tmp_path):
    (tmp_path / "loop.toml").write_text("steps = 5\nbetas = [0.9, 0.95]\n")
    cfg = load_config(LoopConfig, tmp_path / "loop.toml", ["grad_clip=0"])
    assert cfg.steps == 5 and cfg.betas == (0.9, 0.95) and cfg.grad_clip == 0.0
    with pytest.raises(MapleInputError, match="warmup_steps"):
        load_config(LoopConfig, None, ["warmup_steps=-1"])
