"""The MAPLE model: encoders, backbone, heads and the planner pool, in reading order.

Token layout of the backbone sequence (one fixed order):
``[text (Lt) | map (M) | image (I) | detection queries (Dq) | map queries (Mq) | route (Rt)]``
is the
context prefix, encoded once per sample (:meth:`MapleModel.encode`); then each rollout step
feeds the A agent tokens (slot 0 ego, 1..N_R reactive, then background) through
:meth:`MapleModel.transition` against the cached prefix.

Planner pool (:class:`~maple.model.planner.PlannerPool`, one module computed in one grouped
pass): id 0 is the ego planner P^e (``ego_modes`` command-conditioned modes); ids ``1..N_P``
are the behaviour planners P^1..P^N_P. A reactive agent's default planner is chosen from its
behaviour category and type (:func:`~maple.model.planner.default_planner`) unless the sample
overrides it. Checkpoints of the earlier layout (separate ``ego_planner`` and ``planners``
modules) load into this one (:meth:`MapleModel.upgrade_state_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from maple.data.config import SampleConfig
from maple.data.dataset import Batch
from maple.model.backbone import build_backbone
from maple.model.config import ModelConfig
from maple.model.encoder import AgentEncoder, MapEncoder, RasterEncoder, TextEncoder
from maple.model.heads import (
    DetectionHead,
    MapHead,
    ModeScorer,
    MotionHead,
    SelectorHead,
    StateHead,
    TrafficHead,
)
from maple.model.planner import PlannerPool


@dataclass
class Context:
    """A batch's encoded context. ``cache``: the backbone's prefix cache; ``map_tokens``
    (B, M, D) backbone outputs at the map tokens, ``map_mask`` (B, M); ``det`` (B, Dq, D) and
    ``mapq`` (B, Mq, D) outputs of the detection and map queries; ``queries`` (B, A, D)
    initial agent tokens; ``static`` (B, A, D) per-slot constant embedding; ``agent_mask``
    (B, A)."""

    cache: object
    map_tokens: Tensor
    map_mask: Tensor
    det: Tensor
    mapq: Tensor
    queries: Tensor
    static: Tensor
    agent_mask: Tensor


class MapleModel(nn.Module):
    """See the module docstring. The single-step path (rollout off) is
    ``maple.rollout.rollout(model, batch, horizon=0)``: one transition of the initial agent
    tokens, decoded."""

    def __init__(self, cfg: ModelConfig, data: SampleConfig):
        super().__init__()
        self.cfg, self.data = cfg, data
        D = cfg.d_model
        self.raster = RasterEncoder(cfg, data)
        self.map_enc = MapEncoder(cfg)
        self.text = TextEncoder(cfg)
        self.agents = AgentEncoder(cfg, data)
        self.no_image = nn.Parameter(torch.zeros(1, D))
        self.det_queries = nn.Parameter(torch.randn(cfg.det_queries, D) * 0.02)
        self.map_queries = nn.Parameter(torch.randn(cfg.map_queries, D) * 0.02)
        self.segment_emb = nn.Parameter(torch.zeros(6, D))  # text, map, image, det, mapq, route
        self.backbone = build_backbone(cfg)
        # heads
        W = data.waypoints
        self.det_head = DetectionHead(D, cfg.pos_scale)
        self.map_head = MapHead(D, data.segment_points, cfg.pos_scale)
        self.traffic_head = TrafficHead(D)
        self.motion_head = MotionHead(D, cfg.motion_modes, W)
        self.state_head = StateHead(D, (cfg.pos_scale, cfg.speed_scale, cfg.accel_scale))
        self.planner_pool = PlannerPool(cfg.num_planners, D, cfg.latent_dim, W, cfg.gru_hidden,
                                        cfg.ego_modes, cfg.logsig_clamp)
        self.selector = SelectorHead(D, cfg.num_planners)
        self.mode_scorer = ModeScorer(D, cfg.ego_modes)

    @property
    def num_planners(self) -> int:
        return self.cfg.num_planners

    @staticmethod
    def upgrade_state_dict(state: dict[str, Tensor]) -> dict[str, Tensor]:
        """``state`` in this version's layout: tensors of the earlier separate ``ego_planner``
        and ``planners`` modules merged into ``planner_pool`` (values unchanged)."""
        return PlannerPool.merge_legacy(state, "ego_planner.", "planners.", "planner_pool.")

    # ---- context ---------------------------------------------------------------------------
    def prefix(self, batch: Batch) -> tuple[Tensor, Tensor, list[int]]:
        """The context prefix the backbone encodes: tokens ``(B, L, D)``, mask ``(B, L)`` and
        the offsets of its parts (text, map, image, det, mapq, route; length 7)."""
        B = batch.batch_size
        dev = batch.agent_mask.device
        seg = self.segment_emb
        text, text_mask = self.text(batch.description, dev)  # (B, Lt, D)
        flags = torch.stack([batch.map_has_bounds, batch.map_intersection,
                             batch.map_stop_sign], -1)
        maps = self.map_enc(batch.map_points, batch.map_left, batch.map_right, batch.map_mask,
                            flags, batch.map_type, batch.map_light[:, :, 0],
                            batch.map_speed_limit)  # (B, M, D)
        if batch.raster is not None:
            img = self.raster(batch.raster)  # (B, I, D)
        else:
            img = self.no_image.expand(B, 1, -1)
        det = self.det_queries.expand(B, -1, -1)
        mq = self.map_queries.expand(B, -1, -1)
        route = self._route_tokens(batch.route, batch.route_speed_limit)  # (B, Rt, D)
        parts = [text + seg[0], maps + seg[1], img + seg[2], det + seg[3], mq + seg[4],
                 route + seg[5]]
        ones = lambda t: torch.ones(t.shape[:2], dtype=torch.bool, device=dev)  # noqa: E731
        masks = [text_mask, batch.map_mask, ones(img), ones(det), ones(mq), ones(route)]
        o = [0]
        for p in parts:
            o.append(o[-1] + p.shape[1])
        return torch.cat(parts, 1), torch.cat(masks, 1), o

    def encode(self, batch: Batch) -> Context:
        """Encodes the prefix once (KV cache) and builds the initial agent tokens."""
        x, mask, o = self.prefix(batch)
        h, cache = self.backbone.encode_prefix(x, mask)
        static = self.agents.static(batch.types, batch.behavior, batch.size, batch.num_reactive)
        q = self.agents.queries(batch.perceived, batch.history, batch.history_valid, static,
                                batch.ego_since_stop)
        return Context(cache=cache, map_tokens=h[:, o[1]:o[2]], map_mask=batch.map_mask,
                       det=h[:, o[3]:o[4]], mapq=h[:, o[4]:o[5]], queries=q, static=static,
                       agent_mask=batch.agent_mask)

    def _route_tokens(self, route: Tensor, limit: Tensor | None = None) -> Tensor:
        """The ego route (B, Q, 2) as ``route_tokens`` polyline pieces through the map encoder
        (the navigation the ego planner follows; also drawn in the raster), each with the
        lowest speed limit (B, Q) along it."""
        B, Q, _ = route.shape
        n = max(1, min(self.cfg.route_tokens, Q // 2))
        per = Q // n
        pts = route[:, : per * n].reshape(B, n, per, 2)
        z = torch.zeros(B, n, dtype=torch.int64, device=route.device)
        lim = None if limit is None else limit[:, : per * n].reshape(B, n, per).amin(-1)
        return self.map_enc(pts, pts, pts, torch.ones(B, n, dtype=torch.bool, device=route.device),
                            torch.zeros(B, n, 3, device=route.device), z, z, lim)

    def transition(self, x: Tensor, agent_mask: Tensor, cache: object) -> Tensor:
        """One latent step: input agent tokens (N, A, D) -> next tokens (N, A, D)."""
        return self.backbone.step(x, agent_mask, cache)

    def repeat_cache(self, cache: object, n: int) -> object:
        return self.backbone.repeat_cache(cache, n)

    def aux_heads(self, ctx: Context) -> dict[str, Tensor]:
        """Perception heads on the context: detection, vectorised map, traffic state."""
        det_logits, det_boxes = self.det_head(ctx.det)
        map_logits, map_points = self.map_head(ctx.mapq)
        return {"det_logits": det_logits, "det_boxes": det_boxes, "map_logits": map_logits,
                "map_points": map_points, "light_logits": self.traffic_head(ctx.map_tokens)}

    def forward(self, *args, **kwargs):
        """Not a path of its own: a rollout (:func:`maple.rollout.rollout`; ``horizon=0`` is the
        single-step path) drives the model's parts, and training runs its stage computation
        through :class:`maple.train.distributed.TrainStep` (what DDP wraps)."""
        raise TypeError("MapleModel is not called directly: use maple.rollout.rollout(model, "
                        "batch, horizon=0) for one step (training: maple.train.distributed."
                        "TrainStep)")


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
