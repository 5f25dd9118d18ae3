"""The training batch stream: DataLoader workers give the very batches of the in-process path."""

from __future__ import annotations

import dataclasses
import multiprocessing

import pytest
import torch

from maple.data import SampleConfig, SceneWindowDataset
from maple.scene.generator import generate_scene
from maple.train.data import DataConfig, batch_stream


@pytest.fixture(scope="module")
def dataset():
    scenes = [generate_scene("HighwayCutIn", 0), generate_scene("Accident", 1)]
    return SceneWindowDataset(scenes, SampleConfig(), window_step=4, random_rate=True, seed=3)


def take(factory, start: int, n: int):
    it = factory(start)
    out = [next(it) for _ in range(n)]
    it.close()
    return out


def same_batch(a, b) -> bool:
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if torch.is_tensor(x):
            if x.dtype != y.dtype or x.shape != y.shape or not torch.equal(x, y):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("workers", [1, 2])
def test_loader_workers_yield_the_in_process_batches(dataset, workers):
    # 3 batches of 12 over a small dataset cross an epoch boundary (new permutation, new
    # per-epoch random rates); repeat=2 yields every batch twice (GRPO inner iterations)
    ref = take(batch_stream(dataset, 12, seed=7, repeat=2), 0, 6)
    got = take(batch_stream(dataset, 12, seed=7, repeat=2, workers=workers, prefetch=2), 0, 6)
    assert len(dataset) < 36
    assert all(same_batch(a, b) for a, b in zip(ref, got, strict=True))
    assert same_batch(ref[0], ref[1]) and not same_batch(ref[0], ref[2])
    # a resumed stream (start step 3) is the same stream
    again = take(batch_stream(dataset, 12, seed=7, repeat=2, workers=workers), 3, 3)
    assert all(same_batch(a, b) for a, b in zip(ref[3:], again, strict=True))


def test_the_loader_leaves_the_global_rng_alone(dataset):
    # the step samples from torch's global RNG, which a resumed run restores from its
    # checkpoint: starting the loader must not draw from it
    torch.manual_seed(5)
    ref = torch.rand(3)
    torch.manual_seed(5)
    take(batch_stream(dataset, 4, seed=0, workers=1), 0, 1)
    assert torch.equal(torch.rand(3), ref)


def test_closing_the_stream_stops_the_workers(dataset):
    before = len(multiprocessing.active_children())
    it = batch_stream(dataset, 4, seed=0, workers=2)(0)
    next(it)
    assert len(multiprocessing.active_children()) >= before + 2
    it.close()
    assert len(multiprocessing.active_children()) == before


def test_loader_options_are_checked():
    with pytest.raises(ValueError, match="loader_workers"):
        DataConfig(loader_workers=-1)
    with pytest.raises(ValueError, match="prefetch"):
        DataConfig(prefetch=0)
