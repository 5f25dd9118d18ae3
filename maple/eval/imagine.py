"""Imagination vs reality: the MAPLE policy's latent rollout at each replan against what the
simulator then did over the same seconds (``maple eval --imagine``).

At a replan the policy only needs the ego's plan of frame 0; with ``imagine`` it also plays the
scene forward T rollout steps (the reactive agents on their planners, the background on the
motion head, greedy) and keeps an :class:`Imagined` record: every slot's decoded states over the
horizon in world coordinates, its TTC and collisions. :func:`divergence` aligns each record with
the simulated states (rollout frame d of a replan at simulator step k is step
``k + d * round(dt / DT)``) and measures, per agent and per route:

- ADE / FDE (m): mean / last-frame distance of imagined vs simulated positions over the frames
  1..T that both have (the ego, each reactive agent; background slots are kept per agent too);
- the ego's minimum TTC over the horizon imagined vs actual (the actual one computed by the
  very function the rollout uses, :func:`maple.rewards.agent_contacts`, on the simulated
  states of the same slots at the same frames; both clipped to the TTC horizon, 3 s);
- collisions of the ego imagined that did not happen ("false alarms") and the other way round
  ("missed"), per replan.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from maple.geometry.planar import from_frame, wrap_angle
from maple.rewards import RewardConfig, agent_contacts
from maple.scene.types import DT

ROLES = ("ego", "reactive", "background")


@dataclass
class Imagined:
    """One replan's latent rollout. Axis order: R = T + 1 frames (frame 0: the perceived state
    at the replan), A slots (0 ego, 1..N_R reactive, then background).

    ``step`` the simulator step of the replan, ``time`` its seconds; ``dt`` seconds per rollout
    step; ``agent_ids`` (A,) ("" padding); ``roles`` (A,) 0 ego / 1 reactive / 2 background;
    ``states`` (R, A, 5) world ``[x, y, yaw, speed, accel]``; ``valid`` (R, A); ``size`` (A, 2)
    [length, width]; ``ttc`` (R, A) seconds (inf: none within the TTC horizon);
    ``collision`` (R, A); ``planner`` (Nc,) pool ids; ``planner_names`` names of the pool ids.
    """

    step: int
    time: float
    dt: float
    agent_ids: list[str]
    roles: np.ndarray
    states: np.ndarray
    valid: np.ndarray
    size: np.ndarray
    ttc: np.ndarray
    collision: np.ndarray
    planner: np.ndarray
    planner_names: list[str]

    @property
    def num_frames(self) -> int:
        return int(self.states.shape[0])

    @property
    def stride(self) -> int:
        """Simulator steps per rollout step."""
        return max(int(round(self.dt / DT)), 1)


def world_states(states: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Ego-frame ``[x, y, yaw, speed, accel]`` states (..., 5) to the world (the frame's
    origin (2,) and heading)."""
    out = np.array(states, np.float64, copy=True)
    pose = np.array([origin[0], origin[1], heading], np.float64)
    out[..., :2] = from_frame(out[..., :2].reshape(-1, 2), pose).reshape(out[..., :2].shape)
    out[..., 2] = wrap_angle(out[..., 2] + heading)
    return out


def imagined_from_trace(trace: Any, step: int, time: float) -> Imagined:
    """The :class:`Imagined` record of sample 0, group member 0 of a
    :class:`~maple.rollout.RolloutTrace` made at simulator step ``step``."""
    origin = trace.origin[0].detach().cpu().double().numpy()
    heading = float(trace.yaw[0])
    states = trace.states[0].detach().cpu().double().numpy()  # (A, R, 5)
    nc = trace.num_controlled
    A = states.shape[0]
    roles = np.full(A, 2, np.int64)
    roles[0], roles[1:nc] = 0, 1
    mask = trace.agent_mask[0].cpu().numpy().astype(bool)
    valid = trace.valid[0].cpu().numpy().astype(bool) & mask[:, None]
    return Imagined(
        step=int(step), time=float(time), dt=float(trace.dt[0]),
        agent_ids=[str(a) if mask[j] else "" for j, a in enumerate(trace.agent_ids[0])],
        roles=roles, states=world_states(states, origin, heading).transpose(1, 0, 2),
        valid=valid.T.copy(), size=trace.size[0].detach().cpu().double().numpy(),
        ttc=trace.ttc[0].detach().cpu().double().numpy().T.copy(),
        collision=trace.collision[0].cpu().numpy().astype(bool).T.copy(),
        planner=trace.planner[0].cpu().numpy().astype(np.int64),
        planner_names=list(trace.planner_names))


