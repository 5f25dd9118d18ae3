"""Rollout rewards (paper, "Post-Training Reinforcement Learning" and appendix "Diversity Reward").

Computed from a latent rollout's decoded states, batched over N rollouts (scenes x GRPO groups).
Axis order everywhere: N rollouts, A agent slots (0 ego, 1..N_R reactive, then background),
Nc = 1 + N_R controlled slots (the first Nc), R = T + 1 rollout frames (d = 0 is the current
frame, d = 1..T the rolled-out ones), T steps (step d goes from frame d - 1 to frame d), M map
segments, P points per segment, Q route points. The one exception is :func:`collision_pairs`,
which returns (N, R, A, A) for event logging.

Terms (each a small function returning values and, where it matters, a valid mask):

- collisions per agent and frame (box overlap with any other valid agent, real sizes);
- TTC per agent and frame (:func:`maple.geometry.min_ttc`, constant velocity, 0.1 s to 3 s);
- global reward G = l / T - c_col (sum_d Col(ego) + sum_j sum_d Col(a_j)) (Eq. global_reward);
- vehicle reward r = sum_d [w_rc RC - w_ttc phi(TTC) - w_prog L_prog] (Eq. agent_reward; the
  paper writes "+ phi" but calls it a penalty, so it is subtracted);
- behavior descriptor Gamma (8 components, :data:`DESCRIPTOR_NAMES`) and diversity D
  (Eq. div_reward);
- total R = w_global G + w_diversity D + w_vehicle (w_ego r^e + sum_j r^{a_j}) (Eq. total_return).

Every weight and threshold is a field of :class:`RewardConfig` (the only place with defaults).
Nothing here loops in Python over agents, frames or pairs, nothing calls ``.item()`` except
:meth:`RewardTerms.as_metrics`; gradients flow wherever the caller's grad mode allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from maple import descriptors as desc
from maple.geometry import (
    TTC_INFRACTION,
    min_ttc,
    pairwise_overlap,
    pairwise_overlap_and_ttc,
    polyline_lengths,
    project_to_polyline,
)

DESCRIPTOR_NAMES: tuple[str, ...] = (
    "mean_accel", "mean_abs_jerk", "min_ttc", "lane_center_error", "lane_change_time",
    "drivable_compliance", "direction_compliance", "light_compliance",
)
"""Names of the 8 behavior-descriptor components, in the order of the last descriptor axis."""


@dataclass(frozen=True)
class RewardConfig:
    """Weights and thresholds of every reward term (the single place holding their defaults)."""

    # Global reward
    collision_penalty: float = 1.0
    """Col(.): penalty per controlled agent per rollout frame (d = 1..T) in collision."""
    collision_tol: float | None = None
    """Box interpenetration (m) needed to count as overlap; None: the per-dtype default."""
    # TTC
    ttc_horizon: float = 3.0
    """TTC projection horizon, seconds (nuPlan: 3 s)."""
    ttc_step: float = 0.1
    """TTC projection step, seconds (nuPlan: 0.1 s)."""
    # Vehicle-specific reward
    rc_norm: float = 10.0
    """RC = route progress increment (m) divided by this (m)."""
    ttc_max: float = TTC_INFRACTION
    """phi(TTC) = max(0, ttc_max - TTC), seconds (nuPlan's infraction threshold)."""
    min_progress: float = 0.1
    """A step whose route progress increment is below this (m per step) makes no progress."""
    route_end_margin: float = 2.0
    """The route wants movement while more than this (m) of it remains ahead of the agent."""
    no_progress_cost: float = 1.0
    """Weight of the no-progress indicator inside L_prog."""
    dev_free: float = 1.0
    """Lateral offset from the reference route (m) tolerated without penalty."""
    dev_scale: float = 2.0
    """Deviation penalty = clip((|lateral| - dev_free) / dev_scale, 0, 1)."""
    deviation_cost: float = 1.0
    """Weight of the deviation penalty inside L_prog."""
    rc_weight: float = 1.0
    """Weight of RC in the per-step vehicle reward."""
    ttc_weight: float = 1.0
    """Weight of phi(TTC) (subtracted) in the per-step vehicle reward."""
    prog_weight: float = 1.0
    """Weight of L_prog (subtracted) in the per-step vehicle reward."""
    # Behavior descriptor (fixed normalisation ranges)
    accel_min: float = -4.0
    """(i) Mean acceleration (m/s^2) mapped to 0."""
    accel_max: float = 4.0
    """(i) Mean acceleration (m/s^2) mapped to 1."""
    jerk_max: float = 8.0
    """(ii) Mean absolute jerk (m/s^3) mapped to 1 (larger values clip)."""
    ttc_clip: float = 3.0
    """(iii) Minimum TTC (s) mapped to 1 (larger values and inf clip)."""
    center_error_max: float = 2.0
    """(iv) Per-frame distance to the nearest centerline (m) clipped here and mapped to 1."""
    lane_change_offset: float = 1.75
    """(v) Offset from the start lane (m, half a lane width) that means a lane change."""
    no_bounds_half_width: float = 2.0
    """(vi, viii) Half width (m) of segments without boundaries."""
    moving_speed: float = 0.5
    """(vii) Frames with |speed| above this (m/s) count for driving direction."""
    direction_tolerance: float = math.pi / 2
    """(vii) Largest heading difference (rad) to the nearest lane that is still compliant."""
    joint_tol: float = 0.05
    """(v, viii) Distance (m) within which a segment's end is the next segment's start."""
    # Diversity
    diversity_norm: Literal["used", "pool"] = "used"
    """Divide the pairwise sum by n(n-1) of planners in use, or N_R(N_R-1) of the pool."""
    planner_pool_size: int = 8
    """N_R, the reactive planners in the pool (normaliser of diversity_norm='pool')."""
    # Total return
    w_global: float = 1.0
    """Weight of the global reward G in the total return."""
    w_diversity: float = 1.0
    """Weight of the diversity reward D in the total return."""
    w_vehicle: float = 1.0
    """Weight of the summed vehicle-specific rewards in the total return."""
    w_ego: float = 1.0
    """Extra factor on the ego's own vehicle-specific reward."""
    # What Bench2Drive's driving score prices, for the ego (0 / False, the defaults: the paper's
    # form; README "Departures" gives the values tried and what they did)
    ego_collision_cost: float = 0.0
    """Subtracted once from the ego's vehicle reward when it collides in the rollout. 20 is
    more than any wait can cost (at most T x no_progress_cost plus the forgone RC, about 8 + 5
    at T = 8), as the driving score prices a collision (x 0.5 .. 0.65) and a wait not at all;
    at the cpu preset the ego then learnt to brake and creep (README "Departures")."""
    ego_collision_at_fault: bool = True
    """Price only the ego's collisions at fault: with an agent whose centre is not behind the
    ego's rear quarter (being hit from behind is not the ego's doing; nuPlan's at-fault rule).
    A model's imagined agents drive into the ego more than real ones: slowing down for them
    would be learnt otherwise."""
    red_light_cost: float = 0.0
    """Subtracted from the ego's vehicle reward per red-light crossing (DS x 0.7)."""
    stop_sign_cost: float = 0.0
    """Subtracted from the ego's vehicle reward per stop-sign line crossed without having come
    below ``stopped_speed`` in the rollout before it (DS x 0.8)."""
    stopped_speed: float = 0.5
    """m/s: 'stopped' for the stop-sign term."""
    excuse_waiting: bool = False
    """No no-progress cost for a controlled agent while a leader, a red or yellow light's stop
    line or a stop-sign line is within its stopping distance ahead (waiting there is right)."""
    wait_decel: float = 3.0
    """m/s^2: stopping distance v^2 / (2 wait_decel) + ``wait_margin`` for the excuse."""
    wait_margin: float = 8.0
    """m added to the stopping distance (and to half the two boxes' lengths for a leader)."""

    def __post_init__(self) -> None:
        positive = ("ttc_horizon", "ttc_step", "rc_norm", "dev_scale", "jerk_max", "ttc_clip",
                    "center_error_max", "lane_change_offset", "joint_tol")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"RewardConfig.{name} must be positive, got {getattr(self, name)}")
        if not self.accel_max > self.accel_min:
            raise ValueError("RewardConfig: accel_max must exceed accel_min")
        if self.diversity_norm not in ("used", "pool"):
            raise ValueError(f"RewardConfig.diversity_norm: unknown {self.diversity_norm!r}")
        if self.diversity_norm == "pool" and self.planner_pool_size < 2:
            raise ValueError("RewardConfig.planner_pool_size must be >= 2 for 'pool'")


