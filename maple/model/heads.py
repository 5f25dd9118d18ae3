"""Task heads on backbone outputs: detection, vectorised map, traffic state, background motion,
future state (DYN / MS / TS), the RL planner selector and the ego mode scorer.

Positions are predicted in units of ``pos_scale`` metres and returned in metres.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from maple.model.encoder import mlp
from maple.scene.types import AgentType, LightState, TrafficStatus

NUM_TYPES = max(int(t) for t in AgentType) + 1
NUM_TS = max(int(s) for s in TrafficStatus) + 1
NUM_LIGHT = max(int(s) for s in LightState) + 1


class DetectionHead(nn.Module):
    """Detection queries (B, Dq, D) -> class logits (B, Dq, NUM_TYPES) and boxes (B, Dq, 7)
    ``[x, y, cos, sin, length, width, speed]`` in the current frame's ego frame (metres, m/s)."""

    def __init__(self, d: int, pos_scale: float):
        super().__init__()
        self.net = mlp(d, d, NUM_TYPES + 7, layers=3)
        self.scale = pos_scale

    def forward(self, q: Tensor) -> tuple[Tensor, Tensor]:
        y = self.net(q)
        logits, b = y[..., :NUM_TYPES], y[..., NUM_TYPES:]
        box = torch.cat([b[..., :2] * self.scale, b[..., 2:4], b[..., 4:6].exp() * 2.0,
                         b[..., 6:7] * 10.0], -1)
        return logits, box


class MapHead(nn.Module):
    """Map queries (B, Mq, D) -> lane logits (B, Mq) and centerline points (B, Mq, P, 2)."""

    def __init__(self, d: int, points: int, pos_scale: float):
        super().__init__()
        self.P, self.scale = points, pos_scale
        self.net = mlp(d, d, 1 + 2 * points, layers=3)

    def forward(self, q: Tensor) -> tuple[Tensor, Tensor]:
        y = self.net(q)
        return y[..., 0], y[..., 1:].unflatten(-1, (self.P, 2)) * self.scale


class TrafficHead(nn.Module):
    """Map-token outputs (B, M, D) -> light-state logits (B, M, NUM_LIGHT) of each lane."""

    def __init__(self, d: int):
        super().__init__()
        self.net = mlp(d, d, NUM_LIGHT)

    def forward(self, m: Tensor) -> Tensor:
        return self.net(m)


class MotionHead(nn.Module):
    """Agent tokens (..., D) -> K trajectories (..., K, W, 2) in each agent's frame and mode
    logits (..., K)."""

    def __init__(self, d: int, modes: int, waypoints: int, step_scale: float = 4.0):
        super().__init__()
        self.K, self.W, self.s = modes, waypoints, step_scale
        self.net = mlp(d, d, modes * (1 + 2 * waypoints), layers=3)

    def forward(self, z: Tensor) -> tuple[Tensor, Tensor]:
        y = self.net(z).unflatten(-1, (self.K, 1 + 2 * self.W))
        off = y[..., 1:].unflatten(-1, (self.W, 2)) * self.s
        return off.cumsum(-2), y[..., 0]


class StateHead(nn.Module):
    """Future-state head: agent tokens (B, A, D) -> DYN (B, A, 6) (metres, unit heading, m/s,
    m/s^2), MS logits (B, A, M + 1) (a pointer over the map tokens plus "none") and TS logits
    (B, A, NUM_TS)."""

    def __init__(self, d: int, scales: tuple[float, float, float]):
        super().__init__()
        self.net = mlp(d, d, 6 + NUM_TS + 1, layers=3)
        self.q = nn.Linear(d, d)
        self.k = nn.Linear(d, d)
        self.register_buffer("dyn_scale", torch.tensor(
            [scales[0], scales[0], 1.0, 1.0, scales[1], scales[2]]), persistent=False)

    def map_keys(self, map_tokens: Tensor) -> Tensor:
        """The pointer's keys of the map tokens (B, M, D); constant during a rollout."""
        return self.k(map_tokens)

    def forward(self, z: Tensor, map_tokens: Tensor, map_mask: Tensor,
                keys: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """``keys``: :meth:`map_keys` of ``map_tokens`` when the caller has them."""
        y = self.net(z)
        dyn = y[..., :6] * self.dyn_scale
        ts = y[..., 6:6 + NUM_TS]
        none = y[..., -1:]
        keys = self.k(map_tokens) if keys is None else keys
        ptr = torch.matmul(self.q(z), keys.transpose(-1, -2)) / math.sqrt(z.shape[-1])
        ptr = ptr.masked_fill(~map_mask[:, None, :], -1e4)
        return dyn, torch.cat([ptr, none], -1), ts


class SelectorHead(nn.Module):
    """RL planner selector: reactive-agent tokens (..., D) -> logits over the N_P planners."""

    def __init__(self, d: int, n_planners: int):
        super().__init__()
        self.net = mlp(d, d, n_planners)

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)


class ModeScorer(nn.Module):
    """Ego mode scorer: ego token (..., D) -> logits over the ego planner's modes (trained in
    RL from the reward; picks the ego's mode at inference when asked)."""

    def __init__(self, d: int, modes: int):
        super().__init__()
        self.net = mlp(d, d, modes)

    def forward(self, z: Tensor) -> Tensor:
        return self.net(z)
