from __future__ import annotations

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from maple.errors import MapleInputError
from maple.train.checkpoint import load_checkpoint
from maple.train.distributed import (
    DistInfo,
    all_reduce_mean,
    init_distributed,
    shard_indices,
    shutdown,
    unwrap,
    wrap_ddp,
)
from maple.train.loop import LoopConfig, run_loop
from maple.train.metrics import read_metrics

from .helpers import mse_step, regression_data, tiny_mlp

GLOBAL_BATCH = 16
CFG = LoopConfig(steps=6, lr=5e-2, warmup_steps=2, log_every=1, ckpt_every=3, progress=False)
TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


def fixed_batches(info: DistInfo):
    """Every step: this rank's contiguous share of the same global batch."""
    x, y = regression_data(n=GLOBAL_BATCH)
    idx = torch.tensor(shard_indices(GLOBAL_BATCH, info, shuffle=False))

    def factory(start_step):
        while True:
            yield x[idx], y[idx]

    return factory


def _worker(rank: int, world_size: int, port: int, out_dir: str) -> None:
    os.environ.update(
        RANK=str(rank),
        WORLD_SIZE=str(world_size),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(1)
    info = init_distributed("cpu")
    try:
        assert info.backend == "gloo" and info.world_size == world_size and info.active
        mean = all_reduce_mean({"a": float(rank), "b": 1.0}, info)
        assert mean == {"a": (world_size - 1) / 2, "b": 1.0}
        run_loop(
            CFG, tiny_mlp(), mse_step, fixed_batches(info), out_dir=out_dir, stage="ddp", dist=info
        )
    finally:
        shutdown(info)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(180)
def test_two_processes_match_one_process(tmp_path, monkeypatch):
    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    single = run_loop(
        CFG,
        tiny_mlp(),
        mse_step,
        fixed_batches(DistInfo()),
        out_dir=tmp_path / "single",
        stage="ddp",
    )

    mp.spawn(_worker, args=(2, free_port(), str(tmp_path / "ddp")), nprocs=2, join=True)

    a = load_checkpoint(single.checkpoint).model_state
    b = load_checkpoint(tmp_path / "ddp" / "step_00000006.json").model_state
    for k in a:
        torch.testing.assert_close(b[k], a[k], atol=1e-6, rtol=0)
    records = read_metrics(tmp_path / "ddp" / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(CFG.steps))  # written once, by rank 0
    losses = [r["loss/ddp"] for r in records]
    assert losses == pytest.approx(single.losses, abs=1e-6)  # rank mean = global-batch loss


def test_shard_indices_split_global_batches():
    n, b, world = 37, 3, 4
    single = shard_indices(n, DistInfo(), seed=5, epoch=2, per_rank_batch=b * world)
    shards = [
        shard_indices(n, DistInfo(rank=r, world_size=world), seed=5, epoch=2, per_rank_batch=b)
        for r in range(world)
    ]
    assert all(len(s) == len(single) // world for s in shards)
    for k in range(len(single) // (b * world)):
        joined = [i for s in shards for i in s[k * b : (k + 1) * b]]
        assert joined == single[k * b * world : (k + 1) * b * world]
    assert shard_indices(n, DistInfo(), seed=5, epoch=3) != shard_indices(n, DistInfo(), seed=5)
    assert shard_indices(10, DistInfo(rank=1, world_size=2), shuffle=False) == [5, 6, 7, 8, 9]
    assert shard_indices(5, DistInfo(rank=1, world_size=2), shuffle=False) == [2, 3]


def test_single_process_without_torchrun(monkeypatch):
    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    info = init_distributed("cpu")
    assert (info.rank, info.world_size, info.is_main, info.backend) == (0, 1, True, None)
    assert info.device == torch.device("cpu") and not info.active
    model = tiny_mlp()
    assert wrap_ddp(model, info) is model and unwrap(model) is model
    assert all_reduce_mean({"x": 2}, info) == {"x": 2.0}
    t = torch.ones(2)
    assert all_reduce_mean(t, info) is t
    shutdown(info)  # no process group: nothing to do


def test_bad_environment(monkeypatch):
    monkeypatch.setenv("RANK", "zero")
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "0")
    monkeypatch.setenv("MASTER_ADDR", "127.0.0.1")
    with pytest.raises(MapleInputError, match="RANK"):
        init_distributed("cpu")
    for var in TORCHRUN_VARS:
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(MapleInputError, match="one of"):
        init_distributed("tpu")