# ------------------------------------------------------------------------------------------
# what happened


@dataclass
class Aligned:
    """The simulated counterpart of one :class:`Imagined` record: ``states`` (R, A, 5) the
    simulated states of the same slots at the same seconds, ``valid`` (R, A) where both the
    imagination and the simulator have the agent (frame d at or before the route's last
    step), ``sim_steps`` (R,) the simulator step of each frame (may run past the route's end:
    those frames are invalid), ``ttc`` / ``collision`` (R, A) computed on the simulated states
    as the rollout does."""

    states: np.ndarray
    valid: np.ndarray
    sim_steps: np.ndarray
    ttc: np.ndarray
    collision: np.ndarray


def align(im: Imagined, sim_states: np.ndarray, sim_valid: np.ndarray, ids: Sequence[str],
          cfg: RewardConfig | None = None) -> Aligned:
    """The simulated states (``sim_states`` (A_scene, S, 5), ``sim_valid`` (A_scene, S), scene
    agent ``ids``) at the frames of ``im``."""
    cfg = cfg or RewardConfig()
    index = {a: j for j, a in enumerate(ids)}
    R, A = im.valid.shape
    S = sim_states.shape[1]
    steps = im.step + im.stride * np.arange(R)
    states = np.zeros((R, A, 5))
    valid = np.zeros((R, A), bool)
    for a, aid in enumerate(im.agent_ids):
        j = index.get(aid)
        if j is None:
            continue
        ok = steps < S
        k = steps[ok]
        states[ok, a] = sim_states[j, k]
        valid[ok, a] = sim_valid[j, k]
    with torch.no_grad():
        hit, ttc = agent_contacts(torch.as_tensor(states.transpose(1, 0, 2))[None],
                                  torch.as_tensor(valid.T)[None],
                                  torch.as_tensor(im.size)[None], horizon=cfg.ttc_horizon,
                                  step=cfg.ttc_step, tol=cfg.collision_tol)
    return Aligned(states=states, valid=valid & im.valid, sim_steps=steps,
                   ttc=ttc[0].numpy().T.copy(), collision=hit[0].numpy().T.copy())


@dataclass
class ReplanDivergence:
    """One replan: ``ade`` / ``fde`` (A,) metres per slot (NaN: no frame 1..T compared);
    ``ttc_imagined`` / ``ttc_actual`` the ego's minimum TTC over frames 1..T (clipped to the
    TTC horizon); ``collision_imagined`` / ``collision_actual`` the ego collides at some frame
    1..T."""

    step: int
    ade: np.ndarray
    fde: np.ndarray
    ttc_imagined: float
    ttc_actual: float
    collision_imagined: bool
    collision_actual: bool


def replan_divergence(im: Imagined, al: Aligned, ttc_clip: float = 3.0) -> ReplanDivergence:
    """Imagined vs simulated for one replan (frames 1..T)."""
    ok = al.valid[1:]  # (T, A)
    err = np.hypot(*(im.states[1:, :, :2] - al.states[1:, :, :2]).transpose(2, 0, 1))
    n = ok.sum(0)
    ade = np.where(n > 0, np.where(ok, err, 0.0).sum(0) / np.maximum(n, 1), np.nan)
    last = np.where(ok.any(0), ok.shape[0] - 1 - np.argmax(ok[::-1], 0), 0)
    fde = np.where(n > 0, err[last, np.arange(err.shape[1])], np.nan)
    e_ok = ok[:, 0]

    def min_ttc(ttc: np.ndarray) -> float:
        vals = np.minimum(ttc[1:, 0][e_ok], ttc_clip)
        return float(vals.min()) if vals.size else math.nan

    return ReplanDivergence(
        step=im.step, ade=ade, fde=fde, ttc_imagined=min_ttc(im.ttc),
        ttc_actual=min_ttc(al.ttc),
        collision_imagined=bool((im.collision[1:, 0] & e_ok).any()),
        collision_actual=bool((al.collision[1:, 0] & e_ok).any()))


@dataclass
class AgentDivergence:
    """One agent over a route's replans: mean ADE / FDE (m) over the replans that compared it
    (``replans``)."""

    agent_id: str
    role: str
    ade: float
    fde: float
    replans: int


