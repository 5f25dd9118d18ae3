"""The opt-in compiled rollout (torch.compile of the frame) gives the eager trace.

Inference only (the workbench's and evaluation's path): compiling the backward graph of a
training rollout takes many minutes on two cores, so training stays eager."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from maple.rollout import rollout
from tests.model.conftest import tiny_model

pytestmark = pytest.mark.slow  # compiling takes a minute on two cores


def assert_same_trace(a, b, tol=1e-5):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if not torch.is_tensor(x):
            continue
        if x.is_floating_point():
            both = torch.isfinite(x) & torch.isfinite(y)
            assert torch.equal(both, torch.isfinite(x)), f.name
            torch.testing.assert_close(x[both], y[both], rtol=tol, atol=tol, msg=f.name)
        else:
            assert torch.equal(x, y), f.name


def test_compiled_rollout_equals_eager(tiny_batch, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    model = tiny_model().eval()
    NR = tiny_batch.num_reactive
    po = torch.full((tiny_batch.batch_size * 2, NR), -1)
    po[1::2] = 2  # the second group member drives every reactive agent with planner 2
    kw = dict(group_size=2, policy="greedy", ego_mode=torch.tensor([False, True]),
              select_planners=torch.tensor([True, False]), planner_override=po)
    with torch.inference_mode():
        eager = rollout(model, tiny_batch, **kw)
        compiled = rollout(model, tiny_batch, compiled=True, **kw)
        again = rollout(model, tiny_batch, compiled=True, **kw)  # the cached compiled frame
    # float32 rounding: positions of tens of metres carry ~1e-5 m, and the accelerations
    # (differences of speeds over 0.5 s) double it
    assert_same_trace(eager, compiled, tol=5e-5)
    assert_same_trace(compiled, again, tol=0.0)
    assert eager.rewards is not None
    torch.testing.assert_close(eager.rewards.total, compiled.rewards.total, rtol=1e-5,
                               atol=1e-5)
