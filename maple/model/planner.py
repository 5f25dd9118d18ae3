"""The planner pool: VAE planners (ORION style) with a GRU waypoint decoder, as one module.

:class:`PlannerPool` holds the ego planner P^e (pool id 0, ``K`` modes: one per navigation
command) and the ``N_P`` behaviour planners P^1..P^N_P (pool ids 1..N_P, one mode each), each
with its own weights, and computes all of them together: every linear map is one grouped
matmul over the rows of all ``1 + N_P`` planners (:class:`GroupedLinear`, weights
``(n, d_in, d_out)``), so the ego's modes and a scene's mix of reactive planners cost one call
per layer, not a call per planner.

Per controlled agent (a token ``h`` (D,) and its pool id):

- prior ``p(z | h)`` and posterior ``q(z | h, future)``: diagonal Gaussians of size
  ``latent_dim``, log-sigma (log std) clamped to ``[-logsig_clamp, logsig_clamp]``;
- a GRU decoder that rolls ``z`` (with a mode embedding) into ``W`` waypoint offsets; their
  cumulative sum gives waypoints in the agent's own frame (origin at its current position, +x
  along its heading), as a residual to an anchor trajectory when one is given (the rollout
  anchors on constant velocity, a standard prior in motion forecasting). The ego decodes its
  one latent under each of its ``K`` mode embeddings (or only the mode it follows); behaviour
  planners share one embedding.

The GRU is the standard one (``r``, ``u`` gates, candidate ``c``; input ``[z, mode, previous
offset]``). Its input projection is split into the part that is constant over the waypoints
(``[z, mode]``, projected once) and the previous offset; the offset is itself a linear map of
the previous hidden state, so its projection is folded into the recurrent matmul
(:meth:`PlannerPool.gru_weights`): one grouped matmul per waypoint, and the output layer runs
once on all waypoints. This is the same function as feeding the offsets back step by step.

Grouped matmuls (:class:`Grouping`): rows are sorted by planner once per planner assignment
and go through ``torch._grouped_mm`` (each planner's rows times its own weights: no wasted
work), where this torch build runs it for the device and dtype in eager mode; otherwise (and
inside ``torch.compile``) every row is multiplied by all planners' weights side by side and
its own columns are gathered. Both give the same values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

from maple.scene.types import AgentType

# Behaviour planner of each behaviour category for vehicles (Behavior value -> pool id), with
# a pool of at least 8 planners: cyclists and pedestrians have planners of their own, so that
# every planner of the paper's pool (N_P = 8) is trained in SFT, and an imported real scene
# (behaviour unknown) still gives cyclists and pedestrians their own planner.
PLANNER_OF_BEHAVIOR = (1, 2, 3, 4, 5, 6)  # UNKNOWN, aggressive, cautious, rule-compliant,
# high-comfort, distracted
CYCLIST_PLANNER, PEDESTRIAN_PLANNER = 7, 8


def default_planner(behavior: Tensor, num_planners: int, types: Tensor | None = None
                    ) -> Tensor:
    """Pool id (1..N_P) of each reactive agent's behaviour planner at the start of a rollout
    (the paper: "for each reactive agent we select an action planner based on the agent's
    behavior").

    With ``num_planners >= 8`` and ``types`` given: cars and trucks by behaviour category
    (:data:`PLANNER_OF_BEHAVIOR`: UNKNOWN 1, aggressive 2, cautious 3, rule-compliant 4,
    high-comfort 5, distracted 6), cyclists 7, pedestrians and static objects 8; planners
    beyond 8 are reached only through the selector. Otherwise category b -> ``1 + b mod N_P``.
    """
    b = behavior.clamp(min=0)
    if types is None or num_planners < 8:
        return 1 + b % num_planners
    table = torch.tensor(PLANNER_OF_BEHAVIOR, device=b.device)
    pid = table[b.clamp(max=len(PLANNER_OF_BEHAVIOR) - 1)]
    t = types.to(b.device)
    pid = torch.where(t == int(AgentType.CYCLIST), CYCLIST_PLANNER, pid)
    return torch.where((t == int(AgentType.PEDESTRIAN)) | (t == int(AgentType.STATIC)),
                       PEDESTRIAN_PLANNER, pid)


LatentMode = Literal["posterior", "prior_mean", "prior_sample"]

OUTPUT_INIT_SCALE = 0.01
"""The decoder's output layer starts at this fraction of the default uniform init, so that an
untrained planner decodes (nearly) its anchor trajectory, constant velocity: the planning loss
starts at the anchor's error (m^2), not at that of random offsets of metres per waypoint."""

_GROUPED_MM_OK: dict[tuple[str, torch.dtype], bool] = {}


def _aligned(t: Tensor) -> bool:
    """Rows and matrices that ``torch._grouped_mm`` takes: unit last stride, the other strides
    and the start on 16-byte boundaries."""
    unit = max(1, 16 // t.element_size())
    return (t.stride(-1) == 1 and all(st % unit == 0 for st in t.stride()[:-1])
            and t.storage_offset() % unit == 0 and t.shape[-1] % unit == 0)


def grouped_mm_available(device: torch.device, dtype: torch.dtype) -> bool:
    """Whether ``torch._grouped_mm`` (forward and backward, 2-D rows times 3-D weights with
    row offsets) runs here for ``device`` and ``dtype`` (probed once with a tiny product).
    Products whose sizes or strides it does not take fall back per call
    (:meth:`Grouping.matmul`)."""
    key = (device.type, dtype)
    if key not in _GROUPED_MM_OK:
        ok = hasattr(torch, "_grouped_mm")
        if ok:
            try:
                with torch.inference_mode(False), torch.enable_grad():
                    a = torch.ones(3, 8, device=device, dtype=dtype, requires_grad=True)
                    b = torch.ones(2, 8, 8, device=device, dtype=dtype, requires_grad=True)
                    offs = torch.tensor([1, 3], device=device, dtype=torch.int32)
                    y = torch._grouped_mm(a, b, offs=offs)
                    (y * torch.ones_like(y)).sum().backward()
                    ok = bool(torch.allclose(y.detach().float(),
                                             torch.full((3, 8), 8.0, device=device)))
            except (RuntimeError, NotImplementedError, TypeError):
                ok = False
        _GROUPED_MM_OK[key] = ok
    return _GROUPED_MM_OK[key]


@dataclass
class Grouping:
    """Rows of one kind grouped by planner: ``idx`` (R,) planner of each row in the caller's
    order. With ``fast``, rows run in planner order: ``perm`` (R,) the caller's rows in that
    order, ``inv`` its inverse, ``offs`` (n,) int32 end offsets of the planners' row blocks,
    ``sidx`` (R,) the planner of each row in that order; else rows stay in the caller's order
    and ``sidx`` is ``idx``."""

    idx: Tensor
    n: int
    fast: bool
    perm: Tensor | None
    inv: Tensor | None
    offs: Tensor | None
    sidx: Tensor

    @staticmethod
    def of(idx: Tensor, n: int, fast: bool) -> Grouping:
        if not fast:
            return Grouping(idx, n, False, None, None, None, idx)
        sidx, perm = torch.sort(idx, stable=True)
        inv = torch.empty_like(perm)
        inv[perm] = torch.arange(perm.shape[0], device=perm.device)
        counts = torch.zeros(n, dtype=torch.int64, device=idx.device).scatter_add_(
            0, idx, torch.ones_like(idx))  # (no host sync, unlike bincount)
        offs = counts.cumsum(0).to(torch.int32)
        return Grouping(idx, n, True, perm, inv, offs, sidx)

    def repeated(self, k: int) -> Grouping:
        """The grouping of every row repeated ``k`` times in a row (its waypoints)."""
        sidx = self.sidx.repeat_interleave(k)
        if not self.fast:
            return Grouping(sidx, self.n, False, None, None, None, sidx)
        return Grouping(self.idx.repeat_interleave(k), self.n, True, None, None,
                        self.offs * k, sidx)

    def enter(self, x: Tensor) -> Tensor:
        """Rows (R, ...) in the caller's order -> the grouping's order."""
        return x[self.perm] if self.fast else x

    def leave(self, y: Tensor) -> Tensor:
        """Rows in the grouping's order -> the caller's order."""
        return y[self.inv] if self.fast else y

    def matmul(self, x: Tensor, weight: Tensor) -> Tensor:
        """``x`` (R, d_in) (grouping order) times each row's planner's ``weight`` (n, d_in,
        d_out) -> (R, d_out)."""
        if (self.fast and not torch.compiler.is_compiling() and _aligned(x)
                and _aligned(weight)):
            return torch._grouped_mm(x, weight, offs=self.offs)
        n, d_in, d_out = weight.shape
        side = weight.transpose(0, 1).reshape(d_in, n * d_out)  # every planner side by side
        sel = self.sidx[:, None] * d_out + torch.arange(d_out, device=x.device)
        return torch.mm(x, side).gather(1, sel)

    def bias(self, bias: Tensor) -> Tensor:
        """Each row's planner's bias (R, d_out) from ``bias`` (n, d_out)."""
        return bias[self.sidx]


class GroupedLinear(nn.Module):
    """``n`` independent linear maps: ``weight`` (n, d_in, d_out), ``bias`` (n, d_out); row
    i uses map ``idx[i]`` of its :class:`Grouping`."""

    def __init__(self, n: int, d_in: int, d_out: int):
        super().__init__()
        self.n, self.d_out = n, d_out
        self.weight = nn.Parameter(torch.empty(n, d_in, d_out))
        self.bias = nn.Parameter(torch.zeros(n, d_out))
        nn.init.uniform_(self.weight, -1 / math.sqrt(d_in), 1 / math.sqrt(d_in))

    def forward(self, x: Tensor, g: Grouping) -> Tensor:
        """``x`` (R, d_in) in ``g``'s order -> (R, d_out)."""
        return g.matmul(x, self.weight) + g.bias(self.bias)


class GroupedMLP(nn.Module):
    def __init__(self, n: int, d_in: int, d_hidden: int, d_out: int):
        super().__init__()
        self.l1 = GroupedLinear(n, d_in, d_hidden)
        self.l2 = GroupedLinear(n, d_hidden, d_out)

    def forward(self, x: Tensor, g: Grouping) -> Tensor:
        return self.l2(torch.nn.functional.gelu(self.l1(x, g)), g)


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
    agents: Grouping  # the N * Nc agent rows
    decoder: Grouping  # the N * Rd decoder rows
    waypoints: Grouping  # the N * Rd * W decoder outputs, (row, waypoint) order

    @property
    def num_controlled(self) -> int:
        return int(self.pid.shape[1])


@dataclass
class GRUWeights:
    """The decoder's recurrent maps with the fed-back offset folded in (see the module
    docstring), per planner: ``w0`` / ``b0`` the first waypoint's (previous offset 0), ``w`` /
    ``b`` the later ones'; columns ``[ru (2H) | c_x (H) | c_h (H)]``; weights (n, H, 4H),
    biases (n, 4H)."""

    w0: Tensor
    b0: Tensor
    w: Tensor
    b: Tensor


@dataclass
class PoolOutput:
    """Planner outputs of N samples with Nc controlled slots (slot 0 the ego): ``ego`` (N, E, W,
    2) the ego's modes (E = K, or 1: the followed mode) and ``traj`` (N, Nc - 1, W, 2) the
    reactive plans, in each agent's frame; ``mu_p``, ``logsig_p`` prior and ``mu_q``,
    ``logsig_q`` posterior (N, Nc, L) (posterior None without a target); ``z`` (N, Nc, L) the
    latents decoded; ``logp_z`` (N, Nc) their log-density under the prior (the RL action
    log-probability; zeros unless asked for); ``rows_traj`` (N, E + Nc - 1, W, 2) the decoder
    rows' trajectories (``ego`` then ``traj``) in one tensor."""

    ego: Tensor
    traj: Tensor
    mu_p: Tensor
    logsig_p: Tensor
    mu_q: Tensor | None
    logsig_q: Tensor | None
    z: Tensor
    logp_z: Tensor
    rows_traj: Tensor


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
        with torch.no_grad():  # start near the anchor: a plan off by metres at initialisation
            self.outp.weight.mul_(OUTPUT_INIT_SCALE)  # made the SFT loss start near 1e5

    # ---- index tables and folded weights (once per rollout) ---------------------------------
    def rows(self, pid: Tensor, all_ego_modes: bool = True, grouped_mm: bool | None = None,
             dtype: torch.dtype = torch.float32) -> PlannerRows:
        """The index tables of assignment ``pid`` (N, Nc) (pool ids; slot 0 must be 0; padding
        slots may hold any valid id). ``all_ego_modes``: decode every ego mode, else only the
        one the ego follows (passed to :meth:`forward` as ``ego_mode``). ``grouped_mm``: run
        the grouped matmuls through ``torch._grouped_mm`` (None: where it runs for the device
        and ``dtype``; False under ``torch.compile``)."""
        N, Nc = pid.shape
        dev = pid.device
        K, W = self.K, self.W
        fast = grouped_mm_available(dev, dtype) if grouped_mm is None else grouped_mm
        E = K if all_ego_modes else 1
        slot = torch.cat([torch.zeros(E, dtype=torch.int64, device=dev),
                          torch.arange(1, Nc, device=dev)])
        mode = torch.cat([torch.arange(E, device=dev),
                          torch.full((Nc - 1,), K, dtype=torch.int64, device=dev)])
        agents = Grouping.of(pid.reshape(-1), self.n, fast)
        decoder = Grouping.of(pid[:, slot].reshape(-1), self.n, fast)
        return PlannerRows(pid, E, slot, mode, agents, decoder, decoder.repeated(W))

    def gru_weights(self) -> GRUWeights:
        """The recurrent maps of every planner with the previous offset's projection folded
        in: with ``prev = hid @ Wo + bo`` and the offset rows ``Wp`` of the input map,
        ``prev @ Wp = hid @ (Wo Wp) + bo Wp``."""
        H, L = self.Hg, self.L
        wh, bh = self.gh.weight, self.gh.bias  # (n, H, 3H), (n, 3H)
        wp = self.gx.weight[:, 2 * L:]  # (n, 2, 3H): the previous offset's rows
        wf = torch.bmm(self.outp.weight, wp)  # (n, H, 3H)
        bf = torch.bmm(self.outp.bias[:, None], wp)[:, 0]  # (n, 3H)
        w0 = torch.cat([wh[..., :2 * H], torch.zeros_like(wh[..., :H]), wh[..., 2 * H:]], -1)
        b0 = torch.cat([bh[:, :2 * H], torch.zeros_like(bh[:, :H]), bh[:, 2 * H:]], -1)
        w = torch.cat([wh[..., :2 * H] + wf[..., :2 * H], wf[..., 2 * H:], wh[..., 2 * H:]], -1)
        b = torch.cat([bh[:, :2 * H] + bf[:, :2 * H], bf[:, 2 * H:], bh[:, 2 * H:]], -1)
        return GRUWeights(w0, b0, w, b)

    # ---- parts -------------------------------------------------------------------------------
    def _split(self, y: Tensor) -> tuple[Tensor, Tensor]:
        mu, ls = y.chunk(2, dim=-1)
        return mu, ls.clamp(-self.clamp, self.clamp)

    def _mlp(self, mlp: GroupedMLP, x: Tensor, g: Grouping) -> tuple[Tensor, Tensor]:
        return self._split(g.leave(mlp(g.enter(x), g)))

    def decode(self, h: Tensor, z: Tensor, rows: PlannerRows, gru: GRUWeights | None = None,
               ego_mode: Tensor | None = None) -> Tensor:
        """GRU decoder: tokens ``h`` (N * Nc, D) and latents ``z`` (N * Nc, L) of the agent
        rows -> waypoint offsets (N, Rd, W, 2) of the decoder rows (the ego's modes, then the
        reactive slots), in each agent's frame. ``ego_mode`` (N,): the ego's mode when
        ``rows`` decode only that one."""
        gru = self.gru_weights() if gru is None else gru
        Nc = rows.num_controlled
        N = h.shape[0] // Nc
        H, L, W = self.Hg, self.L, self.W
        Rd = rows.slot_of_row.shape[0]
        g = rows.decoder
        if rows.ego_rows == 1:
            if ego_mode is None:
                raise ValueError("these rows decode one ego mode: pass ego_mode")
            midx = torch.cat([ego_mode[:, None], rows.mode_of_row[1:].expand(N, Rd - 1)], 1)
            mr = self.mode_emb[midx]  # (N, Rd, L)
        else:
            mr = self.mode_emb[rows.mode_of_row].expand(N, Rd, L)
        # the decoder rows' inputs [h | z | mode], in the grouping's order
        inp = torch.cat([h.view(N, Nc, -1)[:, rows.slot_of_row],
                         z.view(N, Nc, L)[:, rows.slot_of_row], mr], -1)
        inp = g.enter(inp.reshape(N * Rd, -1))
        D = h.shape[-1]
        hid = torch.tanh(self.h0(inp[:, :D], g))  # (N*Rd, H)
        # the input map's constant part ([z, mode]), placed in the [ru | c_x | c_h] columns
        cx = g.matmul(inp[:, D:], self.gx.weight[:, :2 * L]) + g.bias(self.gx.bias)
        cx = torch.nn.functional.pad(cx, (0, H))
        c0, c1 = cx + g.bias(gru.b0), cx + g.bias(gru.b)
        hids = []
        for k in range(W):
            y = g.matmul(hid, gru.w0 if k == 0 else gru.w) + (c0 if k == 0 else c1)
            y_ru, y_cx, y_ch = y.split((2 * H, H, H), 1)
            r, u = torch.sigmoid(y_ru).chunk(2, 1)
            c = torch.tanh(torch.addcmul(y_cx, r, y_ch))
            hid = torch.addcmul(c, u, hid - c)
            hids.append(hid)
        hs = torch.stack(hids, 1).reshape(N * Rd * W, H)
        off = self.outp(hs, rows.waypoints).view(N * Rd, W, 2)
        return (g.leave(off).view(N, Rd, W, 2) * self.step_scale).cumsum(2)

    def forward(self, h: Tensor, rows: PlannerRows, target: Tensor | None = None,
                target_valid: Tensor | None = None, latent: LatentMode = "prior_mean",
                generator: torch.Generator | None = None, pos_scale: float = 32.0,
                z_given: Tensor | None = None, sample: bool = True,
                base: Tensor | None = None, need_logp: bool = False,
                gru: GRUWeights | None = None, ego_mode: Tensor | None = None,
                sample_rows: Tensor | None = None) -> PoolOutput:
        """``h`` (N, Nc, D) tokens of the controlled slots (slot 0 the ego); ``rows`` their
        planners (:meth:`rows`); ``target`` (N, Nc, W, 2) ground-truth waypoints in each
        agent's frame (for the posterior) with ``target_valid`` (N, Nc, W); ``z_given`` (N, Nc,
        L): decode these latents instead of drawing (replaying actions); ``sample``: in
        training mode the posterior latent is drawn (reparameterised), else its mean is used.
        ``base`` (N, Nc, W, 2): anchor trajectories in each agent's frame (the rollout passes
        constant velocity); the decoder predicts the residual to it, and the posterior sees
        the target's residual. ``need_logp``: compute the prior log-density of the latents.
        ``gru``: :meth:`gru_weights`, computed once per rollout by the caller (else here).
        ``ego_mode`` (N,): the ego's mode, when ``rows`` decode only the followed one.
        ``sample_rows`` (N, Nc) bool: with ``latent="prior_sample"``, the slots that draw
        their latent (the others take their prior mean)."""
        N, Nc, D = h.shape
        L = self.L
        hf = h.reshape(N * Nc, D)
        mu_p, ls_p = self._mlp(self.prior, hf, rows.agents)
        mu_q = ls_q = None
        if target is not None:
            tv = target_valid.to(h.dtype)
            res = target if base is None else target - base
            tin = torch.cat([(res / pos_scale * tv[..., None]).flatten(2), tv], -1)
            x = torch.cat([h, tin], -1).reshape(N * Nc, -1)
            mu_q, ls_q = self._mlp(self.post, x, rows.agents)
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
            if sample_rows is not None:
                eps = eps * sample_rows.reshape(N * Nc, 1).to(eps.dtype)
            z = (mu_p + eps * ls_p.exp()).detach()
        elif latent == "prior_mean":
            z = mu_p
        else:
            raise ValueError(f"unknown latent mode {latent!r}")
        logp = (gaussian_logp(z.detach(), mu_p, ls_p).view(N, Nc) if need_logp
                else mu_p.new_zeros(N, Nc))
        traj = self.decode(hf, z, rows, gru, ego_mode)  # (N, Rd, W, 2)
        if base is not None:
            traj = traj + base[:, rows.slot_of_row]
        E = rows.ego_rows
        view = lambda t: None if t is None else t.view(N, Nc, L)  # noqa: E731
        return PoolOutput(traj[:, :E], traj[:, E:], view(mu_p), view(ls_p), view(mu_q),
                          view(ls_q), view(z), logp, traj)

    # ---- checkpoints of the earlier layout -------------------------------------------------
    @staticmethod
    def merge_legacy(state: dict[str, Tensor], prefix_ego: str, prefix_pool: str,
                     prefix_new: str) -> dict[str, Tensor]:
        """A state dict with the earlier two-module layout (``ego_planner.*`` with one planner
        and K modes, ``planners.*`` with N_P planners and one mode, each linear map's weights
        side by side as (d_in, n * d_out)) in this one's (``planner_pool.*``: ego first; weights
        (n, d_in, d_out); mode embeddings stacked). Values unchanged."""
        ego = {k[len(prefix_ego):]: v for k, v in state.items() if k.startswith(prefix_ego)}
        pool = {k[len(prefix_pool):]: v for k, v in state.items() if k.startswith(prefix_pool)}
        if not ego or set(ego) != set(pool):
            return dict(state)
        out = {k: v for k, v in state.items()
               if not (k.startswith(prefix_ego) or k.startswith(prefix_pool))}
        for name, e in ego.items():
            p = pool[name]
            if name.endswith(".weight"):
                n = 1 + p.shape[1] // e.shape[1]
                w = torch.cat([e, p], 1)  # (d_in, n * d_out)
                out[prefix_new + name] = w.view(w.shape[0], n, -1).transpose(0, 1).contiguous()
            else:  # biases (n, d_out) and mode embeddings (modes, L)
                out[prefix_new + name] = torch.cat([e, p], 0)
        return out
