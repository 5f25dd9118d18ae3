"""Latent multi-agent rollout (paper, Multi-Agent Rollout; DESIGN.md, Latent rollout).

:func:`rollout` is a free function over explicit inputs: ``rollout(model, batch, ...)`` encodes
the context once (KV cache), then for frames ``d = 0..T``:

1. ``z_d = transition(x_d)``: the backbone turns the agent input tokens into the frame's latent
   tokens (``x_0`` are the track queries from the perceived states);
2. decode ``z_d``: the state head (DYN / MS / TS), the ego planner P^e (its command's mode, or
   a mode drawn from the ego mode scorer), each reactive agent's planner P^{pi(a_j)}, and the
   motion head for every agent (used for background agents); planners and motion head predict
   residuals to each agent's constant-velocity trajectory (its current speed along its
   heading);
3. advance: each agent's state at frame ``d + 1`` is read off its decoded trajectory at the
   rollout stride (ego and reactive: their planner's plan; background: the motion head's mode,
   or their logged future with ``background="log"``), and fed back:
   ``x_{d+1} = feed(z_d, embed(state_{d+1}))``.

Frame 0 is the single-step path (inference: one forward pass, rollout off); ``horizon=0`` gives
only that. Batched over scenes x agents x GRPO groups: with ``group_size=G`` every sample is
repeated G times after encoding (the prefix is encoded once per scene).

Everything is in the **ego frame at t** of each sample (metres, radians, m/s), like the batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Literal

import torch
from torch import Tensor

from maple.data.dataset import Batch
from maple.model.anchor import route_anchor, route_profile
from maple.model.encoder import dyn_from_states
from maple.model.planner import default_planner
from maple.rewards import (
    RewardConfig,
    RewardInputs,
    RewardTerms,
    agent_contacts,
    compute_rewards,
)
from maple.scene.types import DT

Policy = Literal["teacher", "greedy", "sample"]
Background = Literal["motion", "log"]
EgoMode = Literal["command", "scorer"]
EgoModes = Literal["all", "followed"]


@dataclass
class RolloutTrace:
    """Everything a rollout produced. Axis order: N = B * G rollouts (sample b's group
    members are rows ``b * G .. b * G + G - 1``), A agent slots (0 ego, 1..N_R reactive, then
    background), R = T + 1 frames (``d = 0`` is the current frame t; frame d is scene step
    ``t + d * stride``), Nc = 1 + N_R controlled agents, W waypoints (one every
    ``waypoint_dt`` seconds after the frame), K ego modes, Km motion modes, L latent size,
    D token width. Frame: the ego frame at t of each sample (``origin``, ``yaw`` map it to the
    world: ``world = origin + R(yaw) @ p``); metres, radians, m/s, m/s^2, seconds.

    Meta: ``batch_size`` B, ``group_size`` G, ``horizon`` T, ``num_reactive``, ``policy``,
    ``background``; ``scene_id`` (B,) and ``agent_ids`` (B, A) lists; ``planner_names`` (N_P + 1,)
    names of the pool ids; ``dt`` (N,) seconds per rollout step; ``waypoint_dt`` (N,);
    ``origin`` (N, 2) float64, ``yaw`` (N,) float64; ``types`` (N, A) AgentType; ``size``
    (N, A, 2) [length, width]; ``agent_mask`` (N, A).

    Per frame: ``tokens`` (N, R, A, D) latent tokens z_d; ``states`` (N, A, R, 5) decoded
    ``[x, y, yaw, speed, accel]`` (frame 0: the perceived state) with ``valid`` (N, A, R);
    ``dyn_pred`` (N, A, R, 6) the state head's DYN ``[x, y, cos, sin, speed, accel]``,
    ``ms_logits`` (N, A, R, M + 1), ``ts_logits`` (N, A, R, NUM_TS).
    Planning: ``planner`` (N, Nc) pool id driving each controlled slot (0 = P^e; -1 padding);
    ``plans`` (N, Nc, R, W, 2) the trajectory each controlled agent's planner decoded at each
    frame; ``ego_modes`` (N, R, K, W, 2) all ego modes (K = 1, the followed mode only, from a
    rollout with ``ego_modes="followed"``); ``ego_mode`` (N, R) the mode used;
    ``mode_logits`` (N, R, K) the ego mode scorer; ``selector_logits`` (N, N_R, N_P) or None;
    VAE ``mu_p``, ``logsig_p`` (N, Nc, R, L) prior and ``mu_q``, ``logsig_q`` posterior
    (None unless ``policy="teacher"``).
    Background: ``motion`` (N, A, R, Km, W, 2) the motion head's modes for every slot,
    ``motion_logits`` (N, A, R, Km), ``motion_mode`` (N, A, R) the mode followed.
    RL: ``logp`` (N, R) log-probability of the actions sampled at each frame (planner latents
    of every controlled agent, the ego mode when drawn; frame 0 also holds the planner
    choices), 0 at frame T whose actions are not executed; ``step_mask`` (N, R) the frames
    that count (0..T-1); its parts: ``logp_latent`` (N, R) the planner latents (prior
    log-density of the drawn latents, summed over controlled agents), ``logp_mode`` (N, R) the
    ego mode, ``logp_planner`` (N,) the planner choices (added to frame 0 of ``logp``);
    ``latents`` (N, Nc, R, L) the planner latents decoded (the sampled actions); ``logp_ego``
    (N, R) the ego's share of ``logp_latent`` (None in traces made elsewhere).
    Safety: ``collision`` (N, A, R) bool (box overlaps another valid box at that frame),
    ``ttc`` (N, A, R) seconds (min over the others; inf if none within 3 s).
    ``rewards``: the :class:`maple.rewards.RewardTerms` of the rollout (None when not
    computed); ``aux``: perception-head outputs on the context (per sample, B rows).
    """

    batch_size: int
    group_size: int
    horizon: int
    num_reactive: int
    policy: str
    background: str
    scene_id: list[str]
    agent_ids: list[list[str]]
    planner_names: list[str]
    dt: Tensor
    waypoint_dt: Tensor
    origin: Tensor
    yaw: Tensor
    types: Tensor
    size: Tensor
    agent_mask: Tensor
    tokens: Tensor
    states: Tensor
    valid: Tensor
    dyn_pred: Tensor
    ms_logits: Tensor
    ts_logits: Tensor
    planner: Tensor
    plans: Tensor
    ego_modes: Tensor
    ego_mode: Tensor
    mode_logits: Tensor
    selector_logits: Tensor | None
    mu_p: Tensor
    logsig_p: Tensor
    mu_q: Tensor | None
    logsig_q: Tensor | None
    motion: Tensor
    motion_logits: Tensor
    motion_mode: Tensor
    logp: Tensor
    step_mask: Tensor
    logp_latent: Tensor
    logp_mode: Tensor
    logp_planner: Tensor
    latents: Tensor
    collision: Tensor
    ttc: Tensor
    rewards: object | None = None
    aux: dict = field(default_factory=dict)
    logp_ego: Tensor | None = None

    @property
    def num_rollouts(self) -> int:
        return int(self.states.shape[0])

    @property
    def num_controlled(self) -> int:
        return 1 + self.num_reactive

    def detach(self) -> RolloutTrace:
        """A copy without autograd history (tensors detached; rewards and aux too)."""
        def det(v):
            if torch.is_tensor(v):
                return v.detach()
            if isinstance(v, dict):
                return {k: det(x) for k, x in v.items()}
            return v
        out = {f.name: det(getattr(self, f.name)) for f in fields(self)}
        if self.rewards is not None and hasattr(self.rewards, "__dataclass_fields__"):
            out["rewards"] = replace(self.rewards, **{
                f.name: det(getattr(self.rewards, f.name)) for f in fields(self.rewards)})
        return RolloutTrace(**out)

    def validate(self) -> RolloutTrace:
        """Checks the shape contract of the docstring; raises ``ValueError``."""
        N, A, R = self.states.shape[:3]
        Nc, T = self.num_controlled, self.horizon
        W = self.plans.shape[3]
        expect = {
            "states": (N, A, R, 5), "valid": (N, A, R), "dyn_pred": (N, A, R, 6),
            "planner": (N, Nc), "plans": (N, Nc, R, W, 2), "ego_mode": (N, R),
            "logp": (N, R), "step_mask": (N, R), "collision": (N, A, R), "ttc": (N, A, R),
            "types": (N, A), "size": (N, A, 2), "agent_mask": (N, A), "dt": (N,),
            "origin": (N, 2), "motion_mode": (N, A, R), "tokens": (N, R, A,
                                                                    self.tokens.shape[-1]),
        }
        for name, shape in expect.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"invalid RolloutTrace: {name} shape {got}, expected {shape}")
        if R != T + 1 or N != self.batch_size * self.group_size:
            raise ValueError("invalid RolloutTrace: frames or rollout count")
        if bool((self.valid & ~self.agent_mask[..., None]).any()):
            raise ValueError("invalid RolloutTrace: valid state in a padding slot")
        if not bool(torch.isfinite(self.states[self.valid]).all()):
            raise ValueError("invalid RolloutTrace: non-finite decoded states")
        return self


# ------------------------------------------------------------------------------------------
# frames


def heading(pose: Tensor) -> tuple[Tensor, Tensor]:
    """``cos`` and ``sin`` (..., 1) of the yaw of poses ``pose`` (..., 3) [x, y, yaw]: what
    :func:`to_local` / :func:`from_local` rotate by (computed once when reused)."""
    yaw = pose[..., 2:3]
    return torch.cos(yaw), torch.sin(yaw)


def to_local(p: Tensor, pose: Tensor, cs: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Points ``p`` (..., W, 2) into the frames of poses ``pose`` (..., 3) [x, y, yaw];
    ``cs``: :func:`heading` of ``pose``, when the caller has it."""
    c, s = heading(pose) if cs is None else cs
    d = p - pose[..., None, :2]
    dx, dy = d.unbind(-1)
    return torch.stack([c * dx + s * dy, c * dy - s * dx], -1)