def _check(ok: bool, msg: str) -> None:
    if not ok:
        raise ValueError(msg)


@dataclass(frozen=True)
class RewardInputs:
    """Decoded rollout states and the map, batched over N rollouts (axis order: module doc).

    ``states`` (N, A, R, 5) float [x, y, yaw, speed, accel] in the ego frame at t (m, rad, m/s,
    m/s^2); ``valid`` (N, A, R) bool (padding slots all False); ``size`` (N, A, 2) [length,
    width]; ``num_controlled`` Nc = 1 + N_R; ``planner`` (N, Nc) int64 planner-pool id per
    controlled slot (-1 for padding); ``ref_route`` (N, Nc, Q, 2) with ``ref_route_mask``
    (N, Nc) bool; ``map_points``, ``map_left``, ``map_right`` (N, M, P, 2) centerlines and
    boundaries (boundaries equal the centerline where ``map_has_bounds`` (N, M) is False);
    ``map_mask`` (N, M) bool; ``map_lane_id`` (N, M) int64 (-1 padding; a lane's segments share
    its id, in order); ``map_light`` (N, M, R) int64 :class:`~maple.scene.types.LightState` per
    frame; ``dt`` (N,) float seconds between rollout frames; ``map_stop_sign`` (N, M) bool the
    segments whose lane ends at a stop sign (None: no stop signs known).
    """

    states: Tensor
    valid: Tensor
    size: Tensor
    num_controlled: int
    planner: Tensor
    ref_route: Tensor
    ref_route_mask: Tensor
    map_points: Tensor
    map_left: Tensor
    map_right: Tensor
    map_has_bounds: Tensor
    map_mask: Tensor
    map_lane_id: Tensor
    map_light: Tensor
    dt: Tensor
    map_stop_sign: Tensor | None = None

    def validate(self) -> RewardInputs:
        """Checks shapes, dtypes and padding; raises ``ValueError``. Returns self."""
        _check(self.states.dim() == 4 and self.states.shape[-1] == 5,
               f"states: shape {tuple(self.states.shape)}, expected (N, A, R, 5)")
        N, A, R, _ = self.states.shape
        nc = self.num_controlled
        _check(1 <= nc <= A, f"num_controlled {nc} not in 1..{A}")
        _check(R >= 2, f"rollout needs R >= 2 frames, got {R}")
        Q = self.ref_route.shape[2] if self.ref_route.dim() == 4 else -1
        M, P = self.map_points.shape[1:3] if self.map_points.dim() == 4 else (-1, -1)
        expect = {
            "valid": (N, A, R), "size": (N, A, 2), "planner": (N, nc),
            "ref_route": (N, nc, Q, 2), "ref_route_mask": (N, nc), "map_points": (N, M, P, 2),
            "map_left": (N, M, P, 2), "map_right": (N, M, P, 2), "map_has_bounds": (N, M),
            "map_mask": (N, M), "map_lane_id": (N, M), "map_light": (N, M, R), "dt": (N,),
        }
        for name, shape in expect.items():
            got = tuple(getattr(self, name).shape)
            _check(got == shape, f"{name}: shape {got}, expected {shape}")
        _check(Q >= 2 and P >= 2, "ref_route and map segments need at least 2 points")
        for name in ("valid", "ref_route_mask", "map_has_bounds", "map_mask"):
            _check(getattr(self, name).dtype == torch.bool, f"{name}: dtype must be bool")
        for name in ("planner", "map_lane_id", "map_light"):
            _check(getattr(self, name).dtype == torch.int64, f"{name}: dtype must be int64")
        for name in ("states", "size", "ref_route", "map_points", "map_left", "map_right", "dt"):
            _check(getattr(self, name).is_floating_point(), f"{name}: dtype must be float")
        _check(bool((self.dt > 0).all()), "dt: must be positive")
        if self.map_stop_sign is not None:
            _check(tuple(self.map_stop_sign.shape) == (N, M)
                   and self.map_stop_sign.dtype == torch.bool,
                   "map_stop_sign: expected (N, M) bool")
        _check(bool((self.map_lane_id[~self.map_mask] == -1).all()), "map padding lane id != -1")
        _check(bool((self.planner >= -1).all()), "planner: ids must be >= 0, or -1 for padding")
        return self


