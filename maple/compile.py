"""Opt-in ``torch.compile`` of the latent rollout's frame (``rollout(..., compiled=True)``).

The rollout stays one function (:func:`maple.rollout.rollout`) with one trace type; compiling
swaps the two calls of its loop body, the backbone transition (``model.transition``) and the
frame's decoding (:func:`maple.rollout.decode_frame`), for their ``torch.compile`` versions
(TorchInductor: fused C++ / OpenMP kernels on a CPU, Triton on a GPU). The eager path is the
reference: the tests check that both give the same trace.

Compiled functions are made once per model (kept while the model lives) and specialise on the
shapes and options they meet (a new batch shape or option set compiles again; Inductor's
on-disk cache, ``TORCHINDUCTOR_CACHE_DIR``, makes a second process start cheaper).
``MAPLE_COMPILE_MODE`` passes a ``torch.compile`` mode (default None: inductor's default).

Meant for rollouts without gradients (the workbench, evaluation, benchmarks): with gradients
it works too, but compiling the backward graphs takes many minutes on a small CPU machine, so
the training stages run eagerly.
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Callable

import torch

_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def compiled_frame(model: torch.nn.Module, decode_frame: Callable) -> tuple[Callable, Callable]:
    """``(transition, decode)``: ``model.transition`` and ``decode_frame`` (the rollout's
    :func:`maple.rollout.decode_frame`, passed in so that this module does not import the
    rollout) compiled for ``model`` (cached per model)."""
    hit = _COMPILED.get(model)
    if hit is None:
        mode = os.environ.get("MAPLE_COMPILE_MODE") or None
        opts = dict(dynamic=False, mode=mode)
        hit = (torch.compile(model.transition, **opts), torch.compile(decode_frame, **opts))
        _COMPILED[model] = hit
    return hit


def reset() -> None:
    """Forget every compiled function (and dynamo's caches), e.g. after changing a model's
    structure in place."""
    _COMPILED.clear()
    torch._dynamo.reset()
