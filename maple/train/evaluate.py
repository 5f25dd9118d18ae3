"""Held-out evaluation used after every stage and by the learning script.

- :func:`open_loop`: the ego's single-step plan (one forward pass, rollout off) against its
  logged future: ADE and FDE over the 6 waypoints (3 s at 2 Hz), beside a constant-velocity
  baseline that extrapolates the perceived position with the perceived speed and heading.
- :func:`rollout_eval`: latent rollouts of the held-out windows with rewards: mean total
  return and its terms, collision rate, minimum TTC.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from maple.data.dataset import Batch
from maple.rollout import rollout
from maple.scene.types import DT


def model_device(model) -> torch.device:
    """The device of a model's parameters (CPU for a model without any)."""
    p = next(iter(model.parameters()), None)
    return torch.device("cpu") if p is None else p.device


def constant_velocity(batch: Batch) -> torch.Tensor:
    """Waypoints (B, A, W, 2) of every agent at constant speed and heading from its perceived
    state, at the batch's waypoint times."""
    p = batch.perceived  # (B, A, 6) [x, y, cos, sin, v, a]
    W = batch.future.shape[3]
    t = (torch.arange(1, W + 1, dtype=p.dtype, device=p.device) * DT)[None, :] \
        * batch.waypoint_stride[:, None]
    d = p[..., 4:5] * t[:, None, :]  # (B, A, W)
    return torch.stack([p[..., 0:1] + d * p[..., 2:3], p[..., 1:2] + d * p[..., 3:4]], -1)


@torch.no_grad()
def open_loop(model, batches: Iterable[Batch]) -> dict[str, float]:
    """Ego ADE / FDE (metres) of the model and of constant velocity, over valid waypoints."""
    model.eval()
    device = model_device(model)
    sums = dict(ade=0.0, fde=0.0, cv_ade=0.0, cv_fde=0.0, react_ade=0.0, react_cv_ade=0.0)
    n = nf = nr = 0
    for b in batches:
        b = b.to(device)
        tr = rollout(model, b, horizon=0, policy="greedy", rewards=False)
        gt = b.future[:, :, 0, :, :2]
        gv = b.future_valid[:, :, 0]
        cv = constant_velocity(b)
        Nc = tr.num_controlled
        err = (tr.plans[:, 0, 0] - gt[:, 0]).norm(dim=-1)
        cerr = (cv[:, 0] - gt[:, 0]).norm(dim=-1)
        v = gv[:, 0]
        sums["ade"] += float(err[v].sum())
        sums["cv_ade"] += float(cerr[v].sum())
        n += int(v.sum())
        last = v[:, -1]
        sums["fde"] += float(err[:, -1][last].sum())
        sums["cv_fde"] += float(cerr[:, -1][last].sum())
        nf += int(last.sum())
        if Nc > 1:
            rv = gv[:, 1:Nc] & b.agent_mask[:, 1:Nc, None]
            rerr = (tr.plans[:, 1:, 0] - gt[:, 1:Nc]).norm(dim=-1)
            rcerr = (cv[:, 1:Nc] - gt[:, 1:Nc]).norm(dim=-1)
            sums["react_ade"] += float(rerr[rv].sum())
            sums["react_cv_ade"] += float(rcerr[rv].sum())
            nr += int(rv.sum())
    out = {
        "eval/ego_ade": sums["ade"] / max(n, 1), "eval/ego_fde": sums["fde"] / max(nf, 1),
        "eval/cv_ade": sums["cv_ade"] / max(n, 1), "eval/cv_fde": sums["cv_fde"] / max(nf, 1),
        "eval/react_ade": sums["react_ade"] / max(nr, 1),
        "eval/react_cv_ade": sums["react_cv_ade"] / max(nr, 1),
    }
    out["eval/ade_ratio_vs_cv"] = out["eval/ego_ade"] / max(out["eval/cv_ade"], 1e-9)
    return out


@torch.no_grad()
def rollout_eval(model, batches: Iterable[Batch], *, policy: str = "greedy",
                 group_size: int = 1, ego_mode: str = "command", select_planners: bool = False,
                 background: str = "motion", reward_config=None, seed: int = 0
                 ) -> dict[str, float]:
    """Mean reward terms and safety figures of latent rollouts over held-out batches."""
    model.eval()
    device = model_device(model)
    gen = torch.Generator(device=device).manual_seed(seed)
    acc: dict[str, float] = {}
    count = 0
    for b in batches:
        b = b.to(device)
        tr = rollout(model, b, policy=policy, group_size=group_size, ego_mode=ego_mode,
                     select_planners=select_planners, background=background,
                     reward_config=reward_config, generator=gen)
        n = tr.num_rollouts
        for k, v in tr.rewards.as_metrics().items():
            acc[k] = acc.get(k, 0.0) + v * n
        count += n
    return {f"eval/{k}": v / max(count, 1) for k, v in acc.items()}
