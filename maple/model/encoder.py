"""Input encoders: BEV raster frames -> image tokens (CNN + Q-Former), map polylines -> map
segment tokens, scenario text -> text tokens, agent states -> track-query tokens.

Every encoder returns tokens ``(B, N, D)`` and a validity mask ``(B, N)``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from maple.data.config import SampleConfig
from maple.model.config import ModelConfig
from maple.model.text import tokenize, vocab_size
from maple.scene.types import AgentType, Behavior, LaneType, LightState


def mlp(d_in: int, d_hidden: int, d_out: int, layers: int = 2) -> nn.Sequential:
    """``layers`` linear layers with GELU between them."""
    mods: list[nn.Module] = []
    d = d_in
    for _ in range(layers - 1):
        mods += [nn.Linear(d, d_hidden), nn.GELU()]
        d = d_hidden
    mods.append(nn.Linear(d, d_out))
    return nn.Sequential(*mods)


class CrossAttentionBlock(nn.Module):
    """Queries attend to a memory (pre-norm cross-attention + MLP), as in a Q-Former layer."""

    def __init__(self, d: int, n_heads: int):
        super().__init__()
        self.norm_q = nn.LayerNorm(d)
        self.norm_m = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, n_heads, batch_first=True)
        self.norm_f = nn.LayerNorm(d)
        self.ff = mlp(d, 2 * d, d)

    def forward(self, q: Tensor, mem: Tensor, mem_mask: Tensor | None = None) -> Tensor:
        pad = None if mem_mask is None else ~mem_mask
        h, _ = self.attn(self.norm_q(q), self.norm_m(mem), self.norm_m(mem),
                         key_padding_mask=pad, need_weights=False)
        q = q + h
        return q + self.ff(self.norm_f(q))


class RasterEncoder(nn.Module):
    """BEV raster frames ``(B, H, C, n, n)`` uint8 -> image tokens ``(B, image_tokens, D)``.

    A strided CNN per frame gives a feature map; its cells (with learned cell and frame
    embeddings) are the memory that ``image_tokens`` learned queries cross-attend to."""

    def __init__(self, cfg: ModelConfig, data: SampleConfig):
        super().__init__()
        D = cfg.d_model
        layers: list[nn.Module] = []
        c = data.num_channels
        for w in cfg.raster_widths:
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1), nn.GELU()]
            c = w
        layers += [nn.Conv2d(c, D, 3, stride=2, padding=1)]
        self.cnn = nn.Sequential(*layers)
        side = data.raster_size
        for _ in range(len(cfg.raster_widths) + 1):
            side = (side + 1) // 2
        self.cells = side * side
        self.cell_emb = nn.Parameter(torch.zeros(self.cells, D))
        self.frame_emb = nn.Parameter(torch.zeros(data.history_frames, D))
        self.queries = nn.Parameter(torch.randn(cfg.image_tokens, D) * 0.02)
        self.qformer = nn.ModuleList([CrossAttentionBlock(D, max(1, D // 32)) for _ in range(2)])

    def forward(self, raster: Tensor) -> Tensor:
        B, H = raster.shape[:2]
        x = raster.flatten(0, 1).float()  # (B*H, C, n, n), values 0/1
        f = self.cnn(x)  # (B*H, D, s, s)
        f = f.flatten(2).transpose(1, 2)  # (B*H, cells, D)
        f = f + self.cell_emb
        f = f.view(B, H, self.cells, -1) + self.frame_emb[:H, None, :]
        mem = f.flatten(1, 2)  # (B, H*cells, D)
        q = self.queries.expand(B, -1, -1)
        for blk in self.qformer:
            q = blk(q, mem)
        return q  # (B, image_tokens, D)


class MapEncoder(nn.Module):
    """Lane segments ``(B, M, P, 2)`` (+ boundaries, flags, type, light, speed limit) -> tokens
    ``(B, M, D)``.

    A per-point MLP over [centerline, left, right, direction] (ego frame, scaled) is max-pooled
    over the points (PointNet / VectorNet style), then fused with the segment's flags."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        D = cfg.d_model
        self.scale = cfg.pos_scale
        self.point = mlp(8, D, D)
        self.type_emb = nn.Embedding(max(int(t) for t in LaneType) + 1, D)
        self.light_emb = (nn.Embedding(max(int(s) for s in LightState) + 1, D)
                          if cfg.light_input else None)
        self.speed_scale = cfg.speed_scale
        self.speed = nn.Linear(1, D) if cfg.speed_limit_input else None
        self.flags = nn.Linear(3, D)
        self.out = mlp(D, D, D)

    def forward(self, points: Tensor, left: Tensor, right: Tensor, mask: Tensor,
                flags: Tensor, lane_type: Tensor, light: Tensor,
                speed_limit: Tensor | None = None) -> Tensor:
        """``speed_limit`` (B, M) m/s: the lane's limit (used with
        ``ModelConfig.speed_limit_input``)."""
        d = torch.diff(points, dim=-2, append=points[..., -1:, :] * 2 - points[..., -2:-1, :])
        x = torch.cat([points, left, right, d], dim=-1) / self.scale  # (B, M, P, 8)
        h = self.point(x).amax(dim=-2)  # (B, M, D)
        h = h + self.type_emb(lane_type.clamp(min=0))
        if self.light_emb is not None:  # privileged (ModelConfig.light_input)
            h = h + self.light_emb(light.clamp(min=0))
        if self.speed is not None and speed_limit is not None:
            h = h + self.speed(speed_limit[..., None].to(h.dtype) / self.speed_scale)
        h = h + self.flags(flags.float())
        return self.out(h) * mask[..., None]


