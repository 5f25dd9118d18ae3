"""Loss weights and options: the one place where every default weight of the losses lives.

Sources of the values: the paper (maple-paper.tex, appendix "Losses") fixes lambda_tra =
lambda_state = 1.0 and defers the other pretraining weights to VAD (Jiang et al. 2023,
``VAD_base_e2e.py``) and the planning weights to ORION (Fu et al. 2025) and VAD. VAD has no
outer per-task weight: the scale sits in its per-head ``loss_weight`` values, reproduced here as
``det_*``, ``map_*`` and ``mot_*``, so the outer lambdas of VAD-style tasks are 1.0. Values the
paper does not give (lambda_dyn, lambda_ms, lambda_ts, SFT weights) are 1.0, as Eq. fse_loss and
Eq. sft_loss are written with unit weights unless stated.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal


@dataclass(frozen=True)
class LossConfig:
    """Weights and options of every loss term (pretraining, SFT planning, GRPO)."""

    # --- Eq. pretrain_loss: outer task weights ------------------------------------------
    lambda_det: float = 1.0
    """Outer weight of L_det (VAD: 1.0; its scale is in det_cls_weight / det_reg_weight)."""
    lambda_tra: float = 1.0
    """Outer weight of L_tra, traffic-state focal loss (paper: 1.0)."""
    lambda_mot: float = 1.0
    """Outer weight of L_mot (VAD: 1.0; its scale is in mot_cls_weight / mot_reg_weight)."""
    lambda_state: float = 1.0
    """Outer weight of L_state, future state prediction (paper: 1.0)."""
    lambda_map: float = 1.0
    """Outer weight of L_map (VAD: 1.0; its scale is in map_cls_weight / map_reg_weight)."""

    # --- detection (VAD loss_cls / loss_bbox, also its matching cost weights) -------------
    det_cls_weight: float = 2.0
    """Detection focal classification weight, loss and matching cost (VAD loss_cls: 2.0)."""
    det_reg_weight: float = 0.25
    """Detection L1 box weight, loss and matching cost (VAD loss_bbox: 0.25)."""

    # --- vectorized map (VAD loss_map_cls / loss_map_pts) --------------------------------
    map_cls_weight: float = 0.8
    """Map focal classification weight, loss and matching cost (VAD loss_map_cls: 0.8)."""
    map_reg_weight: float = 1.0
    """Map L1 point weight, loss and matching cost (VAD loss_map_pts: 1.0)."""

    # --- motion prediction (VAD loss_traj_cls / loss_traj) -------------------------------
    mot_cls_weight: float = 0.2
    """Motion mode classification (focal) weight (VAD loss_traj_cls: 0.2)."""
    mot_reg_weight: float = 0.2
    """Motion L1 weight on the winning mode's waypoints (VAD loss_traj: 0.2)."""

    # --- focal loss ----------------------------------------------------------------------
    focal_alpha: float = 0.25
    """Sigmoid focal alpha, weight of positives (RetinaNet / VAD: 0.25); softmax focal: unused."""
    focal_gamma: float = 2.0
    """Focal gamma, sigmoid and softmax (RetinaNet / VAD: 2.0)."""

    # --- Eq. fse_loss: future state prediction -------------------------------------------
    lambda_dyn: float = 1.0
    """Weight of the L1 loss on the DYN token (not given in the paper: 1.0)."""
    lambda_ms: float = 1.0
    """Weight of the map-segment CE (not given in the paper: 1.0)."""
    lambda_ts: float = 1.0
    """Weight of the traffic-status CE (not given in the paper: 1.0)."""

    # --- Eq. plan_loss: planning (ORION weights, VAD constraint forms) --------------------
    lambda_vae: float = 1.0
    """Weight of KL(q || p) of the planner latent (ORION: 1.0)."""
    lambda_mse: float = 0.25
    """Weight of the waypoint regression (ORION L1/MSE: 0.25)."""
    plan_reg: Literal["mse", "l1"] = "mse"
    """Waypoint regression: 'mse' (squared L2 per waypoint, the paper's formula) or 'l1' (ORION)."""
    lambda_col: float = 1.0
    """Weight of the agent-collision hinge (ORION / VAD: 1.0)."""
    lambda_bd: float = 0.1
    """Weight of the road-boundary loss (ORION: 0.1)."""
    col_lat_thresh: float = 1.5
    """Collision hinge: lateral half-width (m) inside which an agent counts (VAD: 1.5)."""
    col_lon_thresh: float = 3.0
    """Collision hinge: longitudinal margin (m) of the hinge (VAD: 3.0)."""
    bd_dist_thresh: float = 1.0
    """Boundary loss: waypoints within this distance (m) of a boundary pay thresh - d (VAD: 1.0)."""

    # --- Eq. sft_loss ---------------------------------------------------------------------
    sft_bg_motion_weight: float = 1.0
    """Weight of the background-agent motion loss in SFT (Eq. sft_loss: 1.0)."""
    sft_prior_plan_weight: float = 1.0
    """SFT: weight of the regression term (lambda_mse x L_mse) of the plans decoded from the
    planners' prior means, the latents the greedy policy drives with in closed loop. Not in
    the paper: the VAE's decoder is trained on posterior latents, which see the logged future,
    and a prior mean decoded after SFT alone was barely better than constant velocity (ADE
    1.55 vs 1.70 m, posterior 0.95 m). 0: off, the paper's form."""
    sft_ego_weight: float = 1.0
    """SFT: factor on the ego's planning terms (its plan and its prior-mean plan) against the
    reactive agents' (Eq. sft_loss sums them with weight 1: the ego is then 1 of 1 + N_R
    planned agents, though its plan is the only one driven)."""
    sft_scorer_weight: float = 1.0
    """SFT: cross-entropy of the ego mode scorer towards the ego mode whose decoded plan is
    closest to the logged future, at every supervised frame (not in the paper's Eq. sft_loss,
    which leaves the scorer to RL: without it RL starts from a scorer that ignores the
    navigation command; 0: off, the paper's form)."""
    sft_selector_weight: float = 1.0
    """SFT: cross-entropy of the planner selector towards each reactive agent's behaviour
    planner (:func:`maple.model.default_planner`); same reason, 0: off."""

    # --- Eq. grpo_loss -------------------------------------------------------------------
    scale_std: bool = False
    """GRPO: divide group advantages by the group std + std_eps (paper: False)."""
    std_eps: float = 1e-4
    """GRPO: epsilon added to the group std when scale_std is on."""
    clip_eps: float | None = None
    """GRPO: PPO ratio clip epsilon (0.2 when clipping); None is the paper's plain form."""
    kl_beta: float = 0.0
    """GRPO: weight of the k3 KL estimate to the frozen SFT policy (0: off)."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` on a negative weight, threshold or epsilon, or a bad choice."""
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float | int) and not isinstance(v, bool) and v < 0:
                raise ValueError(f"LossConfig.{f.name} must be >= 0, got {v}")
        if self.plan_reg not in ("mse", "l1"):
            raise ValueError(f"LossConfig.plan_reg must be 'mse' or 'l1', got {self.plan_reg!r}")
        if self.clip_eps is not None and not 0.0 < self.clip_eps < 1.0:
            raise ValueError(f"LossConfig.clip_eps must be in (0, 1) or None, got {self.clip_eps}")
        if not 0.0 <= self.focal_alpha <= 1.0:
            raise ValueError(f"LossConfig.focal_alpha must be in [0, 1], got {self.focal_alpha}")


DEFAULT_LOSS_CONFIG = LossConfig()
"""The default configuration (used when a loss is called without ``cfg``)."""
