"""The three training stages as loss functions of a batch: pretraining, rollout SFT, GRPO.

Each ``*_step`` runs the model on a batch and returns ``(loss, terms, trace)``: the scalar to
minimise, a dict of named terms (tensors; the trainer logs them under ``loss/<stage>/...``) and
the rollout trace (for observers). The losses themselves live in :mod:`maple.losses`, the
rewards in :mod:`maple.rewards`; this module only wires trace fields to them.

- **pretrain** (paper, Pretraining; Eq. pretrain_loss): a short teacher-forced rollout
  (``pretrain_horizon`` steps, default 1: the current frame and the next one) with detection
  (current raster frame), vectorised map, traffic state (light of every map token), motion
  (every agent's 6-mode prediction at frame 0) and future-state (DYN / MS / TS at every frame).
- **sft** (Eq. sft_loss): a rollout over the horizon with the planners decoding their
  posterior latents; at every frame ``d = 0..T-1`` (``sft_frames="paper"``: frame d decodes
  the backbone's prediction z~_{t+d+1}, the paper's Delta = d + 1 = 1..T; ``"all"`` adds frame
  T) the planning loss (Eq. plan_loss) of the ego and of each reactive agent (a sum over agents
  per sample, as in the paper) and the motion loss of the background agents; frame 0 is also
  the single-step inference path. Optionally the state loss at every frame
  (``sft_state_weight``) keeps the rolled-out tokens decodable. Beyond the paper (weights in
  :class:`LossConfig`, 0 turns them off): the ego mode scorer and the planner selector are
  supervised too (:func:`scorer_terms`, :func:`selector_terms`), so that RL starts from a
  policy whose modes follow the data.
- **rl** (Eq. grpo_loss): G sampled rollouts per scene, rewards (Eq. total_return), group
  advantages, and the policy gradient of the log-probabilities of the sampled actions
  (planner latents, ego modes from the mode scorer, planner choices from the selector: the
  ``actions`` option), optionally clipped over inner iterations and with a KL to the frozen
  SFT policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from maple.data.dataset import Batch
from maple.data.tokens import IGNORE_INDEX
from maple.losses import (
    LossConfig,
    detection_loss,
    group_advantages,
    grpo_loss,
    map_loss,
    motion_loss,
    planning_loss,
    pretrain_objective,
    state_loss,
    traffic_state_loss,
)
from maple.losses.focal import masked_mean
from maple.rollout import RolloutTrace, rollout


@dataclass(frozen=True)
class StageConfig:
    """Options of the stage losses (weights of the loss terms are in :class:`LossConfig`)."""

    pretrain_horizon: int = 1
    """Rollout steps of the pretraining future-state prediction (1: predict the next frame)."""
    sft_state_weight: float = 0.5
    """Weight of the future-state loss at every SFT rollout frame (0: off)."""
    sample_posterior: bool = True
    """SFT / pretraining: decode a sampled posterior latent (the VAE's reparameterisation);
    False decodes its mean (deterministic)."""
    sft_background: Literal["motion", "log"] = "log"
    """SFT: background agents follow the motion head or their logged future."""
    rl_group_size: int = 4
    """GRPO: rollouts per scene (Q)."""
    rl_actions: tuple[str, ...] = ("latent", "mode", "planner")
    """GRPO: sampled actions whose log-probability is trained: planner latents (`latent`),
    the ego mode drawn from the mode scorer (`mode`), planner choices from the selector
    (`planner`). The default is the paper's form: every action sampled, the ego mode from the
    scorer (`maple eval --ego-mode scorer` follows it; `maple eval`'s default drives the
    navigation command's mode, which the scorer is also trained towards in SFT). Without
    `mode` the ego follows its command's mode in RL too."""
    rl_sample_reactive: bool = True
    """GRPO: the reactive agents draw their planner latents too (the paper: every controlled
    agent's action is sampled; the default). False: within a group only the ego's latent is
    drawn and the reactive agents follow their prior means, so that the group's returns
    differ by the ego's actions, not by the other agents' sampling noise (their planner
    choices are still drawn when ``planner`` is an action)."""
    rl_ego_advantage: bool = False
    """GRPO: True gives the ego's actions (its planner latent and mode) their own advantage,
    from the group-centred ego return G + r^e (``RewardTerms.ego_total``), and the reactive
    agents' actions the advantage of the total return R; False (the default): every action
    the advantage of R, the paper's Eq. grpo_loss (the ego's reward is then 1 of 1 + N_R
    vehicle terms and its log-probability summed with the reactive agents')."""
    rl_background: Literal["motion", "log"] = "motion"
    """GRPO: background agents follow the motion head or their log."""
    rl_inner_iters: int = 1
    """GRPO: optimisation passes over each group of rollouts (with clipping when > 1)."""
    rl_plan_anchor: float = 0.1
    """GRPO: weight of the SFT planning loss kept during RL (0: pure policy gradient)."""
    sft_frames: Literal["paper", "all"] = "paper"
    """SFT: supervised frames. ``"paper"``: the T frames 0..T-1, Eq. sft_loss's Delta = 1..T
    (frame d decodes the backbone's d + 1-th prediction, the paper's z~_{t+d+1}; the rollout
    runs T transitions); ``"all"``: frames 0..T (one transition more, the earlier default)."""

    def __post_init__(self) -> None:
        bad = set(self.rl_actions) - {"latent", "mode", "planner"}
        if bad:
            raise ValueError(f"rl_actions: unknown {sorted(bad)} (valid: latent, mode, planner)")
        if self.rl_group_size < 2:
            raise ValueError("rl_group_size must be at least 2 (a group baseline needs two)")
        if self.sft_frames not in ("paper", "all"):
            raise ValueError("sft_frames must be 'paper' or 'all'")
        if self.pretrain_horizon < 0 or self.rl_inner_iters < 1:
            raise ValueError("pretrain_horizon must be >= 0 and rl_inner_iters >= 1")


def _scaled(model, dyn: Tensor) -> Tensor:
    return model.agents.scale_dyn(dyn)


_DIAGNOSTICS = ("count", "matched", "min_ade", "reversed")


def _per_sample(terms: dict[str, Tensor], count: Tensor, batch_size: int,
                frames: int = 1) -> dict[str, Tensor]:
    """Turns means over ``count`` valid rows into sums over agents per sample (averaged over
    samples and ``frames``), the normalisation of Eq. sft_loss; being a sum divided by a
    constant, it also averages exactly across DDP ranks."""
    f = count.float() / (batch_size * frames)
    return {k: (v * f if k.rsplit("/", 1)[-1] not in _DIAGNOSTICS else v)
            for k, v in terms.items()}


def state_terms(model, trace: RolloutTrace, batch: Batch, cfg: LossConfig) -> dict[str, Tensor]:
    """Eq. fse_loss at every frame of the trace (DYN in network units: positions / pos_scale,
    speeds / speed_scale, accelerations / accel_scale); summed over agents, averaged over
    frames and samples."""
    R = trace.horizon + 1
    valid = batch.rollout_valid[:, :, :R]
    t = state_loss(_scaled(model, trace.dyn_pred), _scaled(model, batch.dyn[:, :, :R]),
                   trace.ms_logits, batch.ms[:, :, :R], trace.ts_logits,
                   batch.ts[:, :, :R], valid, cfg)
    return _per_sample(t, valid.sum(), batch.batch_size, R)


def motion_terms(
    trace: RolloutTrace, batch: Batch, slots: slice, frames: range, cfg: LossConfig
) -> dict[str, Tensor]:
    """Motion loss (winner-take-all over modes) of agent ``slots`` at ``frames``, summed over
    frames and over agents per sample; rows are (sample, agent) pairs with a valid target.
    One loss call for all frames (the terms reduced per frame, then combined); diagnostics are
    averaged over the frames."""
    B = batch.batch_size
    fr = slice(frames.start, frames.stop, frames.step)
    traj = trace.motion[:, slots, fr].movedim(2, 0).flatten(1, 2)  # (F, B*S, Km, W, 2)
    logits = trace.motion_logits[:, slots, fr].movedim(2, 0).flatten(1, 2)
    gt = batch.future[:, slots, fr, :, :2].movedim(2, 0).flatten(1, 2)  # (F, B*S, W, 2)
    gv = batch.future_valid[:, slots, fr].movedim(2, 0).flatten(1, 2)
    gv = gv & trace.valid[:, slots, fr].movedim(2, 0).flatten(1, 2)[..., None]
    t = motion_loss(traj, logits, gt, gv, cfg)  # (F,) each
    f = gv.any(-1).sum(-1).to(traj.dtype) / B  # agents per sample at each frame
    return {k: (v.mean() if k.rsplit("/", 1)[-1] in _DIAGNOSTICS else (v * f).sum())
            for k, v in t.items()}


def pretrain_step(
    model, batch: Batch, loss_cfg: LossConfig, cfg: StageConfig
) -> tuple[Tensor, dict[str, Tensor], RolloutTrace]:
    trace = rollout(
        model,
        batch,
        horizon=cfg.pretrain_horizon,
        policy="teacher",
        background="log",
        rewards=False,
        sample_posterior=cfg.sample_posterior,
        ego_modes="followed",
    )
    aux = trace.aux
    terms: dict[str, Tensor] = {}
    if batch.raster is not None:
        terms.update(
            detection_loss(
                aux["det_logits"],
                aux["det_boxes"],
                batch.det_boxes[:, -1],
                batch.det_types[:, -1],
                batch.det_mask[:, -1],
                loss_cfg,
                box_scale=model.cfg.pos_scale,
            )
        )
        terms.update(
            map_loss(
                aux["map_logits"],
                aux["map_points"],
                batch.map_points,
                batch.map_mask & batch.map_in_raster,
                loss_cfg,
                point_scale=model.cfg.pos_scale,
            )
        )
    light = torch.where(batch.map_mask, batch.map_light[:, :, 0], IGNORE_INDEX)
    terms.update(traffic_state_loss(aux["light_logits"], light, loss_cfg))
    terms.update(motion_terms(trace, batch, slice(0, None), range(1), loss_cfg))
    terms.update(state_terms(model, trace, batch, loss_cfg))
    loss = pretrain_objective(terms, loss_cfg)
    terms["pretrain"] = loss
    return loss, terms, trace


def planning_terms(trace: RolloutTrace, batch: Batch, cfg: LossConfig,
                   plans: Tensor | None = None, prefix: str = "plan") -> dict[str, Tensor]:
    """Eq. plan_loss of the ego and the reactive agents at every frame of a teacher-forced
    trace, summed over frames; the reactive term is a sum over agents per sample. Rows are
    (sample, agent, frame) triples, all frames in one loss call per role (a frame's mean times
    its row count is its sum, so the total is the same as frame by frame). ``plans`` (B, Nc,
    R, W, 2): other trajectories than ``trace.plans`` (the prior-mean decodes), scored by the
    regression term alone (no KL, collision or boundary term), under ``prefix``."""
    B = batch.batch_size
    Nc = trace.num_controlled
    R = trace.horizon + 1
    out: dict[str, Tensor] = {}
    fut = batch.future[:, :, :R, :, :2]  # (B, A, R, W, 2)
    fv = batch.future_valid[:, :, :R]  # (B, A, R, W)
    A, W = fut.shape[1], fut.shape[3]
    others = fut.transpose(1, 2)  # (B, R, A, W, 2): every agent at each frame
    ov = (fv & trace.valid[:, :, :R, None]).transpose(1, 2)  # (B, R, A, W)
    E, P = batch.edge_points.shape[1:3]
    for name, sl in (("ego", slice(0, 1)), ("react", slice(1, Nc))):
        n = sl.stop - sl.start
        if n == 0:
            continue
        rows = (trace.agent_mask[:, sl, None] & fv[:, sl].any(-1)).reshape(-1)  # (B*n*R,)
        if not bool(rows.any()):
            continue
        flat = lambda t, sl=sl: t[:, sl, :R].flatten(0, 2)  # noqa: E731
        if plans is None:
            # every other agent, excluding the planned agent itself, and the road edges
            dev = fut.device
            excl = torch.ones(n, A, dtype=torch.bool, device=dev)
            excl[torch.arange(n, device=dev), torch.arange(sl.start, sl.stop, device=dev)] = False
            o = others[:, None].expand(B, n, R, A, W, 2).reshape(-1, A, W, 2)
            o_v = (ov[:, None] & excl[None, :, None, :, None]).reshape(-1, A, W)
            edges = batch.edge_points[:, None, None].expand(B, n, R, E, P, 2).reshape(
                -1, E, P, 2)
            emask = batch.edge_mask[:, None, None].expand(B, n, R, E).reshape(-1, E)
            t = planning_loss(
                flat(trace.plans), flat(fut), flat(fv), flat(trace.mu_q), flat(trace.logsig_q),
                flat(trace.mu_p), flat(trace.logsig_p), rows, others=o, others_valid=o_v,
                boundaries=edges, boundary_mask=emask, cfg=cfg,
                start=flat(trace.states[..., :2]))
        else:  # the regression term alone: no copies of the other agents and edges
            t = planning_loss(flat(plans), flat(fut), flat(fv), None, None, None, None, rows,
                              cfg=cfg)
            t = {"plan/mse": t["plan/mse"], "plan": cfg.lambda_mse * t["plan/mse"]}
        per_sample = rows.float().sum() / B  # agents per sample: sum over agents
        for k, v in t.items():
            out[k.replace("plan", f"{prefix}_{name}", 1)] = v * per_sample
    return out


def scorer_terms(trace: RolloutTrace, batch: Batch) -> dict[str, Tensor]:
    """Supervision of the ego mode scorer: at every frame of the trace, cross-entropy of its
    logits towards the ego mode whose decoded plan is closest (mean distance over the valid
    waypoints) to the logged future, averaged over samples and frames. ``scorer/acc``: the
    share of frames where its argmax is that mode; ``scorer/command``: where that mode is the
    navigation command's. Needs a trace with every ego mode decoded (``ego_modes="all"``)."""
    R = trace.horizon + 1
    modes = trace.ego_modes.detach()  # (B, R, K, W, 2)
    fut = batch.future[:, 0, :R, :, :2]  # (B, R, W, 2)
    fv = batch.future_valid[:, 0, :R].to(modes.dtype)  # (B, R, W)
    err = (modes - fut[:, :, None]).norm(dim=-1)  # (B, R, K, W)
    ade = (err * fv[:, :, None]).sum(-1) / fv.sum(-1, keepdim=True).clamp(min=1)
    target = ade.argmin(-1)  # (B, R)
    rows = (fv.sum(-1) > 0) & trace.agent_mask[:, :1]
    logits = trace.mode_logits[:, :R]
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 1), target.flatten(),
                                           reduction="none").view_as(target)
    hit = (logits.argmax(-1) == target).to(ce.dtype)
    cmd = (target == trace.ego_mode[:, :R]).to(ce.dtype)
    # a sum over the supervised frames divided by a constant (averages exactly across DDP ranks)
    loss = torch.where(rows, ce, torch.zeros_like(ce)).sum() / (batch.batch_size * R)
    return {"scorer": loss, "scorer/acc": masked_mean(hit, rows),
            "scorer/command": masked_mean(cmd, rows)}


