"""The planner pool: VAE planners (ORION style) with a GRU waypoint decoder, as one module.

:class:`PlannerPool` holds the ego planner P^e (pool id 0, ``K`` modes: one per navigation
command) and the ``N_P`` behaviour planners P^1..P^N_P (pool ids 1..N_P, one mode each), each
with its own weights, and computes all of them together: every linear map is one matmul for
all ``1 + N_P`` planners (``(rows, d_in) @ (d_in, n * d_out)``) followed by a gather of each
row's planner (:class:`GroupedLinear`), so the ego's modes and a reactive scene's mix of
planners cost one call per layer, not a call per planner.

Per controlled agent (a token ``h`` (D,) and its pool id):

- prior ``p(z | h)`` and posterior ``q(z | h, future)``: diagonal Gaussians of size
  ``latent_dim``, log-sigma (log std) clamped to ``[-logsig_clamp, logsig_clamp]``;
- a GRU decoder that rolls ``z`` (with a mode embedding) into ``W`` waypoint offsets; their
  cumulative sum gives waypoints in the agent's own frame (origin at its current position, +x
  along its heading), as a residual to an anchor trajectory when one is given (the rollout
  anchors on constant velocity, a standard prior in motion forecasting). The ego decodes its
  one latent under each of its ``K`` mode embeddings; behaviour planners share one embedding.

The GRU is the standard one (``r``, ``u`` gates, candidate ``c``; input ``[z, mode, previous
offset]``). Its input projection is split into the part that is constant over the waypoints
(``[z, mode]``, projected once) and the previous offset; the offset is itself a linear map of
the previous hidden state, so its projection is folded into the recurrent matmul
(:meth:`PlannerPool.gru_weights`): one grouped matmul per waypoint, and the output layer runs
once on all waypoints. This is the same function as feeding the offsets back step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

LatentMode = Literal["posterior", "prior_mean", "prior_sample"]


class GroupedLinear(nn.Module):
    """``n`` independent linear maps; row i uses map ``idx[i]``. ``weight`` (d_in, n * d_out)
    holds the maps side by side, ``bias`` (n, d_out)."""

    def __init__(self, n: int, d_in: int, d_out: int):
        super().__init__()
        self.n, self.d_out = n, d_out
        self.weight = nn.Parameter(torch.empty(d_in, n * d_out))
        self.bias = nn.Parameter(torch.zeros(n, d_out))
        nn.init.uniform_(self.weight, -1 / math.sqrt(d_in), 1 / math.sqrt(d_in))

    def forward(self, x: Tensor, sel: Tensor) -> Tensor:
        """``x`` (R, d_in); ``sel`` (R, d_out) column indices from :func:`group_columns`."""
        return grouped_matmul(x, self.weight, self.bias.reshape(-1), sel)


def group_columns(idx: Tensor, d_out: int) -> Tensor:
    """Column indices (R, d_out) of each row's map in an ``(R, n * d_out)`` grouped product,
    for planner indices ``idx`` (R,)."""
    return idx[:, None] * d_out + torch.arange(d_out, device=idx.device)


def grouped_matmul(x: Tensor, weight: Tensor, bias: Tensor, sel: Tensor) -> Tensor:
    """``x @ weight + bias`` for all maps, then each row's own columns ``sel``: (R, d_out)."""
    return torch.addmm(bias, x, weight).gather(1, sel)


class GroupedMLP(nn.Module):
    def __init__(self, n: int, d_in: int, d_hidden: int, d_out: int):
        super().__init__()
        self.l1 = GroupedLinear(n, d_in, d_hidden)
        self.l2 = GroupedLinear(n, d_hidden, d_out)

    def forward(self, x: Tensor, sel1: Tensor, sel2: Tensor) -> Tensor:
        return self.l2(torch.nn.functional.gelu(self.l1(x, sel1)), sel2)


@dataclass
class PlannerRows:
    """Index tables of one planner assignment (fixed during a rollout), built by
    :meth:`PlannerPool.rows`. ``pid`` (N, Nc) pool id per controlled slot (slot 0 the ego); agent
    rows are the N * Nc (sample, slot) pairs, decoder rows the N * Rd (sample, ego mode) and
    (sample, reactive slot) pairs, in that order per sample: Rd = E + Nc - 1 with ``ego_rows``
    E = K (every ego mode decoded) or 1 (only the mode the ego follows, given per call)."""

    pid: Tensor
    ego_rows: int
    slot_of_row: Tensor  # (Rd,) controlled slot of each decoder row of a sample
    mode_of_row: Tensor  # (Rd,) mode-embedding row (ego modes 0..K-1, behaviour K; E = 1: 0)
    sel: dict[int, Tensor]  # d_out -> (N * Nc, d_out) columns of the agent rows
    dsel: dict[int, Tensor]  # d_out -> (N * Rd, d_out) columns of the decoder rows
    wsel: Tensor  # (N * Rd * W, 2) output-layer columns, rows in (row, waypoint) order

    @property
    def num_controlled(self) -> int:
        return int(self.pid.shape[1])


