"""Model configuration: one frozen dataclass passed down to every module.

Sizes that follow from the data (map tokens, points per segment, waypoints, reactive slots,
history frames, raster channels) are read from :class:`~maple.data.config.SampleConfig`; the
model keeps both configs and a checkpoint carries both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`~maple.model.maple.MapleModel` (defaults: the CPU-sized model)."""

    d_model: int = 128
    """Width of every token (the backbone's hidden size)."""
    backbone: Literal["compact", "qwen2"] = "compact"
    """Backbone: the built-in causal transformer or a Hugging Face Qwen2 model."""
    n_layers: int = 4
    """Compact backbone: transformer blocks."""
    n_heads: int = 4
    """Compact backbone: attention heads (d_model must be divisible by it)."""
    mlp_ratio: int = 4
    """Compact backbone: MLP hidden size as a multiple of d_model."""
    dropout: float = 0.0
    """Dropout in attention and MLPs of the compact backbone."""
    qwen_preset: Literal["tiny", "qwen2.5-0.5b", "qwen2.5-1.5b"] = "tiny"
    """Qwen2 backbone: architecture preset (its hidden size replaces d_model)."""
    qwen_path: str | None = None
    """Qwen2 backbone: a local folder with a Hugging Face checkpoint (weights are never
    downloaded); None builds the preset with random weights."""
    image_tokens: int = 16
    """Q-Former queries: image tokens the BEV raster frames are summarised into."""
    raster_widths: tuple[int, ...] = (16, 32, 64)
    """Raster CNN channels per stride-2 stage (the last stage projects to d_model)."""
    text_tokens: int = 24
    """Scenario-description tokens (words beyond it are cut)."""
    text_hash_buckets: int = 256
    """Extra vocabulary rows for words outside the built-in vocabulary (hashed)."""
    det_queries: int = 32
    """Detection queries (set prediction, Hungarian-matched)."""
    map_queries: int = 32
    """Vectorised map queries (set prediction, Hungarian-matched)."""
    route_tokens: int = 4
    """Tokens the ego route polyline is split into (pieces of equal point count)."""
    num_planners: int = 8
    """N_P: behaviour planners in the pool besides the ego planner (paper: N_R = 8)."""
    ego_modes: int = 6
    """Ego planner modes, one per navigation command (Command 1..6)."""
    motion_modes: int = 6
    """Background motion-head modes."""
    latent_dim: int = 32
    """Planner VAE latent size (ORION)."""
    logsig_clamp: float = 5.0
    """Planner VAE log-sigma is clamped to [-clamp, clamp]."""
    gru_hidden: int = 64
    """Planner GRU decoder hidden size."""
    pos_scale: float = 32.0
    """Metres per unit of the positions fed to and predicted by the network."""
    speed_scale: float = 10.0
    """m/s per unit of the speeds fed to the network."""
    accel_scale: float = 4.0
    """m/s^2 per unit of the accelerations fed to the network."""
    min_heading_step: float = 0.2
    """Rollout: a decoded displacement shorter than this (metres) keeps the previous heading."""
    ego_history: Literal["full", "current"] = "full"
    """The ego's own past in its input token: ``"full"`` its history frames and current
    acceleration, like every agent's; ``"current"`` its current pose and speed only (the
    copycat remedy of AD-MLP / "Is Ego Status All You Need?": a model that reads its own
    deceleration from its past continues it in closed loop; see README "Departures")."""
    behavior_input: bool = False
    """Privileged (off by default): embed each agent's ground-truth behaviour category in its
    token. An agent's intention is not observable; the paper's tokens carry type, state and
    history only. On, it is the input of the models trained before issue 11."""
    ego_stop_memory: bool = False
    """The ego's token also carries the seconds since it last stood still
    (``Sample.ego_since_stop``, from its own past): with ``ego_history = "current"`` nothing
    else tells a model that has just stopped at a stop sign (and should go) from one that is
    about to (and should stop); no trend of its speed, so not the copycat cue."""
    speed_limit_input: bool = True
    """Map and route tokens carry the lanes' speed limit (an HD-map attribute: WOMD,
    CommonRoad and nuPlan maps have it; formats without it get the lane default, 13.9 m/s).
    Off: the earlier input (no target speed reaches the model)."""
    ego_anchor: Literal["route", "cv"] = "route"
    """What the ego planner's plan is a residual to: ``"route"`` a route-following profile
    (points along the input route at the lanes' allowed speed, reached from the current speed;
    :mod:`maple.model.anchor`) or ``"cv"`` the constant-velocity line (the anchor of every
    other agent). The paper states no anchor (README "Departures")."""
    anchor_accel: float = 1.5
    """Route anchor: acceleration (m/s^2) towards the allowed speed."""
    anchor_decel: float = 2.0
    """Route anchor: deceleration (m/s^2) towards a lower allowed speed (and the look-ahead
    braking before curves and lower limits)."""
    anchor_lateral_accel: float = 2.0
    """Route anchor: the allowed speed in a curve is sqrt(this / curvature) (m/s^2)."""
    anchor_lateral_s: float = 3.0
    """Route anchor: seconds over which the ego's lateral offset from its route fades out."""
    light_input: bool = False
    """Privileged (off by default): the map tokens carry each lane's light state at the current
    frame, the very value the traffic-state head is trained to predict. Off, lights reach the
    model through the raster's light channels (perception), as in the paper."""

    def __post_init__(self) -> None:
        checks = {
            "d_model": self.d_model >= 8,
            "n_layers": self.n_layers >= 1,
            "n_heads": self.n_heads >= 1 and self.d_model % self.n_heads == 0,
            "num_planners": self.num_planners >= 1,
            "ego_history": self.ego_history in ("full", "current"),
            "ego_anchor": self.ego_anchor in ("route", "cv"),
            "anchor_accel": self.anchor_accel > 0,
            "anchor_decel": self.anchor_decel > 0,
            "anchor_lateral_accel": self.anchor_lateral_accel > 0,
            "anchor_lateral_s": self.anchor_lateral_s > 0,
            "ego_modes": self.ego_modes >= 1,
            "motion_modes": self.motion_modes >= 1,
            "latent_dim": self.latent_dim >= 1,
            "image_tokens": self.image_tokens >= 1,
            "det_queries": self.det_queries >= 1,
            "map_queries": self.map_queries >= 1,
            "text_tokens": self.text_tokens >= 1,
            "raster_widths": len(self.raster_widths) >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"ModelConfig.{name}: invalid value {getattr(self, name)!r}")