@dataclass
class RewardTerms:
    """Every reward term of N rollouts (axis order: module doc), values with their masks.

    Per agent and frame (N, A, R): ``collision`` bool, ``ttc`` seconds (``inf``: none within
    the horizon or invalid), mask ``valid``. Per controlled agent (N, Nc): ``min_ttc`` over frames
    1..T (``inf`` if none), ``vehicle`` (sum over steps), mask ``controlled``; ``planner`` ids.
    Per controlled agent and step d = 1..T (N, Nc, T): ``rc``, ``ttc_penalty`` (phi),
    ``no_progress`` (0/1), ``deviation`` ([0, 1]), ``prog_loss`` (L_prog), ``vehicle_step``,
    masks ``step_valid`` (agent valid at frame d) and ``route_valid`` (valid at d - 1 and d and a
    reference route). Per rollout (N,): ``steps_without_collision`` int64 l, ``global_`` G,
    ``vehicle_total`` (w_ego r^e + sum_j r^{a_j}), ``diversity`` D, ``planners_used`` int64 n,
    ``total`` R. Descriptor (N, Nc, 8) in [0, 1] with mask ``descriptor_valid``. Waiting and
    the ego's priced events: ``held`` (N, Nc, T) bool a leader or a stop line within the
    agent's stopping distance at frame d - 1 (its no-progress cost excused); ``ego_penalty``
    (N,) the ego's collision, red-light and stop-sign costs (inside ``vehicle[:, 0]``);
    ``ego_total`` (N,) = w_global G + w_vehicle w_ego r^e, the ego's own return (the GRPO
    advantage of its actions, ``StageConfig.rl_ego_advantage``).
    """

    collision: Tensor
    ttc: Tensor
    valid: Tensor
    min_ttc: Tensor
    controlled: Tensor
    planner: Tensor
    rc: Tensor
    ttc_penalty: Tensor
    no_progress: Tensor
    deviation: Tensor
    prog_loss: Tensor
    vehicle_step: Tensor
    step_valid: Tensor
    route_valid: Tensor
    vehicle: Tensor
    steps_without_collision: Tensor
    global_: Tensor
    vehicle_total: Tensor
    descriptor: Tensor
    descriptor_valid: Tensor
    diversity: Tensor
    planners_used: Tensor
    total: Tensor
    held: Tensor
    ego_penalty: Tensor
    ego_total: Tensor

    def validate(self) -> RewardTerms:
        """Checks every shape against ``collision`` and ``rc``; raises ``ValueError``."""
        N, A, R = self.collision.shape
        nc, T = self.rc.shape[1:]
        _check(T == R - 1, f"rc: {T} steps for {R} frames")
        shapes = {(N, A, R): ("collision", "ttc", "valid"),
                  (N, nc): ("min_ttc", "controlled", "planner", "vehicle"),
                  (N, nc, T): ("rc", "ttc_penalty", "no_progress", "deviation", "prog_loss",
                               "vehicle_step", "step_valid", "route_valid", "held"),
                  (N,): ("steps_without_collision", "global_", "vehicle_total", "diversity",
                         "planners_used", "total", "ego_penalty", "ego_total"),
                  (N, nc, len(DESCRIPTOR_NAMES)): ("descriptor", "descriptor_valid")}
        for shape, names in shapes.items():
            for name in names:
                got = tuple(getattr(self, name).shape)
                _check(got == shape, f"{name}: shape {got}, expected {shape}")
        for name in ("collision", "valid", "controlled", "step_valid", "route_valid",
                     "descriptor_valid"):
            _check(getattr(self, name).dtype == torch.bool, f"{name}: dtype must be bool")
        return self

    def as_metrics(self) -> dict[str, float]:
        """Batch means under stable slash-named keys (one host sync).

        ``rollout/collision_rate``: share of rollouts with a controlled agent in collision at
        some frame 1..T. ``rollout/min_ttc``: mean over valid controlled agents of their minimum
        TTC clipped to 3 s (so ``inf`` counts 3). ``descriptor/<name>``: mean over valid entries.
        """
        T = self.rc.shape[-1]
        f = self.global_.dtype
        ctrl = self.controlled.to(f)
        n_ctrl = ctrl.sum().clamp(min=1)
        step = self.route_valid.to(f)
        n_step = step.sum().clamp(min=1)
        out = {
            "reward/global": self.global_.mean(),
            "reward/vehicle": self.vehicle_total.mean(),
            "reward/diversity": self.diversity.mean(),
            "reward/total": self.total.mean(),
            "reward/rc": (self.rc * step).sum() / n_step,
            "reward/ttc_penalty": self.ttc_penalty.sum() / self.step_valid.sum().clamp(min=1),
            "reward/prog_loss": (self.prog_loss * step).sum() / n_step,
            "rollout/collision_rate": (self.steps_without_collision < T).to(f).mean(),
            "rollout/steps_without_collision": self.steps_without_collision.to(f).mean(),
            "rollout/min_ttc": (self.min_ttc.clamp(max=3.0) * ctrl).sum() / n_ctrl,
            "rollout/planners_used": self.planners_used.to(f).mean(),
            "reward/ego_total": self.ego_total.mean(),
            "reward/ego_penalty": self.ego_penalty.mean(),
            "rollout/held": (self.held & self.route_valid).to(f).sum() / n_step,
        }
        dv = self.descriptor_valid.to(f)
        for k, name in enumerate(DESCRIPTOR_NAMES):
            out[f"descriptor/{name}"] = ((self.descriptor[..., k] * dv[..., k]).sum()
                                         / dv[..., k].sum().clamp(min=1))
        values = torch.stack([v.detach().to(torch.float64) for v in out.values()]).tolist()
        return dict(zip(out.keys(), values, strict=True))


