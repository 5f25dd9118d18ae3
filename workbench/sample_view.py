"""A rollout trace sample as world-frame numpy arrays (:class:`SampleView`), read by the viser
app's views and by the Rerun logger."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from workbench.rerun.schema import STEP_TERMS


@dataclass
class SampleView:
    """One sample of a :class:`~maple.rollout.RolloutTrace` with all its G group members, as
    numpy arrays in the world frame. Axis order: G group members, R frames, A agent slots,
    Nc controlled slots, W waypoints, T = R - 1 steps.

    ``positions`` (G, R, A, 2) float64 and ``yaw`` (G, R, A) world; ``valid`` (G, R, A);
    ``mask`` (A,) slot in use; ``roles`` (A,) 0 ego / 1 reactive / 2 background; ``size``
    (A, 2) [length, width]; ``plans`` (G, R, Nc, W, 2) world; ``background`` (G, R, A, W, 2)
    the followed motion mode (world; meaningful for background slots); ``planner`` (G, Nc) pool
    ids (-1 padding); ``ttc`` (G, R, A) seconds (inf: none); ``collision`` (G, R, A);
    ``rewards`` per rollout term (G,) (:data:`~workbench.rerun.schema.REWARD_TERMS`, empty
    without rewards);
    ``vehicle`` (G, Nc); ``step_rewards`` term -> (G, Nc, T); ``step_valid`` (G, Nc, T).
    """

    scene_id: str
    sample: int
    agent_ids: list[str]
    planner_names: list[str]
    dt: float
    origin: np.ndarray
    heading: float
    positions: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    mask: np.ndarray
    roles: np.ndarray
    size: np.ndarray
    plans: np.ndarray
    background: np.ndarray
    planner: np.ndarray
    ttc: np.ndarray
    collision: np.ndarray
    rewards: dict[str, np.ndarray]
    vehicle: np.ndarray | None
    step_rewards: dict[str, np.ndarray]
    step_valid: np.ndarray | None

    @property
    def group_size(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def num_controlled(self) -> int:
        return int(self.planner.shape[1])


def _np(t: Any, rows: slice) -> np.ndarray:
    if torch.is_tensor(t):
        return t[rows].detach().to("cpu", torch.float64 if t.is_floating_point() else None
                                   ).numpy()
    return np.asarray(t)[rows]


def to_world(p: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Ego-frame points (..., 2) to the world: ``origin + R(heading) p``."""
    c, s = math.cos(heading), math.sin(heading)
    return np.stack([origin[0] + c * p[..., 0] - s * p[..., 1],
                     origin[1] + s * p[..., 0] + c * p[..., 1]], -1)


def sample_view(trace: Any, sample: int = 0) -> SampleView:
    """The arrays of sample ``sample`` of ``trace`` (all its group members) in the world frame."""
    B, G = trace.batch_size, trace.group_size
    if not 0 <= sample < B:
        raise ValueError(f"sample {sample} outside 0..{B - 1}")
    rows = slice(sample * G, sample * G + G)
    origin = _np(trace.origin, rows)[0]
    heading = float(_np(trace.yaw, rows)[0])
    states = _np(trace.states, rows)  # (G, A, R, 5)
    G_, A, R = states.shape[:3]
    nc = trace.num_controlled
    positions = to_world(states[..., :2], origin, heading).transpose(0, 2, 1, 3)
    yaw = (states[..., 2] + heading).transpose(0, 2, 1)
    plans = to_world(_np(trace.plans, rows), origin, heading).transpose(0, 2, 1, 3, 4)
    motion = _np(trace.motion, rows)  # (G, A, R, Km, W, 2)
    mode = _np(trace.motion_mode, rows).astype(np.int64)  # (G, A, R)
    followed = np.take_along_axis(motion, mode[..., None, None, None], axis=3)[:, :, :, 0]
    background = to_world(followed, origin, heading).transpose(0, 2, 1, 3, 4)
    roles = np.full(A, 2, dtype=np.int64)
    roles[0] = 0
    roles[1:nc] = 1
    rewards: dict[str, np.ndarray] = {}
    vehicle = step_valid = None
    step_rewards: dict[str, np.ndarray] = {}
    rt = trace.rewards
    if rt is not None:
        total = _np(rt.total, rows)
        rewards = {"global": _np(rt.global_, rows), "vehicle": _np(rt.vehicle_total, rows),
                   "diversity": _np(rt.diversity, rows), "total": total,
                   "advantage": total - total.mean()}
        vehicle = _np(rt.vehicle, rows)
        step_valid = _np(rt.step_valid, rows).astype(bool)
        step_rewards = {k: _np(getattr(rt, k), rows) for k in STEP_TERMS}
    return SampleView(
        scene_id=str(trace.scene_id[sample]), sample=sample,
        agent_ids=[str(a) for a in trace.agent_ids[sample]],
        planner_names=list(trace.planner_names), dt=float(_np(trace.dt, rows)[0]),
        origin=origin, heading=heading, positions=positions, yaw=yaw,
        valid=_np(trace.valid, rows).astype(bool).transpose(0, 2, 1),
        mask=_np(trace.agent_mask, rows).astype(bool)[0], roles=roles,
        size=_np(trace.size, rows)[0], plans=plans, background=background,
        planner=_np(trace.planner, rows).astype(np.int64),
        ttc=_np(trace.ttc, rows).transpose(0, 2, 1),
        collision=_np(trace.collision, rows).astype(bool).transpose(0, 2, 1),
        rewards=rewards, vehicle=vehicle, step_rewards=step_rewards, step_valid=step_valid)


__all__ = ["SampleView", "sample_view", "to_world"]