def selector_terms(trace: RolloutTrace) -> dict[str, Tensor]:
    """Supervision of the planner selector: cross-entropy of its frame-0 logits towards each
    reactive agent's assigned planner (pool id - 1), summed over the existing reactive slots
    and averaged over samples (as the reactive planning loss); ``selector/acc`` the share its
    argmax gets right."""
    logits = trace.selector_logits  # (B, NR, NP)
    pid = trace.planner[:, 1:]
    rows = pid > 0
    target = (pid - 1).clamp(min=0)
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 1), target.flatten(),
                                           reduction="none").view_as(target)
    hit = (logits.argmax(-1) == target).to(ce.dtype)
    loss = torch.where(rows, ce, torch.zeros_like(ce)).sum() / trace.batch_size
    return {"selector": loss, "selector/acc": masked_mean(hit, rows)}


def sft_step(
    model, batch: Batch, loss_cfg: LossConfig, cfg: StageConfig
) -> tuple[Tensor, dict[str, Tensor], RolloutTrace]:
    T = batch.rollout_steps.shape[1] - 1
    horizon = T - 1 if cfg.sft_frames == "paper" else T
    score_modes = loss_cfg.sft_scorer_weight > 0
    score_planners = loss_cfg.sft_selector_weight > 0 and batch.num_reactive > 0
    prior = loss_cfg.sft_prior_plan_weight > 0
    trace = rollout(model, batch, horizon=horizon, policy="teacher",
                    background=cfg.sft_background, rewards=False,
                    sample_posterior=cfg.sample_posterior,
                    ego_modes="all" if score_modes else "followed", aux=False,
                    score_planners=score_planners, prior_plans=prior)
    terms = planning_terms(trace, batch, loss_cfg)
    if prior:
        terms.update(planning_terms(trace, batch, loss_cfg, plans=trace.aux["plans_prior"],
                                    prefix="prior"))
    Nc = trace.num_controlled
    R = trace.horizon + 1
    bg = motion_terms(trace, batch, slice(Nc, None), range(R), loss_cfg)
    terms.update({k.replace("mot", "bg_mot", 1): v for k, v in bg.items()})
    we = loss_cfg.sft_ego_weight
    loss = we * terms.get("plan_ego", 0.0) + terms.get("plan_react", 0.0)
    loss = loss + loss_cfg.sft_bg_motion_weight * terms.get("bg_mot", 0.0)
    if prior:
        w = loss_cfg.sft_prior_plan_weight
        loss = loss + w * (we * terms.get("prior_ego", 0.0) + terms.get("prior_react", 0.0))
    if cfg.sft_state_weight > 0:
        st = state_terms(model, trace, batch, loss_cfg)
        terms.update(st)
        loss = loss + cfg.sft_state_weight * st["state"]
    if score_modes:
        terms.update(scorer_terms(trace, batch))
        loss = loss + loss_cfg.sft_scorer_weight * terms["scorer"]
    if score_planners and trace.selector_logits is not None:
        terms.update(selector_terms(trace))
        loss = loss + loss_cfg.sft_selector_weight * terms["selector"]
    terms["sft"] = loss
    return loss, terms, trace