@dataclass
class GRUWeights:
    """The decoder's recurrent maps with the fed-back offset folded in (see the module
    docstring), side by side for all planners: ``w0`` / ``b0`` the first waypoint's (previous
    offset 0), ``w`` / ``b`` the later ones'; columns per planner ``[ru (2H) | c_x (H) |
    c_h (H)]``; weights (H, n * 4H), biases (n * 4H,)."""

    w0: Tensor
    b0: Tensor
    w: Tensor
    b: Tensor


@dataclass
class PoolOutput:
    """Planner outputs of N samples with Nc controlled slots (slot 0 the ego): ``ego`` (N, E, W,
    2) the ego's modes (E = K, or 1: the followed mode) and ``traj`` (N, Nc - 1, W, 2) the
    reactive plans, in each agent's frame;
    ``mu_p``, ``logsig_p`` prior and ``mu_q``, ``logsig_q`` posterior (N, Nc, L) (posterior None
    without a target); ``z`` (N, Nc, L) the latents decoded; ``logp_z`` (N, Nc) their
    log-density under the prior (the RL action log-probability; zeros unless asked for)."""

    ego: Tensor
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


class PlannerPool(nn.Module):
    """P^e (id 0, ``ego_modes`` modes) and ``n_behaviour`` behaviour planners (ids 1..N_P); see
    the module docstring."""

    def __init__(self, n_behaviour: int, d_model: int, latent: int, waypoints: int,
                 hidden: int, ego_modes: int, logsig_clamp: float = 5.0,
                 step_scale: float = 4.0):
        super().__init__()
        n = 1 + n_behaviour
        self.n, self.L, self.W, self.K, self.Hg = n, latent, waypoints, ego_modes, hidden
        self.clamp, self.step_scale = logsig_clamp, step_scale
        self.prior = GroupedMLP(n, d_model, d_model, 2 * latent)
        self.post = GroupedMLP(n, d_model + 3 * waypoints, d_model, 2 * latent)
        self.h0 = GroupedLinear(n, d_model, hidden)
        # rows 0..K-1: the ego's command modes; row K: the behaviour planners' one mode
        self.mode_emb = nn.Parameter(torch.randn(ego_modes + 1, latent) * 0.1)
        self.gx = GroupedLinear(n, 2 * latent + 2, 3 * hidden)
        self.gh = GroupedLinear(n, hidden, 3 * hidden)
        self.outp = GroupedLinear(n, hidden, 2)

    # ---- index tables and folded weights (once per rollout) ---------------------------------
    def rows(self, pid: Tensor, all_ego_modes: bool = True) -> PlannerRows:
        """The index tables of assignment ``pid`` (N, Nc) (pool ids; slot 0 must be 0; padding
        slots may hold any valid id). ``all_ego_modes``: decode every ego mode, else only the
        one the ego follows (passed to :meth:`forward` as ``ego_mode``)."""
        N, Nc = pid.shape
        dev = pid.device
        K, W, L, H = self.K, self.W, self.L, self.Hg
        E = K if all_ego_modes else 1
        slot = torch.cat([torch.zeros(E, dtype=torch.int64, device=dev),
                          torch.arange(1, Nc, device=dev)])
        mode = torch.cat([torch.arange(E, device=dev),
                          torch.full((Nc - 1,), K, dtype=torch.int64, device=dev)])
        flat = pid.reshape(-1)
        dflat = pid[:, slot].reshape(-1)
        sel = {d: group_columns(flat, d) for d in {2 * L, self.prior.l1.d_out, H}}
        dsel = {d: group_columns(dflat, d) for d in {3 * H, 4 * H}}
        wsel = group_columns(dflat.repeat_interleave(W), 2)
        return PlannerRows(pid, E, slot, mode, sel, dsel, wsel)

    def gru_weights(self) -> GRUWeights:
        """The recurrent maps of every planner with the previous offset's projection folded
        in: with ``prev = hid @ Wo + bo`` and the offset rows ``Wp`` of the input map,
        ``prev @ Wp = hid @ (Wo Wp) + bo Wp``."""
        n, H, L = self.n, self.Hg, self.L
        wh = self.gh.weight.view(H, n, 3 * H)
        bh = self.gh.bias  # (n, 3H)
        wp = self.gx.weight[2 * L:].view(2, n, 3 * H).transpose(0, 1)  # (n, 2, 3H)
        wo = self.outp.weight.view(H, n, 2).transpose(0, 1)  # (n, H, 2)
        wf = torch.bmm(wo, wp).transpose(0, 1)  # (H, n, 3H): hid -> the offset's input part
        bf = torch.bmm(self.outp.bias[:, None], wp)[:, 0]  # (n, 3H)
        zero_w = wh.new_zeros(H, n, H)
        zero_b = bh.new_zeros(n, H)
        w0 = torch.cat([wh[..., :2 * H], zero_w, wh[..., 2 * H:]], -1)
        b0 = torch.cat([bh[:, :2 * H], zero_b, bh[:, 2 * H:]], -1)
        w = torch.cat([wh[..., :2 * H] + wf[..., :2 * H], wf[..., 2 * H:], wh[..., 2 * H:]], -1)
        b = torch.cat([bh[:, :2 * H] + bf[:, :2 * H], bf[:, 2 * H:], bh[:, 2 * H:]], -1)
        return GRUWeights(w0.reshape(H, -1), b0.reshape(-1), w.reshape(H, -1), b.reshape(-1))

    # ---- parts -------------------------------------------------------------------------------
    def _split(self, y: Tensor) -> tuple[Tensor, Tensor]:
        mu, ls = y.chunk(2, dim=-1)
        return mu, ls.clamp(-self.clamp, self.clamp)

    def decode(self, h: Tensor, z: Tensor, rows: PlannerRows, gru: GRUWeights | None = None,
               ego_mode: Tensor | None = None) -> Tensor:
        """GRU decoder: tokens ``h`` and latents ``z`` (N * Nc, ·) of the agent rows ->
        waypoint offsets (N, Rd, W, 2) of the decoder rows (the ego's modes, then the
        reactive slots), in each agent's frame. ``ego_mode`` (N,): the ego's mode when
        ``rows`` decode only that one."""
        gru = self.gru_weights() if gru is None else gru
        Nc = rows.num_controlled
        N = h.shape[0] // Nc
        H, L, W = self.Hg, self.L, self.W
        Rd = rows.slot_of_row.shape[0]
        hid = torch.tanh(self.h0(h, rows.sel[H])).view(N, Nc, H)[:, rows.slot_of_row]
        hid = hid.reshape(N * Rd, H)
        zr = z.view(N, Nc, L)[:, rows.slot_of_row]  # (N, Rd, L)
        if rows.ego_rows == 1:
            if ego_mode is None:
                raise ValueError("these rows decode one ego mode: pass ego_mode")
            midx = torch.cat([ego_mode[:, None], rows.mode_of_row[1:].expand(N, Rd - 1)], 1)
            mr = self.mode_emb[midx]  # (N, Rd, L)
        else:
            mr = self.mode_emb[rows.mode_of_row].expand(N, Rd, L)
        # the input map's constant part ([z, mode]), placed in the [ru | c_x | c_h] columns
        wx = self.gx.weight[:2 * L]
        cx = grouped_matmul(torch.cat([zr, mr], -1).reshape(N * Rd, 2 * L), wx,
                            self.gx.bias.reshape(-1), rows.dsel[3 * H])  # (N*Rd, 3H)
        cx = torch.nn.functional.pad(cx, (0, H))
        hids = []
        for k in range(W):
            y = grouped_matmul(hid, gru.w0 if k == 0 else gru.w, gru.b0 if k == 0 else gru.b,
                               rows.dsel[4 * H]) + cx
            y_ru, y_cx, y_ch = y.split((2 * H, H, H), 1)
            r, u = torch.sigmoid(y_ru).chunk(2, 1)
            c = torch.tanh(torch.addcmul(y_cx, r, y_ch))
            hid = torch.addcmul(c, u, hid - c)
            hids.append(hid)
        hs = torch.stack(hids, 1).reshape(N * Rd * W, H)
        off = grouped_matmul(hs, self.outp.weight, self.outp.bias.reshape(-1), rows.wsel)
        return (off.view(N, Rd, W, 2) * self.step_scale).cumsum(2)

    def forward(self, h: Tensor, rows: PlannerRows, target: Tensor | None = None,
                target_valid: Tensor | None = None, latent: LatentMode = "prior_mean",
                generator: torch.Generator | None = None, pos_scale: float = 32.0,
                z_given: Tensor | None = None, sample: bool = True,
                base: Tensor | None = None, need_logp: bool = False,
                gru: GRUWeights | None = None, ego_mode: Tensor | None = None) -> PoolOutput:
        """``h`` (N, Nc, D) tokens of the controlled slots (slot 0 the ego); ``rows`` their
        planners (:meth:`rows`); ``target`` (N, Nc, W, 2) ground-truth waypoints in each
        agent's frame (for the posterior) with ``target_valid`` (N, Nc, W); ``z_given`` (N, Nc,
        L): decode these latents instead of drawing (replaying actions); ``sample``: in
        training mode the posterior latent is drawn (reparameterised), else its mean is used.
        ``base`` (N, Nc, W, 2): anchor trajectories in each agent's frame (the rollout passes
        constant velocity); the decoder predicts the residual to it, and the posterior sees
        the target's residual. ``need_logp``: compute the prior log-density of the latents.
        ``gru``: :meth:`gru_weights`, computed once per rollout by the caller (else here).
        ``ego_mode`` (N,): the ego's mode, when ``rows`` decode only the followed one."""
        N, Nc, D = h.shape
        L = self.L
        hf = h.reshape(N * Nc, D)
        mu_p, ls_p = self._split(self.prior(hf, rows.sel[D], rows.sel[2 * L]))
        mu_q = ls_q = None
        if target is not None:
            tv = target_valid.to(h.dtype)
            res = target if base is None else target - base
            tin = torch.cat([(res / pos_scale * tv[..., None]).flatten(2), tv], -1)
            x = torch.cat([h, tin], -1).reshape(N * Nc, -1)
            mu_q, ls_q = self._split(self.post(x, rows.sel[D], rows.sel[2 * L]))
        if z_given is not None:
            z = z_given.detach().reshape(N * Nc, L)
        elif latent == "posterior":
            if mu_q is None:
                raise ValueError("latent='posterior' needs a target")
            if self.training and sample:
                eps = torch.randn(mu_q.shape, generator=generator, device=h.device,
                                  dtype=h.dtype)
                z = mu_q + eps * ls_q.exp()
            else:
                z = mu_q
        elif latent == "prior_sample":
            eps = torch.randn(mu_p.shape, generator=generator, device=h.device, dtype=h.dtype)
            z = (mu_p + eps * ls_p.exp()).detach()
        elif latent == "prior_mean":
            z = mu_p
        else:
            raise ValueError(f"unknown latent mode {latent!r}")
        logp = (gaussian_logp(z.detach(), mu_p, ls_p).view(N, Nc) if need_logp
                else mu_p.new_zeros(N, Nc))
        traj = self.decode(hf, z, rows, gru, ego_mode)  # (N, Rd, W, 2)
        E = rows.ego_rows
        ego, react = traj[:, :E], traj[:, E:]
        if base is not None:
            ego = ego + base[:, :1]
            react = react + base[:, 1:]
        view = lambda t: None if t is None else t.view(N, Nc, L)  # noqa: E731
        return PoolOutput(ego, react, view(mu_p), view(ls_p), view(mu_q), view(ls_q),
                          view(z), logp)

    # ---- checkpoints of the earlier layout -------------------------------------------------
    @staticmethod
    def merge_legacy(state: dict[str, Tensor], prefix_ego: str, prefix_pool: str,
                     prefix_new: str) -> dict[str, Tensor]:
        """A state dict with the earlier two-module layout (``ego_planner.*`` with one planner
        and K modes, ``planners.*`` with N_P planners and one mode) merged into this one's
        (``planner_pool.*``: weights side by side, ego first; mode embeddings stacked)."""
        ego = {k[len(prefix_ego):]: v for k, v in state.items() if k.startswith(prefix_ego)}
        pool = {k[len(prefix_pool):]: v for k, v in state.items() if k.startswith(prefix_pool)}
        if not ego or set(ego) != set(pool):
            return dict(state)
        out = {k: v for k, v in state.items()
               if not (k.startswith(prefix_ego) or k.startswith(prefix_pool))}
        for name, e in ego.items():
            p = pool[name]
            axis = 1 if name.endswith(".weight") else 0
            out[prefix_new + name] = torch.cat([e, p], axis)
        return out
