"""Tiny models and data for the training tests."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor, nn

from maple.train.loop import StepOutput


def tiny_mlp(seed: int = 0, d_in: int = 4, hidden: int = 8, d_out: int = 2) -> nn.Module:
    """A 2-layer MLP with deterministic initial weights."""
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, d_out))


def regression_data(n: int = 64, seed: int = 1, d_in: int = 4, d_out: int = 2):
    """Inputs and targets of a noiseless linear map (a trivial regression task)."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d_in, generator=gen)
    w = torch.randn(d_in, d_out, generator=gen)
    return x, x @ w


def mse_step(model: nn.Module, batch: tuple[Tensor, Tensor], step: int) -> StepOutput:
    x, y = batch
    loss = ((model(x) - y) ** 2).mean()
    return StepOutput(loss=loss, metrics={"loss/test/mse": loss.item()}, num_samples=len(x))


def cycling_batches(x: Tensor, y: Tensor, batch: int):
    """A factory: batch k (k = step) is rows [k*batch, (k+1)*batch) modulo the data size."""

    def factory(start_step: int) -> Iterator[tuple[Tensor, Tensor]]:
        step = start_step
        n = len(x)
        while True:
            idx = torch.arange(step * batch, (step + 1) * batch) % n
            yield x[idx], y[idx]
            step += 1

    return factory