def rl_logp(trace: RolloutTrace, actions: tuple[str, ...], part: str = "all") -> Tensor:
    """Per-frame log-probability ``(N, R)`` of the chosen action kinds; ``part``: ``"all"``,
    the ego's actions (``"ego"``: its planner latent and mode) or the others' (``"others"``:
    the reactive agents' latents and the planner choices)."""
    lp = torch.zeros_like(trace.logp)
    ego = trace.logp_ego if trace.logp_ego is not None else torch.zeros_like(trace.logp)
    if "latent" in actions:
        lp = lp + {"all": trace.logp_latent, "ego": ego,
                   "others": trace.logp_latent - ego}[part]
    if "mode" in actions and part in ("all", "ego"):
        lp = lp + trace.logp_mode
    if "planner" in actions and part in ("all", "others"):
        lp = lp + torch.nn.functional.pad(trace.logp_planner[:, None], (0, trace.horizon))
    return lp


def rl_parts(trace: RolloutTrace, cfg: StageConfig) -> dict[str, Tensor]:
    """Part -> its per-frame log-probability (N, R) (:func:`rl_logp`): the ego's and the
    others' with ``cfg.rl_ego_advantage``, else all of them together."""
    parts = ("ego", "others") if cfg.rl_ego_advantage else ("all",)
    return {p: rl_logp(trace, cfg.rl_actions, p) for p in parts}