def from_local(p: Tensor, pose: Tensor, cs: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Points ``p`` (..., W, 2) in the frames of ``pose`` (..., 3) back to the ego frame;
    ``cs`` as in :func:`to_local`."""
    c, s = heading(pose) if cs is None else cs
    px, py = p.unbind(-1)
    return torch.stack([c * px - s * py + pose[..., None, 0],
                        s * px + c * py + pose[..., None, 1]], -1)


def states_from_dyn(dyn: Tensor) -> Tensor:
    """DYN ``[x, y, cos, sin, speed, accel]`` -> ``[x, y, yaw, speed, accel]``."""
    yaw = torch.atan2(dyn[..., 3], dyn[..., 2])
    return torch.stack([dyn[..., 0], dyn[..., 1], yaw, dyn[..., 4], dyn[..., 5]], -1)


def advance(states: Tensor, traj: Tensor, u: Tensor | float, step_s: Tensor | float,
            min_step: float = 0.2) -> Tensor:
    """Next states (..., 5) from decoded trajectories ``traj`` (..., W, 2) (ego frame, starting
    after ``states``), read ``u`` waypoint intervals ahead (rollout stride / waypoint stride;
    linear interpolation, the last piece extended); heading from the displacement (kept when
    it is shorter than ``min_step`` metres), speed = displacement / ``step_s`` seconds,
    acceleration from the speed change. ``u`` and ``step_s``: (N,) per row (``...`` starts with
    N), or one number for every row."""
    W = traj.shape[-2]
    xy = states[..., :2]
    if isinstance(u, int | float):
        k = min(max(math.floor(u), 0), W - 1)
        f = u - k
        p0 = xy if k == 0 else traj[..., k - 1, :]
        pos = p0 if f == 0 else p0 + f * (traj[..., k, :] - p0)
        ss: Tensor | float = step_s
    else:
        pts = torch.cat([xy[..., None, :], traj], -2)  # (..., W + 1, 2)
        shape = (-1,) + (1,) * (states.dim() - 2)
        uu = u.view(shape).to(traj.dtype)
        kk = uu.floor().clamp(0, W - 1)
        ff = (uu - kk)[..., None]
        ki = kk.long().expand(pts.shape[:-2])[..., None, None].expand(*pts.shape[:-2], 1, 2)
        p0 = pts.gather(-2, ki).squeeze(-2)
        p1 = pts.gather(-2, ki + 1).squeeze(-2)
        pos = p0 + ff * (p1 - p0)
        ss = step_s.view(shape).to(traj.dtype)
    disp = pos - xy
    dx, dy = disp.unbind(-1)
    if disp.requires_grad:
        # an epsilon keeps the norm's gradient finite at zero; atan2 never sees (0, 0)
        dist = (dx * dx + dy * dy + 1e-12).sqrt()
        small = dist < min_step
        yaw = torch.where(small, states[..., 2], torch.atan2(
            torch.where(small, torch.zeros_like(dy), dy),
            torch.where(small, torch.ones_like(dx), dx)))
    else:
        dist = torch.linalg.vector_norm(disp, dim=-1)
        yaw = torch.where(dist < min_step, states[..., 2], torch.atan2(dy, dx))
    speed = dist / ss
    accel = (speed - states[..., 3]) / ss
    return torch.stack([pos[..., 0], pos[..., 1], yaw, speed, accel], -1)


def _rep(t: Tensor | None, G: int) -> Tensor | None:
    return t if t is None or G == 1 else t.repeat_interleave(G, dim=0)


def _row_flags(flag: bool | Tensor, N: int, G: int, dev: torch.device) -> Tensor:
    """A per-row bool (N,) from a bool, a (G,) per-group-member or a (N,) per-row tensor."""
    if not torch.is_tensor(flag):
        return torch.full((N,), bool(flag), dtype=torch.bool, device=dev)
    f = flag.to(device=dev, dtype=torch.bool).reshape(-1)
    if f.shape[0] == N:
        return f
    if f.shape[0] == G:
        return f.repeat(N // G)
    raise ValueError(f"per-row flags: expected {G} or {N} values, got {f.shape[0]}")


def _uniform(t: Tensor) -> Tensor | float:
    """``t`` (N,) as one number when every row holds the same value (one host sync, before
    the rollout's loop), else unchanged."""
    first = float(t[0])
    return first if bool((t == first).all()) else t


def planner_names(num_planners: int) -> list[str]:
    return ["ego"] + [f"planner_{i}" for i in range(1, num_planners + 1)]


# ------------------------------------------------------------------------------------------
# one frame


@dataclass
class FrameSetup:
    """What a rollout's frames share (built once by :func:`rollout`): options, the planner
    index tables, the decoder's folded weights, the map keys of the state head, and the
    per-row constants. Shapes as in :class:`RolloutTrace` (N rows)."""

    policy: str
    background: str
    sample_posterior: bool
    scorer: bool  # some rows draw the ego mode from the scorer
    scorer_rows: Tensor  # (N,) bool
    rows: object  # maple.model.planner.PlannerRows
    gru: object  # maple.model.planner.GRUWeights
    map_tokens: Tensor
    map_keys: Tensor
    map_mask: Tensor
    mask: Tensor  # (N, A)
    static: Tensor  # (N, A, D)
    wp: Tensor  # (N, 1, W, 2): waypoint times along +x, the constant-velocity anchor per m/s
    u: Tensor | float
    step_s: Tensor | float
    generator: torch.Generator | None
    prior_plans: bool = False  # teacher: also decode the prior means (plans_prior)
    sample_reactive: bool = True  # sample: the reactive agents draw their latents too
    ego_route: object | None = None  # maple.model.anchor.RouteProfile: the ego's route anchor
    wp_times: Tensor | None = None  # (N, W) seconds of the waypoints after their frame


def decode_frame(model, fs: FrameSetup, z: Tensor, states: Tensor, commands: Tensor,
                 future: Tensor | None, future_valid: Tensor,
                 latents: Tensor | None, ego_mode: Tensor | None,
                 motion_mode: Tensor | None, log_states: Tensor | None,
                 log_valid: Tensor | None, advance_next: bool = True) -> dict[str, Tensor]:
    """Decodes frame d's tokens ``z`` (N, A, D) at ``states`` (N, A, 5) and advances to frame
    d + 1. Per-frame inputs: ``commands`` (N,) navigation command, ``future`` (N, Nc, W, 2)
    logged future of the controlled agents (ego frame at t; teacher only) with
    ``future_valid`` (N, Nc, W); replayed actions ``latents`` (N, Nc, L), ``ego_mode`` (N,),
    ``motion_mode`` (N, A) (None: choose them); the background's logged states at d + 1
    ``log_states`` (N, A - Nc, 5) and ``log_valid`` (N, A - Nc) (``background="log"``).

    Returns the frame's record (keys as in the rollout's loop) plus, with ``advance_next``,
    ``next_states``, ``next_valid`` and ``next_x`` (the next frame's states, validity and
    input tokens).
    """
    cfg = model.cfg
    pool = model.planner_pool
    N, A = fs.mask.shape
    Nc = fs.rows.num_controlled
    K = cfg.ego_modes
    pose = states[..., :3]
    cs = heading(pose)  # (N, A, 1) each
    base = states[..., 3, None, None] * fs.wp  # (N, A, W, 2) constant velocity, own frame
    plan_base = base[:, :Nc]
    if fs.ego_route is not None:  # the ego's plan is a residual to its route anchor
        anchor = route_anchor(fs.ego_route, pose[:, 0], states[:, 0, 3], fs.wp_times,
                              accel=cfg.anchor_accel, decel=cfg.anchor_decel,
                              lateral_s=cfg.anchor_lateral_s).to(base.dtype)
        ego_base = to_local(anchor, pose[:, 0], (cs[0][:, 0], cs[1][:, 0]))
        plan_base = torch.cat([ego_base[:, None], base[:, 1:Nc]], 1)
    dyn, ms, ts = model.state_head(z, fs.map_tokens, fs.map_mask, keys=fs.map_keys)
    # the ego's mode: its navigation command's, or the scorer's where asked
    mlog = model.mode_scorer(z[:, 0])  # (N, K)
    mode = (commands - 1).clamp(0, K - 1)
    logp_mode = torch.zeros_like(mlog[:, 0])
    if fs.scorer:
        if ego_mode is not None:
            drawn = ego_mode
        elif fs.policy == "sample":
            drawn = torch.multinomial(mlog.softmax(-1), 1, generator=fs.generator)[:, 0]
        else:
            drawn = mlog.argmax(-1)
        mode = torch.where(fs.scorer_rows, drawn, mode)
        if fs.policy == "sample":
            lsm = mlog.log_softmax(-1)
            logp_mode = lsm.gather(1, mode[:, None])[:, 0] * fs.scorer_rows
    # every controlled agent's planner in one grouped pass
    csc = (cs[0][:, :Nc], cs[1][:, :Nc])
    tgt = None if future is None else to_local(future, pose[:, :Nc], csc)
    sampled = None
    if fs.policy == "sample" and not fs.sample_reactive:  # only the ego draws its latent
        sampled = torch.zeros(N, Nc, dtype=torch.bool, device=z.device)
        sampled[:, 0] = True
    po = pool(z[:, :Nc], fs.rows, tgt, future_valid, _LATENT[fs.policy], fs.generator,
              cfg.pos_scale, z_given=latents, sample=fs.sample_posterior, base=plan_base,
              need_logp=fs.policy == "sample", gru=fs.gru, ego_mode=mode, sample_rows=sampled)
    # every decoded trajectory (the ego's modes, then the reactive plans) to the ego frame
    slot = fs.rows.slot_of_row
    world = from_local(po.rows_traj, pose[:, slot], (cs[0][:, slot], cs[1][:, slot]))
    E = fs.rows.ego_rows
    ego_all, r_plan = world[:, :E], world[:, E:]  # (N, E, W, 2), (N, Nc - 1, W, 2)
    if E == 1:  # only the followed mode was decoded
        ego_plan = ego_all
    else:
        ego_plan = ego_all.gather(1, mode[:, None, None, None].expand(-1, 1, *ego_all.shape[2:]))
    plans = torch.cat([ego_plan, r_plan], 1)  # (N, Nc, W, 2)
    plans_prior = None
    if fs.prior_plans and latents is None:  # what inference drives: the prior means decoded
        pp = pool(z[:, :Nc], fs.rows, None, None, "prior_mean", None, cfg.pos_scale,
                  base=plan_base, gru=fs.gru, ego_mode=mode)
        wpp = from_local(pp.rows_traj, pose[:, slot], (cs[0][:, slot], cs[1][:, slot]))
        ego_pp = wpp[:, :E] if E == 1 else wpp[:, :E].gather(
            1, mode[:, None, None, None].expand(-1, 1, *wpp.shape[2:]))
        plans_prior = torch.cat([ego_pp, wpp[:, E:]], 1)
    if fs.policy == "sample":
        logp_ego = po.logp_z[:, 0]
        react = fs.mask[:, 1:Nc] if fs.sample_reactive else torch.zeros_like(fs.mask[:, 1:Nc])
        logp = logp_ego + (po.logp_z[:, 1:] * react).sum(-1)
    else:
        logp = logp_ego = torch.zeros_like(logp_mode)
    # motion head (every slot; followed by the background agents)
    mot_local, mot_logits = model.motion_head(z)  # (N, A, Km, W, 2), (N, A, Km)
    Km, W = mot_local.shape[2:4]
    mot = from_local((mot_local + base[:, :, None]).flatten(2, 3), pose, cs)
    mot = mot.view(N, A, Km, W, 2)
    mot_mode = mot_logits.argmax(-1) if motion_mode is None else motion_mode
    out = {
        "tokens": z, "dyn": dyn, "ms": ms, "ts": ts, "plans": plans, "ego_modes": ego_all,
        "ego_mode": mode, "mode_logits": mlog, "mu_p": po.mu_p, "ls_p": po.logsig_p,
        "mu_q": po.mu_q, "ls_q": po.logsig_q, "latents": po.z, "motion": mot,
        "motion_logits": mot_logits, "motion_mode": mot_mode, "logp": logp,
        "logp_mode": logp_mode, "logp_ego": logp_ego, "plans_prior": plans_prior,
    }
    if not advance_next:  # the last frame: nothing follows it
        return out
    # advance to frame d + 1 and feed the decoded states back
    bg = mot[:, Nc:].gather(2, mot_mode[:, Nc:, None, None, None].expand(
        -1, -1, 1, W, 2))[:, :, 0]  # (N, A - Nc, W, 2)
    nxt = advance(states, torch.cat([plans, bg], 1), fs.u, fs.step_s, cfg.min_heading_step)
    valid = fs.mask
    if log_states is not None:
        lv = log_valid
        nxt = torch.cat([nxt[:, :Nc], torch.where(lv[..., None], log_states, nxt[:, Nc:])], 1)
        valid = torch.cat([fs.mask[:, :Nc], lv & fs.mask[:, Nc:]], 1)
    nxt = nxt * valid[..., None]
    out.update(next_states=nxt, next_valid=valid,
               next_x=model.agents.feed(z, dyn_from_states(nxt), fs.static))
    return out


_LATENT = {"teacher": "posterior", "greedy": "prior_mean", "sample": "prior_sample"}


# ------------------------------------------------------------------------------------------
# the rollout


def rollout(
    model,
    batch: Batch,
    *,
    horizon: int | None = None,
    group_size: int = 1,
    policy: Policy = "greedy",
    background: Background = "motion",
    ego_mode: EgoMode | Tensor = "command",
    planner_override: Tensor | None = None,
    select_planners: bool | Tensor = False,
    rewards: bool = True,
    reward_config=None,
    generator: torch.Generator | None = None,
    replay: RolloutTrace | None = None,
    sample_posterior: bool = True,
    ego_modes: EgoModes = "all",
    compiled: bool = False,
    context=None,
    aux: bool = True,
    score_planners: bool = False,
    prior_plans: bool = False,
    sample_reactive: bool = True,
) -> RolloutTrace:
    """Rolls ``batch`` forward ``horizon`` steps (default: the batch's T) in latent space.

    ``policy``: ``"teacher"`` (SFT: planners decode their posterior latent given the logged
    future; differentiable), ``"greedy"`` (prior means; deterministic) or ``"sample"`` (RL:
    latents drawn from the priors, with log-probabilities). ``background``: background agents
    follow the motion head's most likely mode (``"motion"``) or their log (``"log"``).
    ``ego_mode``: the ego follows its navigation command's mode (``"command"``) or the ego mode
    scorer (``"scorer"``: argmax when greedy, drawn when sampling). ``planner_override`` (B, N_R)
    or (B * G, N_R) pool ids 1..N_P for the reactive slots (-1: keep the default);
    ``select_planners``: draw each reactive agent's planner from the RL selector head (sampling)
    or take its argmax (otherwise). ``ego_mode`` and ``select_planners`` may also be bool
    tensors, (G,) per group member or (B * G,) per row (``ego_mode`` True: the scorer), so
    that setups differing only in these run as one batched rollout. ``rewards``: compute the
    reward terms (:mod:`maple.rewards`) with ``reward_config``. ``replay``: a previous trace of
    the same batch and group size whose actions (latents, ego modes, planner choices, motion
    modes) are taken again instead of drawn, so that their log-probabilities are re-evaluated
    under the current parameters (GRPO inner iterations, the KL to a reference policy).
    ``sample_posterior``: with ``policy="teacher"`` in training mode, draw the posterior
    latents (the VAE's reparameterised sample) rather than take their means. ``ego_modes``:
    decode ``"all"`` the ego planner's modes at every frame (``ego_modes`` of the trace has
    K of them), or only the ``"followed"`` one (K = 1 there; what training needs: the other
    modes neither drive nor get a loss). ``compiled``:
    run each frame's transition and decoding through ``torch.compile`` (:mod:`maple.compile`;
    the same computation, compiled once per model and option set; eager is the reference).
    ``context``: the batch's :meth:`MapleModel.encode` when the caller already has it (two
    rollouts of one batch share one prefix encoding); ``aux``: also run the perception heads on
    the context (the trace's ``aux``; pretraining's losses need them, later stages do not).
    ``score_planners``: compute the selector's logits at frame 0 (``selector_logits``) without
    letting them choose (SFT supervises the selector towards the behaviour assignment).
    ``prior_plans``: with ``policy="teacher"``, also decode every controlled agent's prior
    mean latent (what the greedy policy drives) at every frame, into ``aux["plans_prior"]``
    (N, Nc, R, W, 2) ego frame; the rollout itself advances on the posterior plans.
    ``sample_reactive``: with ``policy="sample"``, the reactive agents draw their latents too
    (False: they follow their prior means, only the ego's latent is an action; a replayed
    trace must have been made the same way).
    """
    T = batch.rollout_steps.shape[1] - 1 if horizon is None else int(horizon)
    if T < 0 or T > batch.rollout_steps.shape[1] - 1:
        raise ValueError(f"horizon {T} outside 0..{batch.rollout_steps.shape[1] - 1}")
    if policy not in _LATENT:
        raise ValueError(f"unknown policy {policy!r} (teacher, greedy or sample)")
    if ego_modes not in ("all", "followed"):
        raise ValueError(f"unknown ego_modes {ego_modes!r} (all or followed)")
    G = int(group_size)
    NR, NP = batch.num_reactive, model.num_planners
    Nc = 1 + NR
    ctx = model.encode(batch) if context is None else context
    aux_out = model.aux_heads(ctx) if aux else {}
    rep = lambda t: _rep(t, G)  # noqa: E731
    mask = rep(ctx.agent_mask)  # (N, A)
    cache = model.backbone.begin_steps(model.repeat_cache(ctx.cache, G), mask)
    static = rep(ctx.static)
    x = rep(ctx.queries)
    map_tokens, map_mask = rep(ctx.map_tokens), rep(ctx.map_mask)
    N, A = mask.shape
    dev = mask.device
    teacher = policy == "teacher"
    future = rep(batch.future[:, :Nc, ..., :2]) if teacher else None  # (N, Nc, R, W, 2)
    future_valid = rep(batch.future_valid[:, :Nc])
    commands = rep(batch.commands)
    stride = rep(batch.stride).to(torch.float32)
    wstride = rep(batch.waypoint_stride).to(torch.float32)
    step_s = stride * DT
    W = batch.future.shape[3]
    dtype = batch.perceived.dtype
    wp_t = (torch.arange(1, W + 1, device=dev, dtype=dtype)[None]
            * (wstride * DT).to(dtype)[:, None])
    wp = torch.stack([wp_t, torch.zeros_like(wp_t)], -1)[:, None]  # (N, 1, W, 2)
    states = states_from_dyn(rep(batch.perceived)) * mask[..., None]  # (N, A, 5) frame 0
    log_states = log_valid = None
    if background == "log":
        log_states, log_valid = rep(batch.rollout[:, Nc:]), rep(batch.rollout_valid[:, Nc:])

    # planner assignment of the reactive slots (pool ids 1..N_P)
    planner = torch.zeros(N, Nc, dtype=torch.int64, device=dev)
    planner[:, 1:] = torch.where(mask[:, 1:Nc], rep(model_default_planner(batch, NP)), -1)
    selector_logits = None
    logp_planner = torch.zeros(N, device=dev)
    sel_rows = _row_flags(select_planners, N, G, dev)
    scorer_rows = _row_flags(ego_mode if torch.is_tensor(ego_mode) else ego_mode == "scorer",
                             N, G, dev)
    pending_select = bool(sel_rows.any()) and NR > 0  # nothing to choose without reactive slots
    pending_score = score_planners and not pending_select and NR > 0
    if planner_override is not None:
        po = planner_override.to(dev)
        po = po if po.shape[0] == N else _rep(po, G)
        if bool(((po > NP) | (po == 0) | (po < -1)).any()):
            raise ValueError(f"planner_override: pool ids must be 1..{NP} or -1")
        planner[:, 1:] = torch.where((po > 0) & mask[:, 1:Nc], po, planner[:, 1:])

    fs = FrameSetup(
        policy=policy, background=background, sample_posterior=sample_posterior,
        scorer=bool(scorer_rows.any()), scorer_rows=scorer_rows, rows=None,
        gru=model.planner_pool.gru_weights(), map_tokens=map_tokens,
        map_keys=model.state_head.map_keys(map_tokens), map_mask=map_mask, mask=mask,
        static=static, wp=wp, u=_uniform(stride / wstride), step_s=_uniform(step_s),
        generator=generator, prior_plans=prior_plans and policy == "teacher",
        sample_reactive=sample_reactive, ego_route=ego_route_profile(model, batch, G),
        wp_times=wp_t)
    transition, decode = model.transition, decode_frame
    if compiled:
        from maple.compile import compiled_frame

        transition, decode = compiled_frame(model, decode_frame)
    rec: dict[str, list] = {}
    valid = mask
    for d in range(T + 1):
        z = transition(x, mask, cache)  # (N, A, D)
        if pending_select:
            selector_logits = model.selector(z[:, 1:Nc])  # (N, NR, NP)
            lsm = selector_logits.log_softmax(-1)
            if replay is not None:
                choice = (replay.planner[:, 1:] - 1).clamp(min=0)
            elif policy == "sample":
                choice = torch.multinomial(lsm.exp().flatten(0, 1), 1,
                                           generator=generator).view(N, NR)
            else:
                choice = selector_logits.argmax(-1)
            lp = lsm.gather(-1, choice[..., None])[..., 0] * (mask[:, 1:Nc] & sel_rows[:, None])
            logp_planner = lp.sum(-1)
            planner[:, 1:] = torch.where(sel_rows[:, None],
                                         torch.where(mask[:, 1:Nc], choice + 1, -1),
                                         planner[:, 1:])
            pending_select = False
        elif pending_score:
            selector_logits = model.selector(z[:, 1:Nc])  # (N, NR, NP): scored, not used
            pending_score = False
        if fs.rows is None:
            pid = torch.cat([planner[:, :1], planner[:, 1:].clamp(min=1)], 1)
            fs.rows = model.planner_pool.rows(pid, all_ego_modes=ego_modes == "all")
        last = d == T
        # the last frame decodes eagerly (it does not advance: a graph of its own otherwise)
        out = (decode_frame if last else decode)(
            model, fs, z, states, commands[:, d],
            None if future is None else future[:, :, d], future_valid[:, :, d],
            None if replay is None else replay.latents[:, :, d],
            None if replay is None or not fs.scorer else replay.ego_mode[:, d],
            None if replay is None else replay.motion_mode[:, :, d],
            None if log_states is None or last else log_states[:, :, d + 1],
            None if log_valid is None or last else log_valid[:, :, d + 1],
            advance_next=not last)
        out["states"], out["valid"] = states, valid
        if last:
            out["logp"] = torch.zeros_like(out["logp"])
            out["logp_mode"] = torch.zeros_like(out["logp_mode"])
            out["logp_ego"] = torch.zeros_like(out["logp_ego"])
        for k, v in out.items():
            if v is not None and not k.startswith("next_"):
                rec.setdefault(k, []).append(v)
        if last:
            break
        states, valid, x = out["next_states"], out["next_valid"], out["next_x"]

    st = lambda k, dim=1: torch.stack(rec[k], dim)  # noqa: E731
    if "plans_prior" in rec:
        aux_out = {**aux_out, "plans_prior": st("plans_prior", 2)}
    states_all = st("states", 2)
    valid_all = st("valid", 2)
    size = rep(batch.size)
    empty = torch.zeros(0, device=dev)
    step_mask = torch.zeros(N, T + 1, dtype=torch.bool, device=dev)
    step_mask[:, :T] = True
    logp_latent = st("logp")
    logp_mode = st("logp_mode")
    logp_all = logp_latent + logp_mode + torch.nn.functional.pad(logp_planner[:, None], (0, T))
    trace = RolloutTrace(
        batch_size=batch.batch_size, group_size=G, horizon=T, num_reactive=NR, policy=policy,
        background=background, scene_id=list(batch.scene_id),
        agent_ids=[list(a) for a in batch.agent_ids], planner_names=planner_names(NP),
        dt=step_s, waypoint_dt=wstride * DT, origin=rep(batch.origin), yaw=rep(batch.yaw),
        types=rep(batch.types), size=size, agent_mask=mask, tokens=st("tokens"),
        states=states_all, valid=valid_all, dyn_pred=st("dyn", 2), ms_logits=st("ms", 2),
        ts_logits=st("ts", 2), planner=planner, plans=st("plans", 2),
        ego_modes=st("ego_modes"), ego_mode=st("ego_mode"), mode_logits=st("mode_logits"),
        selector_logits=selector_logits, mu_p=st("mu_p", 2), logsig_p=st("ls_p", 2),
        mu_q=st("mu_q", 2) if "mu_q" in rec else None,
        logsig_q=st("ls_q", 2) if "ls_q" in rec else None,
        motion=st("motion", 2), motion_logits=st("motion_logits", 2),
        motion_mode=st("motion_mode", 2), logp=logp_all, step_mask=step_mask,
        logp_latent=logp_latent, logp_mode=logp_mode, logp_planner=logp_planner,
        latents=st("latents", 2), collision=empty, ttc=empty, aux=aux_out,
        logp_ego=st("logp_ego"))
    if rewards and T > 0:  # the reward terms hold the collisions and TTC: computed once
        trace.rewards = trace_rewards(trace, batch, reward_config)
        trace.collision, trace.ttc = trace.rewards.collision, trace.rewards.ttc
    else:
        rc = reward_config or RewardConfig()
        with torch.no_grad():
            trace.collision, trace.ttc = agent_contacts(
                states_all, valid_all, size, horizon=rc.ttc_horizon, step=rc.ttc_step,
                tol=rc.collision_tol)
    return trace


def trace_rewards(trace: RolloutTrace, batch: Batch, cfg: RewardConfig | None = None
                  ) -> RewardTerms:
    """The reward terms (:func:`maple.rewards.compute_rewards`) of a trace's decoded states,
    with the batch's reference routes and map (repeated over the GRPO group); no gradients."""
    G = trace.group_size
    rep = lambda t: _rep(t, G)  # noqa: E731
    with torch.no_grad():
        inp = RewardInputs(
            states=trace.states.detach(), valid=trace.valid, size=trace.size,
            num_controlled=trace.num_controlled, planner=trace.planner,
            ref_route=rep(batch.ref_route), ref_route_mask=rep(batch.ref_route_mask),
            map_points=rep(batch.map_points), map_left=rep(batch.map_left),
            map_right=rep(batch.map_right), map_has_bounds=rep(batch.map_has_bounds),
            map_mask=rep(batch.map_mask), map_lane_id=rep(batch.map_lane_id),
            map_light=rep(batch.map_light)[:, :, : trace.horizon + 1], dt=trace.dt,
            map_stop_sign=rep(batch.map_stop_sign))
        return compute_rewards(inp, cfg or RewardConfig())


def ego_route_profile(model, batch: Batch, group_size: int = 1):
    """The ego's route anchor of a batch (:func:`maple.model.anchor.route_profile` of its
    input route and speed limits, repeated over the group), or None when the model anchors
    the ego on constant velocity (``ModelConfig.ego_anchor = "cv"``)."""
    cfg = model.cfg
    if getattr(cfg, "ego_anchor", "cv") != "route":
        return None
    prof = route_profile(batch.ref_route[:, 0], batch.route_speed_limit,
                         lateral_accel=cfg.anchor_lateral_accel, decel=cfg.anchor_decel)
    if group_size == 1:
        return prof
    rep = lambda t: t.repeat_interleave(group_size, dim=0)  # noqa: E731
    return type(prof)(rep(prof.points), rep(prof.cum), rep(prof.tangent), rep(prof.normal),
                      rep(prof.v_safe))


def model_default_planner(batch: Batch, num_planners: int) -> Tensor:
    """Pool ids (B, N_R) of the reactive slots: the scene's planner override where set (an
    agent's ``planner`` p >= 0 is behaviour planner p, pool id ``1 + p mod N_P``), else the
    behaviour category's and type's planner (:func:`maple.model.planner.default_planner`)."""
    sl = batch.reactive_slots
    beh = default_planner(batch.behavior[:, sl], num_planners, batch.types[:, sl])
    own = batch.planner[:, sl]
    return torch.where(own >= 0, 1 + own.clamp(min=0) % num_planners, beh)
