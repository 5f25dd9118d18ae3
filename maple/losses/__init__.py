"""Losses: pretraining (detection, map, motion, traffic state, future state), planning, GRPO.

Plain torch functions over tensors. Each loss returns a dict of named terms with stable
slash-named keys: sub-terms ``"<task>/<term>"`` are unweighted, the total ``"<task>"`` is their
weighted sum with the weights of :class:`LossConfig` (the one place default weights live), and
diagnostics (counts, clip fraction) are detached. Padding never enters a mean; with nothing
valid a term is 0 with a gradient path, never NaN.
"""

from maple.losses.config import DEFAULT_LOSS_CONFIG, LossConfig
from maple.losses.focal import masked_mean, sigmoid_focal_loss, softmax_focal_loss
from maple.losses.grpo import group_advantages, grpo_loss
from maple.losses.planning import (
    boundary_loss,
    collision_hinge,
    gaussian_kl,
    motion_heading,
    planning_loss,
)
from maple.losses.pretrain import (
    PRETRAIN_TASKS,
    batched_hungarian_match,
    detection_loss,
    focal_class_cost,
    hungarian_match,
    map_loss,
    motion_loss,
    pretrain_objective,
    state_loss,
    traffic_state_loss,
)

__all__ = [
    "DEFAULT_LOSS_CONFIG", "PRETRAIN_TASKS", "LossConfig", "batched_hungarian_match",
    "boundary_loss", "collision_hinge", "detection_loss", "focal_class_cost", "gaussian_kl",
    "group_advantages", "grpo_loss", "hungarian_match", "map_loss", "masked_mean",
    "motion_heading", "motion_loss", "planning_loss", "pretrain_objective",
    "sigmoid_focal_loss", "softmax_focal_loss", "state_loss", "traffic_state_loss",
]