def rl_rollout(
    model,
    batch: Batch,
    cfg: StageConfig,
    reward_cfg=None,
    generator: torch.Generator | None = None,
    replay: RolloutTrace | None = None,
    context=None,
) -> RolloutTrace:
    return rollout(
        model,
        batch,
        policy="sample",
        group_size=cfg.rl_group_size,
        background=cfg.rl_background,
        ego_mode="scorer" if "mode" in cfg.rl_actions else "command",
        select_planners="planner" in cfg.rl_actions,
        rewards=True,
        reward_config=reward_cfg,
        generator=generator,
        replay=replay,
        ego_modes="followed",
        context=context,
        aux=False,
        sample_reactive=cfg.rl_sample_reactive,
    )


def rl_step(
    model,
    batch: Batch,
    loss_cfg: LossConfig,
    cfg: StageConfig,
    reward_cfg=None,
    ref_model=None,
    generator: torch.Generator | None = None,
    replay: RolloutTrace | None = None,
    old_logp: dict[str, Tensor] | None = None,
) -> tuple[Tensor, dict[str, Tensor], RolloutTrace]:
    """One GRPO loss. ``replay``/``old_logp``: re-evaluate a previous group's actions under the
    current parameters (inner iterations with the clipped ratio); ``old_logp`` maps each part
    of :func:`rl_parts` to its (B, G, R) log-probabilities. With ``cfg.rl_ego_advantage`` the
    loss is the sum of the ego part's (advantage of ``ego_total``) and the others' (advantage
    of ``total``)."""
    ctx = model.encode(batch)  # shared by the group's rollouts and the SFT anchor
    trace = rl_rollout(model, batch, cfg, reward_cfg, generator, replay, context=ctx)
    B, G = batch.batch_size, cfg.rl_group_size
    R = trace.horizon + 1
    rw = trace.rewards if replay is None else replay.rewards
    eps = dict(scale_std=loss_cfg.scale_std, eps=loss_cfg.std_eps)
    adv = {"all": group_advantages(rw.total.detach().view(B, G), **eps)}
    adv["others"] = adv["all"]
    adv["ego"] = group_advantages(rw.ego_total.detach().view(B, G), **eps)
    mask = trace.step_mask.view(B, G, R)
    parts = rl_parts(trace, cfg)
    ref = None
    if ref_model is not None and loss_cfg.kl_beta > 0:
        with torch.no_grad():
            rtr = rl_rollout(ref_model, batch, cfg, reward_cfg, replay=trace.detach())
        ref = rl_parts(rtr, cfg)
    terms: dict[str, Tensor] = {}
    for name, logp in parts.items():
        t = grpo_loss(logp.view(B, G, R), adv[name], mask,
                      old_logp=None if old_logp is None else old_logp[name],
                      ref_logp=None if ref is None else ref[name].view(B, G, R), cfg=loss_cfg)
        for k, v in t.items():
            terms[k] = terms[k] + v if k in terms else v
            if len(parts) > 1:
                terms[f"{k}_{name}"] = v
    if len(parts) > 1:  # diagnostics are means, not sums, over the parts
        for k in ("rl/clip_frac", "rl/adv_abs", "rl/kl"):
            terms[k] = terms[k] / len(parts)
    loss = terms["rl"]
    if cfg.rl_plan_anchor > 0:
        anchor, aterms, _ = sft_anchor(model, batch, loss_cfg, context=ctx)
        terms["rl/plan_anchor"] = anchor
        loss = loss + cfg.rl_plan_anchor * anchor
    for k, v in rw.as_metrics().items():
        terms[k] = torch.as_tensor(v)
    terms["rl_total"] = loss
    return loss, terms, trace


def sft_anchor(model, batch: Batch, loss_cfg: LossConfig, context=None):
    """The ego and reactive planning loss at frame 0 (keeps RL close to the data);
    ``context``: the batch's encoding when the caller has it."""
    trace = rollout(model, batch, horizon=0, policy="teacher", rewards=False,
                    sample_posterior=False, ego_modes="followed", context=context, aux=False)
    t = planning_terms(trace, batch, loss_cfg)
    return t.get("plan_ego", 0.0) + t.get("plan_react", 0.0), t, trace