class TextEncoder(nn.Module):
    """Scenario descriptions (strings) -> word tokens ``(B, text_tokens, D)`` and mask."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.emb = nn.Embedding(vocab_size(cfg.text_hash_buckets), cfg.d_model)
        self.pos = nn.Parameter(torch.zeros(cfg.text_tokens, cfg.d_model))

    def forward(self, texts: list[str], device: torch.device) -> tuple[Tensor, Tensor]:
        ids, mask = tokenize(texts, self.cfg.text_tokens, self.cfg.text_hash_buckets)
        ids, mask = ids.to(device), mask.to(device)
        return self.emb(ids) + self.pos, mask


class AgentEncoder(nn.Module):
    """Track queries: each agent slot's token from its perceived state, history, type, size,
    role (ego / reactive / background) and, only with the privileged
    ``ModelConfig.behavior_input``, behaviour category; and the state embedding that
    feeds decoded states back into the rollout.

    DYN features are ``[x, y, cos, sin, speed, accel]`` in the ego frame at t, scaled by
    ``pos_scale``, ``speed_scale`` and ``accel_scale``."""

    def __init__(self, cfg: ModelConfig, data: SampleConfig):
        super().__init__()
        D = cfg.d_model
        self.cfg = cfg
        self.state = mlp(6, D, D)  # DYN -> D (shared by the query and the feedback)
        self.hist = mlp(data.history_frames * 7, D, D)
        self.type_emb = nn.Embedding(max(int(t) for t in AgentType) + 1, D)
        self.behavior_emb = (nn.Embedding(max(int(b) for b in Behavior) + 1, D)
                             if cfg.behavior_input else None)  # privileged
        self.role_emb = nn.Embedding(3, D)  # 0 ego, 1 reactive, 2 background
        self.size = nn.Linear(2, D)
        self.feedback = nn.Linear(D, D)
        self.stop = nn.Linear(1, D) if getattr(cfg, "ego_stop_memory", False) else None
        self.stop_scale = data.stop_memory_s
        self.register_buffer("dyn_scale", torch.tensor(
            [cfg.pos_scale, cfg.pos_scale, 1.0, 1.0, cfg.speed_scale, cfg.accel_scale]),
            persistent=False)

    def scale_dyn(self, dyn: Tensor) -> Tensor:
        return dyn / self.dyn_scale

    def static(self, types: Tensor, behavior: Tensor, size: Tensor, num_reactive: int) -> Tensor:
        """Per-slot constant embedding (type, size, role; the behaviour category only with the
        privileged ``ModelConfig.behavior_input``): ``(B, A, D)``."""
        A = types.shape[1]
        role = torch.full((A,), 2, dtype=torch.int64, device=types.device)
        role[0] = 0
        role[1:1 + num_reactive] = 1
        out = self.type_emb(types.clamp(min=0)) + self.size(size / 5.0) + self.role_emb(role)
        if self.behavior_emb is not None:
            out = out + self.behavior_emb(behavior.clamp(min=0))
        return out

    def queries(self, perceived: Tensor, history: Tensor, history_valid: Tensor,
                static: Tensor, since_stop: Tensor | None = None) -> Tensor:
        """Initial tokens ``(B, A, D)`` from perceived DYN ``(B, A, 6)``, history ``(B, A, H, 5)``
        with ``history_valid`` ``(B, A, H)``. With ``ModelConfig.ego_history = "current"`` the
        ego (slot 0) enters with its current pose and speed only: no past frames, no
        acceleration. ``since_stop`` (B, 1): the ego's seconds since it last stood still
        (with ``ModelConfig.ego_stop_memory``)."""
        if self.cfg.ego_history == "current":
            history_valid = history_valid.clone()
            history_valid[:, 0] = False
            perceived = perceived.clone()
            perceived[:, 0, 5] = 0.0
        hy = history[..., 2]
        hd = torch.stack([history[..., 0], history[..., 1], torch.cos(hy), torch.sin(hy),
                          history[..., 3], history[..., 4]], dim=-1)
        hd = self.scale_dyn(hd) * history_valid[..., None]
        h = torch.cat([hd, history_valid[..., None].float()], dim=-1).flatten(2)
        out = self.state(self.scale_dyn(perceived)) + self.hist(h) + static
        if self.stop is not None and since_stop is not None:
            ego = self.stop(since_stop.to(out.dtype) / self.stop_scale)  # (B, D)
            out = torch.cat([out[:, :1] + ego[:, None], out[:, 1:]], 1)
        return out

    def feed(self, token: Tensor, dyn: Tensor, static: Tensor) -> Tensor:
        """Next step's input token: the predicted token plus the embedding of the decoded
        state (paper: decoded trajectories are fed back)."""
        return self.feedback(token) + self.state(self.scale_dyn(dyn)) + static


def dyn_from_states(states: Tensor) -> Tensor:
    """``[x, y, yaw, speed, accel]`` (..., 5) -> DYN ``[x, y, cos, sin, speed, accel]``."""
    yaw = states[..., 2]
    return torch.stack([states[..., 0], states[..., 1], torch.cos(yaw), torch.sin(yaw),
                        states[..., 3], states[..., 4]], dim=-1)


__all__ = ["AgentEncoder", "CrossAttentionBlock", "MapEncoder", "RasterEncoder",
           "TextEncoder", "dyn_from_states", "mlp"]
