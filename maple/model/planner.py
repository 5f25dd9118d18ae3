"""Planner heads: VAE planners (ORION style) with a GRU waypoint decoder.

A :class:`VAEPlanner` holds ``n`` planners with separate weights, computed together: every
linear map is one matmul for all planners (``(N, d_in) @ (d_in, n * d_out)``) followed by a
gather of each row's planner, so a pool of 8 planners costs one call, not a Python loop.

Per row (an agent token ``h`` (N, D) and its planner index (N,)):

- prior ``p(z | h)`` and posterior ``q(z | h, future)``: diagonal Gaussians of size
  ``latent_dim``, log-sigma (log std) clamped to ``[-logsig_clamp, logsig_clamp]``;
- a GRU decoder that rolls ``z`` (with a mode embedding) into ``W`` waypoint offsets; their
  cumulative sum gives waypoints ``(N, K, W, 2)`` in the agent's own frame (origin at its
  current position, +x along its heading), ``K`` modes (the ego planner: one per navigation
  command; behaviour planners: ``K = 1``), as a residual to an anchor trajectory when one is
  given (the rollout anchors on constant velocity, a standard prior in motion forecasting).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

LatentMode = Literal["posterior", "prior_mean", "prior_sample"]


class GroupedLinear(nn.Module):
    """``n`` independent linear maps; row i uses map ``idx[i]``."""

    def __init__(self, n: int, d_in: int, d_out: int):
        super().__init__()
        self.n, self.d_out = n, d_out
        self.weight = nn.Parameter(torch.empty(d_in, n * d_out))
        self.bias = nn.Parameter(torch.zeros(n, d_out))
        nn.init.uniform_(self.weight, -1 / math.sqrt(d_in), 1 / math.sqrt(d_in))

    def forward(self, x: Tensor, idx: Tensor) -> Tensor:
        if self.n == 1:
            return x @ self.weight + self.bias[0]
        y = (x @ self.weight).view(x.shape[0], self.n, self.d_out)
        sel = idx.view(-1, 1, 1).expand(-1, 1, self.d_out)
        return y.gather(1, sel).squeeze(1) + self.bias[idx]


class GroupedMLP(nn.Module):
    def __init__(self, n: int, d_in: int, d_hidden: int, d_out: int):
        super().__init__()
        self.l1 = GroupedLinear(n, d_in, d_hidden)
        self.l2 = GroupedLinear(n, d_hidden, d_out)

    def forward(self, x: Tensor, idx: Tensor) -> Tensor:
        return self.l2(torch.nn.functional.gelu(self.l1(x, idx)), idx)


@dataclass
class PlanOutput:
    """Planner output for N rows: ``traj`` (N, K, W, 2) waypoints in each agent's frame;
    ``mu_p``, ``logsig_p`` prior and ``mu_q``, ``logsig_q`` posterior (N, L) (posterior None
    without a target); ``z`` (N, L) the latent decoded; ``logp_z`` (N,) log-density of ``z``
    under the prior (the RL action log-probability of a sampled latent)."""

    traj: Tensor
    mu_p: Tensor
    logsig_p: Tensor
    mu_q: Tensor | None
    logsig_q: Tensor | None
    z: Tensor
    logp_z: Tensor


def gaussian_logp(z: Tensor, mu: Tensor, logsig: Tensor) -> Tensor:
    """Log-density of ``z`` under a diagonal Gaussian, summed over the last axis."""
    return (-0.5 * ((z - mu) / logsig.exp()) ** 2 - logsig
            - 0.5 * math.log(2 * math.pi)).sum(-1)


class VAEPlanner(nn.Module):
    """``n`` VAE planners with ``modes`` waypoint modes each (see the module docstring)."""

    def __init__(self, n: int, d_model: int, latent: int, waypoints: int, hidden: int,
                 modes: int = 1, logsig_clamp: float = 5.0, step_scale: float = 4.0):
        super().__init__()
        self.n, self.L, self.W, self.K, self.Hg = n, latent, waypoints, modes, hidden
        self.clamp, self.step_scale = logsig_clamp, step_scale
        self.prior = GroupedMLP(n, d_model, d_model, 2 * latent)
        self.post = GroupedMLP(n, d_model + 3 * waypoints, d_model, 2 * latent)
        self.h0 = GroupedLinear(n, d_model, hidden)
        self.mode_emb = nn.Parameter(torch.randn(modes, latent) * 0.1)
        self.gx = GroupedLinear(n, 2 * latent + 2, 3 * hidden)
        self.gh = GroupedLinear(n, hidden, 3 * hidden)
        self.outp = GroupedLinear(n, hidden, 2)

    def _split(self, y: Tensor) -> tuple[Tensor, Tensor]:
        mu, ls = y.chunk(2, dim=-1)
        return mu, ls.clamp(-self.clamp, self.clamp)

    def decode(self, h: Tensor, z: Tensor, idx: Tensor) -> Tensor:
        """GRU decoder: ``z`` (N, L) -> waypoints (N, K, W, 2) in the agent frame."""
        N, K = z.shape[0], self.K
        zk = z[:, None, :].expand(N, K, self.L)
        mk = self.mode_emb[None].expand(N, K, self.L)
        idx_k = idx.repeat_interleave(K)
        hid = torch.tanh(self.h0(h, idx).repeat_interleave(K, dim=0))  # (N*K, Hg)
        base = torch.cat([zk, mk], -1).reshape(N * K, 2 * self.L)
        prev = base.new_zeros(N * K, 2)
        outs = []
        Hg = self.Hg
        for _ in range(self.W):
            gx = self.gx(torch.cat([base, prev], -1), idx_k)
            gh = self.gh(hid, idx_k)
            r = torch.sigmoid(gx[:, :Hg] + gh[:, :Hg])
            u = torch.sigmoid(gx[:, Hg:2 * Hg] + gh[:, Hg:2 * Hg])
            c = torch.tanh(gx[:, 2 * Hg:] + r * gh[:, 2 * Hg:])
            hid = (1 - u) * c + u * hid
            prev = self.outp(hid, idx_k)
            outs.append(prev)
        off = torch.stack(outs, 1) * self.step_scale  # (N*K, W, 2) metres
        return off.cumsum(1).view(N, K, self.W, 2)

    def forward(self, h: Tensor, idx: Tensor, target: Tensor | None = None,
                target_valid: Tensor | None = None, latent: LatentMode = "prior_mean",
                generator: torch.Generator | None = None, pos_scale: float = 32.0,
                z_given: Tensor | None = None, sample: bool = True,
                base: Tensor | None = None) -> PlanOutput:
        """``h`` (N, D); ``idx`` (N,) planner index; ``target`` (N, W, 2) ground-truth
        waypoints in the agent frame (for the posterior) with ``target_valid`` (N, W);
        ``z_given`` (N, L): decode this latent instead of drawing one (replaying an action);
        ``sample``: in training mode the posterior latent is drawn (reparameterised), else its
        mean is used. ``base`` (N, W, 2): an anchor trajectory in the agent frame (the rollout
        passes constant velocity); the decoder predicts the residual to it, and the posterior
        sees the target's residual."""
        mu_p, ls_p = self._split(self.prior(h, idx))
        mu_q = ls_q = None
        if target is not None:
            tv = target_valid.to(h.dtype)
            res = target if base is None else target - base
            tin = torch.cat([(res / pos_scale * tv[..., None]).flatten(1), tv], -1)
            mu_q, ls_q = self._split(self.post(torch.cat([h, tin], -1), idx))
        if z_given is not None:
            z = z_given.detach()
        elif latent == "posterior":
            if mu_q is None:
                raise ValueError("latent='posterior' needs a target")
            eps = torch.randn(mu_q.shape, generator=generator, device=h.device, dtype=h.dtype)
            z = mu_q + eps * ls_q.exp() if (self.training and sample) else mu_q
        elif latent == "prior_sample":
            eps = torch.randn(mu_p.shape, generator=generator, device=h.device, dtype=h.dtype)
            z = (mu_p + eps * ls_p.exp()).detach()
        elif latent == "prior_mean":
            z = mu_p
        else:
            raise ValueError(f"unknown latent mode {latent!r}")
        logp = gaussian_logp(z.detach(), mu_p, ls_p)
        traj = self.decode(h, z, idx)
        if base is not None:
            traj = traj + base[:, None]
        return PlanOutput(traj, mu_p, ls_p, mu_q, ls_q, z, logp)