# ---------------------------------------------------------------------------------------------
# Collisions and TTC


def collision_pairs(states: Tensor, valid: Tensor, size: Tensor,
                    *, tol: float | None = None) -> Tensor:
    """Pairwise box overlap per frame, bool (N, R, A, A), symmetric, diagonal False.

    ``states`` (N, A, R, 5), ``valid`` (N, A, R), ``size`` (N, A, 2) [length, width]. Pairs with
    an agent invalid at that frame are False. Note the frame-major order (for event logging).
    """
    s = states.transpose(1, 2)  # (N, R, A, 5)
    return pairwise_overlap(s[..., :2], s[..., 2], size[:, None, :, 0], size[:, None, :, 1],
                            valid.transpose(1, 2), tol=tol)


def agent_collisions(states: Tensor, valid: Tensor, size: Tensor,
                     *, tol: float | None = None) -> Tensor:
    """Whether each agent overlaps any other valid agent at each frame, bool (N, A, R)."""
    return collision_pairs(states, valid, size, tol=tol).any(-1).transpose(1, 2)


def agent_ttc(states: Tensor, valid: Tensor, size: Tensor, *, horizon: float, step: float,
              tol: float | None = None) -> Tensor:
    """Each agent's TTC (seconds) against every other valid agent at each frame, (N, A, R).

    :func:`maple.geometry.min_ttc` on the frame's boxes with their signed speeds; ``inf`` where
    no pair overlaps within ``horizon`` and for invalid agents; 0 when overlapping now.
    """
    s = states.transpose(1, 2)  # (N, R, A, 5)
    v = valid.transpose(1, 2)
    ttc = min_ttc(s[..., :2], s[..., 2], s[..., 3], size[:, None, :, 0], size[:, None, :, 1],
                  v, horizon=horizon, dt=step, tol=tol)
    ttc = torch.where(v, ttc, torch.full_like(ttc, math.inf))
    return ttc.transpose(1, 2)


def agent_contacts(states: Tensor, valid: Tensor, size: Tensor, *, horizon: float,
                   step: float, tol: float | None = None) -> tuple[Tensor, Tensor]:
    """:func:`agent_collisions` and :func:`agent_ttc` in one pass over the agent pairs (the
    same values), (N, A, R) each."""
    s = states.transpose(1, 2)  # (N, R, A, 5)
    v = valid.transpose(1, 2)
    hit, ttc = pairwise_overlap_and_ttc(s[..., :2], s[..., 2], s[..., 3], size[:, None, :, 0],
                                        size[:, None, :, 1], v, horizon=horizon, dt=step,
                                        tol=tol)
    ttc = ttc.amin(-1) if ttc.shape[-1] else ttc.sum(-1)
    ttc = torch.where(v, ttc, torch.full_like(ttc, math.inf))
    return hit.any(-1).transpose(1, 2), ttc.transpose(1, 2)


def horizon_min(ttc: Tensor, valid: Tensor) -> Tensor:
    """Minimum over the rolled-out frames d = 1..T of ``ttc`` (..., R) where valid, (...)."""
    masked = torch.where(valid, ttc, torch.full_like(ttc, math.inf))
    return masked[..., 1:].amin(-1)


# ---------------------------------------------------------------------------------------------
# Global reward


def steps_without_collision(collision: Tensor, num_controlled: int) -> Tensor:
    """l: rollout steps completed before the first collision of a controlled agent, (N,) int64.

    A controlled agent (slot < Nc) in collision (with any valid agent) at frame d* in 1..T gives
    l = d* - 1 for the first such d*; T when none collides (frame 0 is not counted).
    """
    hit = collision[:, :num_controlled, 1:].any(1)  # (N, T)
    T = hit.shape[-1]
    first = hit.to(torch.uint8).argmax(-1)
    return torch.where(hit.any(-1), first, torch.full_like(first, T))


