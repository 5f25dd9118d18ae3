"""Configuration of sample windows, state tokens and BEV rasters.

Everything here is a frozen dataclass; derived values (strides, agent slot counts, raster extent)
are properties computed from the fields, never filled in at runtime.

Rates and strides: scenes are logged at 10 Hz (``dt = 0.1`` s). A rollout rate ``r`` Hz is
realised as a stride of ``round(10 / r)`` scene steps. Rates that do not divide the 10 Hz step
are *rounded to the nearest step*, not interpolated: 1.5 Hz becomes a stride of 7 steps
(0.7 s, an effective 1.43 Hz). :func:`rate_to_stride` is the one place that does this, and
``Sample.stride`` records the stride actually used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from maple.scene.types import STEPS_PER_SECOND

SCENE_HZ = float(STEPS_PER_SECOND)  # scene step rate, 1 / maple.scene.types.DT

# Raster channel order, shared by the renderer, the tests and the model's encoder.
RASTER_CHANNELS = (
    "drivable",  # drivable-area polygons
    "centerline",  # lane centerlines (1 px)
    "boundary",  # lane boundaries and road edges (1 px)
    "crosswalk",  # crosswalk polygons
    "route",  # the ego's route polyline (3 px wide)
    "light_red",  # stop zone of lanes whose light is red at this frame
    "light_yellow",  # ... yellow
    "light_green",  # ... green
    "agents",  # boxes of every other valid agent at this frame
    "ego",  # the ego's own box
)


def rate_to_stride(rate_hz: float, scene_hz: float = SCENE_HZ) -> int:
    """Scene steps between two frames at ``rate_hz`` (rounded to the nearest step, >= 1)."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate must be a positive finite number of Hz, got {rate_hz}")
    return max(1, int(round(scene_hz / rate_hz)))