@dataclass
class RouteDivergence:
    """A route's imagination vs reality figures (see the module docstring); ``agents`` one
    entry per agent compared at least once (the ego first, then by slot order of first
    appearance)."""

    replans: int
    ade_ego: float
    fde_ego: float
    ade_reactive: float
    fde_reactive: float
    ttc_imagined_min: float
    ttc_actual_min: float
    ttc_mae: float
    collisions_imagined_only: int
    collisions_actual_only: int
    agents: list[AgentDivergence] = field(default_factory=list)
    per_replan: list[ReplanDivergence] = field(default_factory=list, repr=False)

    def scores(self) -> dict[str, Any]:
        """The JSON figures of ``results.json`` (per route)."""
        out = {k: getattr(self, k) for k in (
            "replans", "ade_ego", "fde_ego", "ade_reactive", "fde_reactive",
            "ttc_imagined_min", "ttc_actual_min", "ttc_mae", "collisions_imagined_only",
            "collisions_actual_only")}
        out["agents"] = [{"id": a.agent_id, "role": a.role, "ade": a.ade, "fde": a.fde,
                          "replans": a.replans} for a in self.agents]
        return out


def _mean(x: Sequence[float]) -> float:
    v = np.asarray([a for a in x if math.isfinite(a)], np.float64)
    return float(v.mean()) if v.size else math.nan


def _min(x: Sequence[float]) -> float:
    v = [a for a in x if math.isfinite(a)]
    return float(min(v)) if v else math.nan


def divergence(imagined: Sequence[Imagined], sim_states: np.ndarray, sim_valid: np.ndarray,
               ids: Sequence[str], cfg: RewardConfig | None = None) -> RouteDivergence:
    """A route's :class:`RouteDivergence` from its replans' records and the simulated states
    (``sim_states`` (A_scene, S, 5), ``sim_valid`` (A_scene, S): a
    :class:`~maple.eval.sim.SimResult`'s ``agent_states`` / ``agent_valid``; ``ids`` the
    scene's agent ids)."""
    cfg = cfg or RewardConfig()
    per: list[ReplanDivergence] = []
    seen: dict[str, tuple[str, list[float], list[float]]] = {}
    for im in imagined:
        rd = replan_divergence(im, align(im, sim_states, sim_valid, ids, cfg), cfg.ttc_horizon)
        per.append(rd)
        for a, aid in enumerate(im.agent_ids):
            if aid and math.isfinite(rd.ade[a]):
                role = ROLES[int(im.roles[a])]
                entry = seen.setdefault(aid, (role, [], []))
                entry[1].append(float(rd.ade[a]))
                entry[2].append(float(rd.fde[a]))
    agents = [AgentDivergence(aid, role, _mean(a), _mean(f), len(a))
              for aid, (role, a, f) in seen.items()]
    agents.sort(key=lambda g: ROLES.index(g.role))

    def role_mean(role: str, key: str) -> float:
        return _mean([getattr(g, key) for g in agents if g.role == role])

    ttc_err = [abs(r.ttc_imagined - r.ttc_actual) for r in per
               if math.isfinite(r.ttc_imagined) and math.isfinite(r.ttc_actual)]
    return RouteDivergence(
        replans=len(per), ade_ego=role_mean("ego", "ade"), fde_ego=role_mean("ego", "fde"),
        ade_reactive=role_mean("reactive", "ade"), fde_reactive=role_mean("reactive", "fde"),
        ttc_imagined_min=_min([r.ttc_imagined for r in per]),
        ttc_actual_min=_min([r.ttc_actual for r in per]), ttc_mae=_mean(ttc_err),
        collisions_imagined_only=sum(r.collision_imagined and not r.collision_actual
                                     for r in per),
        collisions_actual_only=sum(r.collision_actual and not r.collision_imagined
                                   for r in per),
        agents=agents, per_replan=per)


SUMMARY_KEYS = ("ade_ego", "fde_ego", "ade_reactive", "fde_reactive", "ttc_mae")


def summarize(routes: Sequence[RouteDivergence]) -> dict[str, float]:
    """Means over routes of :data:`SUMMARY_KEYS` (NaN routes skipped) and the totals of the
    collision mismatches, as ``imagine/<key>``."""
    out = {f"imagine/{k}": _mean([getattr(r, k) for r in routes]) for k in SUMMARY_KEYS}
    out["imagine/collisions_imagined_only"] = float(sum(r.collisions_imagined_only
                                                         for r in routes))
    out["imagine/collisions_actual_only"] = float(sum(r.collisions_actual_only
                                                       for r in routes))
    return out


__all__ = ["Aligned", "AgentDivergence", "Imagined", "ReplanDivergence", "RouteDivergence",
           "SUMMARY_KEYS", "align", "divergence", "imagined_from_trace", "replan_divergence",
           "summarize"]