def global_reward(collision: Tensor, num_controlled: int, *, collision_penalty: float,
                  dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """G = l / T - collision_penalty * (number of (controlled agent, frame d in 1..T) pairs in
    collision), (N,) in float ``dtype``; and l (N,) int64 (Eq. global_reward).

    ``collision`` (N, A, R) bool from :func:`agent_collisions`.
    """
    steps = steps_without_collision(collision, num_controlled)
    T = collision.shape[-1] - 1
    count = collision[:, :num_controlled, 1:].sum((1, 2)).to(dtype)
    return steps.to(dtype) / T - collision_penalty * count, steps


# ---------------------------------------------------------------------------------------------
# Vehicle-specific reward


@dataclass
class VehicleSteps:
    """Per controlled agent and step d = 1..T, (N, Nc, T) each; see :func:`vehicle_steps`."""

    rc: Tensor
    ttc_penalty: Tensor
    no_progress: Tensor
    deviation: Tensor
    prog_loss: Tensor
    reward: Tensor
    step_valid: Tensor
    route_valid: Tensor
    held: Tensor


def held_steps(inputs: RewardInputs, cfg: RewardConfig) -> Tensor:
    """(N, Nc, T) bool: at frame d - 1 a reason to wait lies within the controlled agent's
    stopping distance ``v^2 / (2 wait_decel) + wait_margin`` ahead: another valid agent on its
    path (lateral offset below half the two widths + 0.5 m, ahead by more than half the two
    lengths and less than that plus the stopping distance), or the stop line of a lane whose
    light is red or yellow, or of a stop-sign lane (the end of the lane's last segment, the
    agent heading along it and within its half width + 0.5 m across)."""
    nc = inputs.num_controlled
    st = inputs.states[..., :-1, :]  # (N, A, T, 5): frames d - 1
    valid = inputs.valid[..., :-1]
    me = st[:, :nc]  # (N, Nc, T, 5)
    v = me[..., 3].clamp(min=0.0)
    reach = v * v / (2 * cfg.wait_decel) + cfg.wait_margin  # (N, Nc, T)
    c, s_ = torch.cos(me[..., 2]), torch.sin(me[..., 2])
    size = inputs.size.to(st.dtype)
    # leaders: every agent j in every controlled agent i's frame (N, Nc, A, T)
    rel = st[:, None, :, :, :2] - me[:, :, None, :, :2]
    lon = rel[..., 0] * c[:, :, None] + rel[..., 1] * s_[:, :, None]
    lat = rel[..., 1] * c[:, :, None] - rel[..., 0] * s_[:, :, None]
    half_l = (size[:, :nc, None, 0] + size[:, None, :, 0])[..., None] / 2
    half_w = (size[:, :nc, None, 1] + size[:, None, :, 1])[..., None] / 2
    A = st.shape[1]
    other = ~torch.eye(nc, A, dtype=torch.bool, device=st.device)[None, :, :, None]
    lead = (valid[:, None] & other & (lat.abs() < half_w + 0.5) & (lon > half_l)
            & (lon < half_l + reach[:, :, None])).any(2)
    # stop lines ahead: red / yellow lights and stop signs (N, M) per frame
    from maple.scene.types import LightState

    ends = desc.lane_ends(inputs.map_points, inputs.map_mask, inputs.map_lane_id,
                          joint_tol=cfg.joint_tol)
    light = inputs.map_light[..., :-1]  # (N, M, T)
    stop = (light == int(LightState.RED)) | (light == int(LightState.YELLOW))
    if inputs.map_stop_sign is not None:
        stop = stop | inputs.map_stop_sign[..., None]
    stop = stop & ends.is_last[..., None]  # (N, M, T)
    end = inputs.map_points[..., -1, :]  # (N, M, 2)
    dirn = inputs.map_points[..., -1, :] - inputs.map_points[..., -2, :]
    dirn = dirn / dirn.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    hl, hr = desc.half_widths(inputs.map_points, inputs.map_left, inputs.map_right,
                              inputs.map_has_bounds, no_bounds=cfg.no_bounds_half_width)
    half = torch.maximum(hl[..., -1], hr[..., -1])  # (N, M)
    d = end[:, None, None] - me[..., None, :2]  # (N, Nc, T, M, 2)
    ahead = (d * dirn[:, None, None]).sum(-1) - size[:, :nc, None, None, 0] / 2
    across = (d[..., 0] * dirn[:, None, None, :, 1] - d[..., 1] * dirn[:, None, None, :, 0])
    aligned = (c[..., None] * dirn[:, None, None, :, 0]
               + s_[..., None] * dirn[:, None, None, :, 1]) > 0.5
    line = (stop.transpose(1, 2)[:, None] & aligned & (across.abs() < half[:, None, None] + 0.5)
            & (ahead > -0.5) & (ahead < reach[..., None])).any(-1)
    return (lead | line) & valid[:, :nc]


def vehicle_steps(inputs: RewardInputs, ttc: Tensor, cfg: RewardConfig) -> VehicleSteps:
    """The per-step terms of Eq. agent_reward for every controlled agent.

    With arc length s_d and lateral offset e_d of the agent's position at frame d projected on
    its reference route (length L), for step d = 1..T:

    - ``rc`` = (s_d - s_{d-1}) / rc_norm (negative when moving backwards along the route);
    - ``ttc_penalty`` phi = max(0, ttc_max - TTC_d) (0 for TTC ``inf``);
    - ``no_progress`` = 1 if s_d - s_{d-1} < min_progress while L - s_{d-1} > route_end_margin
      (and, with ``excuse_waiting``, no leader or stop line is within stopping distance:
      :func:`held_steps`);
    - ``deviation`` = clip((|e_d| - dev_free) / dev_scale, 0, 1);
    - ``prog_loss`` L_prog = no_progress_cost * no_progress + deviation_cost * deviation;
    - ``reward`` = rc_weight * rc - ttc_weight * phi - prog_weight * L_prog.

    phi needs the agent valid at frame d (``step_valid``); the route terms also need it valid at
    d - 1 and a reference route (``route_valid``). Everything is 0 outside its mask.
    ``ttc`` is the (N, A, R) result of :func:`agent_ttc`.
    """
    nc = inputs.num_controlled
    pos = inputs.states[:, :nc, :, :2]  # (N, Nc, R, 2)
    valid = inputs.valid[:, :nc]  # (N, Nc, R)
    proj = project_to_polyline(pos, inputs.ref_route[:, :, None])  # (N, Nc, R)
    length = polyline_lengths(inputs.ref_route)[..., -1:]  # (N, Nc, 1)
    route_valid = valid[..., 1:] & valid[..., :-1] & inputs.ref_route_mask[..., None]
    step_valid = valid[..., 1:]
    zero = torch.zeros_like(proj.arc_length[..., 1:])
    inc = proj.arc_length[..., 1:] - proj.arc_length[..., :-1]  # (N, Nc, T)
    rc = torch.where(route_valid, inc / cfg.rc_norm, zero)
    phi = (cfg.ttc_max - ttc[:, :nc, 1:]).clamp(min=0.0)
    phi = torch.where(step_valid, phi, zero)
    wants_move = (length - proj.arc_length[..., :-1]) > cfg.route_end_margin
    held = held_steps(inputs, cfg) if cfg.excuse_waiting else torch.zeros_like(route_valid)
    wants_move = wants_move & ~held
    no_progress = (route_valid & wants_move & (inc < cfg.min_progress)).to(zero.dtype)
    dev = ((proj.lateral[..., 1:].abs() - cfg.dev_free) / cfg.dev_scale).clamp(0.0, 1.0)
    dev = torch.where(route_valid, dev, zero)
    prog = cfg.no_progress_cost * no_progress + cfg.deviation_cost * dev
    reward = cfg.rc_weight * rc - cfg.ttc_weight * phi - cfg.prog_weight * prog
    return VehicleSteps(rc, phi, no_progress, dev, prog, reward, step_valid, route_valid, held)


# ---------------------------------------------------------------------------------------------
# Behavior descriptor and diversity


def behavior_descriptor(inputs: RewardInputs, ttc: Tensor,
                        cfg: RewardConfig) -> tuple[Tensor, Tensor]:
    """Gamma per controlled agent over frames d = 0..T, (N, Nc, 8) in [0, 1], and its mask.

    Components (order of :data:`DESCRIPTOR_NAMES`; raw definitions in :mod:`maple.descriptors`):

    0. ``mean_accel``: mean of (v_d - v_{d-1}) / dt over valid steps, mapped linearly from
       [accel_min, accel_max] to [0, 1] and clipped.
    1. ``mean_abs_jerk``: mean |a_d - a_{d-1}| / dt over valid step pairs, / jerk_max, clipped.
    2. ``min_ttc``: minimum TTC over valid frames 0..T, clipped to ttc_clip (inf too), / ttc_clip.
    3. ``lane_center_error``: mean over valid frames of min(distance to the nearest valid
       centerline, center_error_max), / center_error_max.
    4. ``lane_change_time``: d / T for the first frame d at which the agent is more than
       lane_change_offset from the lane (id) it was nearest to at d = 0 (not counting frames
       beyond that lane's ends); 1.0 when it never leaves it.
    5. ``drivable_compliance``: share of valid frames inside some segment's lane area (distance
       to its centerline at most the half width on that side from the boundaries, or
       no_bounds_half_width without boundaries).
    6. ``direction_compliance``: share of moving frames (|speed| > moving_speed) whose direction
       of travel is within direction_tolerance of the nearest centerline's heading (1 if none).
    7. ``light_compliance``: 1 - share of valid steps in which the agent crosses a lane's stop
       line (end of its last segment) while that segment's light is RED at frame d.

    A component's mask is False when the agent has nothing to measure it on (no valid step for
    acceleration or lights, fewer than three consecutive valid frames for jerk, no valid frame
    for TTC, centering or drivable area, no start lane within lane_change_offset for lane
    changes, no moving frame for direction); the value is then neutral (0 m/s^2 normalised, 0, 1,
    0, 1, 1, 1, 1 in component order) and :func:`diversity_reward` ignores it. Note that (2)
    includes frame 0, unlike ``RewardTerms.min_ttc`` (frames 1..T).
    """
    nc = inputs.num_controlled
    s = inputs.states[:, :nc]  # (N, Nc, R, 5)
    valid = inputs.valid[:, :nc]
    speed, dt, f = s[..., 3], inputs.dt.to(s.dtype), s.dtype
    proj = desc.project_to_map(s[..., :2], inputs.map_points, inputs.map_mask)
    ends = desc.lane_ends(inputs.map_points, inputs.map_mask, inputs.map_lane_id,
                          joint_tol=cfg.joint_tol)
    hl, hr = desc.half_widths(inputs.map_points, inputs.map_left, inputs.map_right,
                              inputs.map_has_bounds, no_bounds=cfg.no_bounds_half_width)
    T = valid.shape[-1] - 1

    acc, acc_ok = desc.mean_acceleration(speed, valid, dt)
    jerk, jerk_ok = desc.mean_abs_jerk(speed, valid, dt)
    low_ttc, ttc_ok = desc.horizon_min_ttc(ttc[:, :nc], valid)
    center, center_ok = desc.lane_centering_error(proj, valid, clip=cfg.center_error_max)
    change, change_ok = desc.lane_change_frame(proj, valid, inputs.map_lane_id, ends,
                                               offset=cfg.lane_change_offset)
    drivable, drivable_ok = desc.drivable_fraction(proj, valid, hl, hr)
    direction, direction_ok = desc.direction_fraction(
        proj, valid, s[..., 2], speed, moving_speed=cfg.moving_speed,
        tolerance=cfg.direction_tolerance)
    ran, step_ok = desc.red_light_crossings(s[..., :2], valid, inputs.map_points,
                                            inputs.map_light, ends, hl, hr)
    light, light_ok = desc.light_compliance(ran, step_ok, dtype=f)

    values = [
        ((acc - cfg.accel_min) / (cfg.accel_max - cfg.accel_min)).clamp(0.0, 1.0),
        (jerk / cfg.jerk_max).clamp(0.0, 1.0),
        low_ttc.clamp(max=cfg.ttc_clip) / cfg.ttc_clip,
        center / cfg.center_error_max,
        change.clamp(max=T).to(f) / T,
        drivable, direction, light,
    ]
    masks = [acc_ok, jerk_ok, ttc_ok, center_ok, change_ok, drivable_ok, direction_ok, light_ok]
    return torch.stack([v.to(f) for v in values], -1), torch.stack(masks, -1)


def diversity_reward(descriptor: Tensor, descriptor_valid: Tensor, planner: Tensor,
                     controlled: Tensor, *, norm: Literal["used", "pool"],
                     pool_size: int) -> tuple[Tensor, Tensor]:
    """D (Eq. div_reward), (N,), and the number n of planners in use, (N,) int64.

    ``descriptor`` (N, Nc, K) with ``descriptor_valid`` (N, Nc, K); ``planner`` (N, Nc) ids;
    ``controlled`` (N, Nc) whether the slot holds a valid agent. The planners in use are the ids
    >= 0 of valid controlled agents (the ego's planner included, P = P^e u P^pi(a_j)). A
    planner's descriptor is the mean Gamma of the agents it drives, per component over the
    agents where that component is valid. D = (sum over ordered pairs of distinct planners in
    use of the L1 distance of their descriptors, over components valid for both) / Z, with
    Z = n(n - 1) for ``norm="used"`` and Z = N_R(N_R - 1), N_R = ``pool_size``, for "pool"
    (as the paper writes it); D = 0 when n < 2.

    Why "used" is the default: the paper's N_R(N_R - 1) equals the number of ordered pairs only
    when N_R planners are in use. A rollout whose agents happen to use fewer planners would get
    a smaller D for the same behaviours, so the reward would mostly track how many planners a
    scene's reactive agents drew; n(n - 1) keeps D the mean pairwise distance.

    Computed without planner one-hots: with S[i, j] = "agents i and j have the same planner"
    and c_i = sum_j S[i, j], planner pair (p, p') corresponds to c_p c_p' agent pairs, so the sum
    is over agent pairs with different planners weighted by 1 / (c_i c_j), and n = sum_i 1 / c_i.
    """
    ok = controlled & (planner >= 0)  # (N, Nc)
    same = (planner[:, :, None] == planner[:, None, :]) & ok[:, :, None] & ok[:, None, :]
    f = descriptor.dtype
    same_f = same.to(f)
    gv = descriptor_valid & ok[..., None]
    num = torch.einsum("nij,njk->nik", same_f, torch.where(gv, descriptor, 0.0))
    cnt = torch.einsum("nij,njk->nik", same_f, gv.to(f))  # (N, Nc, K)
    mean = num / cnt.clamp(min=1.0)  # planner descriptor, seen from each of its agents
    has = cnt > 0
    l1 = ((mean[:, :, None] - mean[:, None, :]).abs()
          * (has[:, :, None] & has[:, None, :]).to(f)).sum(-1)  # (N, Nc, Nc)
    agents = same_f.sum(-1)  # (N, Nc): c_i, 0 for slots not in use
    inv = torch.where(ok, 1.0 / agents.clamp(min=1.0), torch.zeros_like(agents))
    distinct = (ok[:, :, None] & ok[:, None, :] & ~same).to(f)
    total = (distinct * l1 * inv[:, :, None] * inv[:, None, :]).sum((1, 2))
    used = inv.sum(-1).round()
    if norm == "used":
        z = used * (used - 1)
    else:
        z = torch.full_like(used, float(pool_size * (pool_size - 1)))
    d = torch.where(used >= 2, total / z.clamp(min=1.0), torch.zeros_like(total))
    return d, used.to(torch.int64)


# ---------------------------------------------------------------------------------------------
# Total return


def total_return(global_: Tensor, diversity: Tensor, vehicle: Tensor,
                 cfg: RewardConfig) -> tuple[Tensor, Tensor]:
    """R = w_global G + w_diversity D + w_vehicle (w_ego r^e + sum_j r^{a_j}) (Eq. total_return),
    (N,); and the bracket (N,). ``vehicle`` (N, Nc) summed per agent, ego in slot 0."""
    bracket = cfg.w_ego * vehicle[:, 0] + vehicle[:, 1:].sum(-1)
    return (cfg.w_global * global_ + cfg.w_diversity * diversity
            + cfg.w_vehicle * bracket), bracket


def ego_penalty(inputs: RewardInputs, collision: Tensor, cfg: RewardConfig) -> Tensor:
    """(N,) what the ego's rollout costs for Bench2Drive's priced events (frames 1..T):
    ``ego_collision_cost`` once when it collides (at fault, ``ego_collision_at_fault``),
    ``red_light_cost`` per red-light crossing
    (:func:`maple.descriptors.red_light_crossings`), ``stop_sign_cost`` per stop-sign line
    crossed without having come below ``stopped_speed`` in the frames before the crossing."""
    f = inputs.states.dtype
    hit = collision[:, 0, 1:]  # (N, T)
    if cfg.ego_collision_at_fault and cfg.ego_collision_cost and bool(hit.any()):
        pairs = collision_pairs(inputs.states, inputs.valid, inputs.size.to(f),
                                tol=cfg.collision_tol)[:, 1:, 0]  # (N, T, A): the ego's
        st = inputs.states[:, :, 1:]  # (N, A, T, 5)
        ego = st[:, 0]  # (N, T, 5)
        rel = st[..., :2] - ego[:, None, :, :2]  # (N, A, T, 2)
        lon = rel[..., 0] * torch.cos(ego[None, ..., 2].transpose(0, 1)) + \
            rel[..., 1] * torch.sin(ego[None, ..., 2].transpose(0, 1))
        behind = lon.transpose(1, 2) < -inputs.size[:, None, :1, 0].to(f) / 4  # (N, T, A)
        hit = (pairs & ~behind).any(-1)
    out = cfg.ego_collision_cost * hit.any(-1).to(f)
    if cfg.red_light_cost == 0 and (cfg.stop_sign_cost == 0 or inputs.map_stop_sign is None):
        return out
    ego = inputs.states[:, :1]  # (N, 1, R, 5)
    valid = inputs.valid[:, :1]
    ends = desc.lane_ends(inputs.map_points, inputs.map_mask, inputs.map_lane_id,
                          joint_tol=cfg.joint_tol)
    hl, hr = desc.half_widths(inputs.map_points, inputs.map_left, inputs.map_right,
                              inputs.map_has_bounds, no_bounds=cfg.no_bounds_half_width)
    if cfg.red_light_cost:
        ran, _ = desc.red_light_crossings(ego[..., :2], valid, inputs.map_points,
                                          inputs.map_light, ends, hl, hr)
        out = out + cfg.red_light_cost * ran[:, 0].sum(-1).to(f)
    if cfg.stop_sign_cost and inputs.map_stop_sign is not None:
        from maple.scene.types import LightState

        sign = torch.where(inputs.map_stop_sign[..., None],
                           torch.full_like(inputs.map_light, int(LightState.RED)),
                           torch.zeros_like(inputs.map_light))
        cross, _ = desc.red_light_crossings(ego[..., :2], valid, inputs.map_points, sign, ends,
                                            hl, hr)  # (N, 1, T): crossing a stop-sign line
        slow = ego[:, 0, :, 3] < cfg.stopped_speed  # (N, R)
        stopped_before = torch.cummax(slow.to(torch.int64), -1).values[:, :-1].bool()  # (N, T)
        out = out + cfg.stop_sign_cost * (cross[:, 0] & ~stopped_before).sum(-1).to(f)
    return out


def compute_rewards(inputs: RewardInputs, cfg: RewardConfig = RewardConfig()) -> RewardTerms:
    """Every reward term of a batch of rollouts (see :class:`RewardTerms`)."""
    nc = inputs.num_controlled
    states, valid, size = inputs.states, inputs.valid, inputs.size.to(inputs.states.dtype)
    collision, ttc = agent_contacts(states, valid, size, horizon=cfg.ttc_horizon,
                                    step=cfg.ttc_step, tol=cfg.collision_tol)
    global_, steps = global_reward(collision, nc, collision_penalty=cfg.collision_penalty,
                                   dtype=states.dtype)
    veh = vehicle_steps(inputs, ttc, cfg)
    vehicle = veh.reward.sum(-1)  # (N, Nc)
    penalty = ego_penalty(inputs, collision, cfg)
    vehicle = torch.cat([vehicle[:, :1] - penalty[:, None], vehicle[:, 1:]], 1)
    held = veh.held
    controlled = valid[:, :nc].any(-1)
    descriptor, descriptor_valid = behavior_descriptor(inputs, ttc, cfg)
    diversity, used = diversity_reward(descriptor, descriptor_valid, inputs.planner, controlled,
                                       norm=cfg.diversity_norm, pool_size=cfg.planner_pool_size)
    total, bracket = total_return(global_, diversity, vehicle, cfg)
    return RewardTerms(
        collision=collision, ttc=ttc, valid=valid, min_ttc=horizon_min(ttc[:, :nc], valid[:, :nc]),
        controlled=controlled, planner=inputs.planner, rc=veh.rc, ttc_penalty=veh.ttc_penalty,
        no_progress=veh.no_progress, deviation=veh.deviation, prog_loss=veh.prog_loss,
        vehicle_step=veh.reward, step_valid=veh.step_valid, route_valid=veh.route_valid,
        vehicle=vehicle, steps_without_collision=steps, global_=global_, vehicle_total=bracket,
        descriptor=descriptor, descriptor_valid=descriptor_valid, diversity=diversity,
        planners_used=used, total=total, held=held, ego_penalty=penalty,
        ego_total=cfg.w_global * global_ + cfg.w_vehicle * cfg.w_ego * vehicle[:, 0],
    )


__all__ = [
    "DESCRIPTOR_NAMES", "RewardConfig", "RewardInputs", "RewardTerms", "VehicleSteps",
    "agent_collisions", "agent_contacts", "agent_ttc", "behavior_descriptor", "collision_pairs",
    "compute_rewards", "diversity_reward", "ego_penalty", "global_reward", "held_steps",
    "horizon_min",
    "steps_without_collision", "total_return", "vehicle_steps",
]