@dataclass(frozen=True)
class SampleConfig:
    """How a scene window becomes a training sample (see :mod:`maple.data.samples`)."""

    history_frames: int = 4
    """Input frames: the current one and ``history_frames - 1`` before it, one stride apart."""
    horizon: int = 8
    """Rollout horizon T: rollout frames are t + k * stride for k = 0..T (T + 1 frames)."""
    rate_hz: float = 2.0
    """Default rollout rate in Hz (2 Hz -> stride 5 at 10 Hz)."""
    rates_hz: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 5.0, 10.0)
    """Rates a dataset may draw from per item (the paper's strides; 1.5 Hz is rounded to 7)."""
    waypoints: int = 6
    """Supervision waypoints per rollout step (each step's planning horizon)."""
    waypoint_rate_hz: float | None = 2.0
    """Waypoint rate in Hz (2 Hz: 6 waypoints cover 3 s); None: the rollout stride."""
    num_reactive: int = 8
    """N_R: reactive agent slots (nearest valid agents to the ego at t, KNN)."""
    max_background: int = 32
    """Background agent slots (the remaining agents within ``radius``, nearest first)."""
    radius: float = 50.0
    """Agents farther than this from the ego at t (metres) are dropped."""
    max_map_segments: int = 64
    """Map token budget M: lane segments nearest the ego."""
    segment_length: float = 20.0
    """Lanes (and road edges) are split into pieces at most this long (metres)."""
    segment_points: int = 20
    """Points per map segment (resampled evenly by arc length)."""
    map_radius: float = 60.0
    """Lane segments with a point within this distance of the ego (metres) are candidates."""
    max_edge_segments: int = 32
    """Road-edge pieces kept per sample (nearest first)."""
    route_source: Literal["lanes", "driven"] = "lanes"
    """The ego route the model is given: the centrelines of the route lanes (a route
    planner's lane-level route, as Bench2Drive gives) or, privileged, ``"driven"``: the scene's
    route polyline, which is the path the logged expert drove (it tells where to swerve)."""
    route_points: int = 64
    """Points of every reference route polyline (ego and reactive agents)."""
    route_spacing: float = 3.0
    """Arc-length spacing of reference-route points (metres): covers (P - 1) * spacing."""
    lane_match_distance: float = 2.5
    """An agent is on a lane segment (MS) if a lane point is within this distance (metres)."""
    lane_match_heading: float = math.pi / 2
    """... and its heading differs from the lane's by less than this (radians, not pedestrians)."""
    status_lookahead: float = 50.0
    """A light or stop sign applies (TS) when its stop point is at most this far ahead (metres)."""
    light_zone_length: float = 12.0
    """Raster: length of lane drawn in the light colour before a light's stop point (metres)."""
    max_detections: int = 64
    """Detection targets per history frame (agents whose centre is inside the raster)."""
    render_raster: bool = True
    """Render BEV rasters and detection targets (off: cheaper samples without pixel input)."""
    raster_size: int = 128
    """Raster height and width in pixels (square)."""
    raster_resolution: float = 0.5
    """Metres per pixel."""
    raster_history_frame: Literal["own", "current"] = "own"
    """Raster history frames drawn each in ``"own"`` ego frame (a camera on the ego: the map
    moves by the ego's own motion, which tells its past speed) or all in the ``"current"``
    frame's (the map and the ego's box still, the other agents where they were: nothing of the
    ego's past; pairs with ``ModelConfig.ego_history = "current"``)."""
    raster_ego_row_fraction: float = 0.75
    """Ego origin row as a fraction of the height from the top (0.75: a quarter from the bottom)."""
    stop_memory_s: float = 10.0
    """``Sample.ego_since_stop`` counts the seconds since the ego last stood still up to this
    (the value when it has not in the scene so far)."""
    noise_position: float = 0.0
    """Std (metres) of Gaussian noise on the perceived positions that initialise track queries."""
    noise_yaw: float = 0.0
    """Std (radians) of noise on the perceived headings."""
    noise_speed: float = 0.0
    """Std (m/s) of noise on the perceived speeds."""

    def __post_init__(self) -> None:
        checks = {
            "history_frames": self.history_frames >= 1,
            "horizon": self.horizon >= 1,
            "waypoints": self.waypoints >= 1,
            "num_reactive": self.num_reactive >= 0,
            "max_background": self.max_background >= 0,
            "radius": self.radius > 0,
            "max_map_segments": self.max_map_segments >= 1,
            "segment_length": self.segment_length > 0,
            "segment_points": self.segment_points >= 2,
            "route_points": self.route_points >= 2,
            "route_spacing": self.route_spacing > 0,
            "raster_size": self.raster_size >= 8,
            "raster_resolution": self.raster_resolution > 0,
            "raster_ego_row_fraction": 0.0 <= self.raster_ego_row_fraction <= 1.0,
            "rates_hz": len(self.rates_hz) >= 1,
            "route_source": self.route_source in ("lanes", "driven"),
            "raster_history_frame": self.raster_history_frame in ("own", "current"),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"SampleConfig.{name}: invalid value {getattr(self, name)!r}")
        rate_to_stride(self.rate_hz)
        for r in self.rates_hz:
            rate_to_stride(r)

    # ---- derived values -------------------------------------------------------------------
    @property
    def stride(self) -> int:
        """Scene steps between rollout (and history) frames at ``rate_hz``."""
        return rate_to_stride(self.rate_hz)

    @property
    def strides(self) -> tuple[int, ...]:
        """Strides of ``rates_hz`` (rounded to the nearest scene step)."""
        return tuple(rate_to_stride(r) for r in self.rates_hz)

    def waypoint_stride(self, stride: int | None = None) -> int:
        """Scene steps between supervision waypoints (for a rollout ``stride``)."""
        if self.waypoint_rate_hz is None:
            return self.stride if stride is None else stride
        return rate_to_stride(self.waypoint_rate_hz)

    @property
    def rollout_frames(self) -> int:
        """T + 1: the current frame and T future rollout frames."""
        return self.horizon + 1

    @property
    def num_agents(self) -> int:
        """Agent slots A = 1 (ego) + N_R (reactive) + background."""
        return 1 + self.num_reactive + self.max_background

    @property
    def num_controlled(self) -> int:
        """Agents with a planner and a reference route: ego + N_R reactive."""
        return 1 + self.num_reactive

    @property
    def ms_none(self) -> int:
        """The MS class meaning "on no map segment": ``max_map_segments`` (classes 0..M)."""
        return self.max_map_segments

    @property
    def num_channels(self) -> int:
        return len(RASTER_CHANNELS)

    @property
    def raster_origin_px(self) -> tuple[float, float]:
        """Continuous (row, col) of the ego-frame origin: (H * row_fraction, W / 2)."""
        return (self.raster_size * self.raster_ego_row_fraction, self.raster_size / 2.0)

    @property
    def raster_extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in the frame's ego frame covered by the raster."""
        r0, c0 = self.raster_origin_px
        res, n = self.raster_resolution, self.raster_size
        return ((r0 - n) * res, r0 * res, (c0 - n) * res, c0 * res)

    def span(self, stride: int | None = None) -> tuple[int, int]:
        """Scene steps needed (before t, after t) by a window at ``stride``."""
        s = self.stride if stride is None else stride
        before = (self.history_frames - 1) * s
        after = self.horizon * s + self.waypoints * self.waypoint_stride(s)
        return before, after
