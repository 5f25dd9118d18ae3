"""State tokens S_t = <DYN>, <TYPE>, <MS>, <TS> (paper, "Future state prediction").

For every agent slot and frame of a sample:

- ``DYN`` (..., 6) float: ``[x, y, cos yaw, sin yaw, speed, accel]`` in the sample's ego frame.
- ``TYPE``: :class:`~maple.scene.types.AgentType` (the sample's ``types``, constant per agent).
- ``MS`` int64: index of the map token (position in the sample's ``map_*`` arrays) of the lane
  segment the agent is on. **None is the extra class** ``M = config.max_map_segments``
  (``config.ms_none``), so ``MS`` is a class in ``0..M`` and a head with ``M + 1`` logits is
  trained with plain cross-entropy. An agent on a lane segment that is not among the sample's
  map tokens also gets ``M``.
- ``TS`` int64: :class:`~maple.scene.types.TrafficStatus`: the state of the light controlling
  the agent's lane (GREEN / YELLOW / RED; an UNKNOWN light state gives NONE) when the light's stop
  point is ahead of the agent on that lane within ``status_lookahead``; otherwise STOP_SIGN when
  a stop sign on the lane is ahead within ``status_lookahead``; otherwise NONE. Pedestrians get
  NONE (lights and signs here regulate lanes, not walkers).

Where an agent is invalid (padding, not yet appeared, vanished) both ``MS`` and ``TS`` hold
``IGNORE_INDEX = -100``, torch's default ``ignore_index``; read them through the valid masks.

"On a lane" is :meth:`MapIndex.locate`: the nearest lane point within ``lane_match_distance``
whose heading agrees within ``lane_match_heading`` (not checked for pedestrians).
"""

from __future__ import annotations

import numpy as np

from maple.data.mapindex import MapIndex
from maple.scene.types import AgentType, LightState, TrafficStatus

IGNORE_INDEX = -100

# LightState value -> TrafficStatus value (UNKNOWN light -> NONE)
_LIGHT_TO_TS = np.zeros(max(int(s) for s in LightState) + 1, np.int64)
_LIGHT_TO_TS[int(LightState.RED)] = int(TrafficStatus.RED)
_LIGHT_TO_TS[int(LightState.YELLOW)] = int(TrafficStatus.YELLOW)
_LIGHT_TO_TS[int(LightState.GREEN)] = int(TrafficStatus.GREEN)


def dyn_tokens(states: np.ndarray) -> np.ndarray:
    """``[x, y, yaw, speed, accel]`` (..., 5) -> DYN ``[x, y, cos, sin, speed, accel]`` (..., 6)."""
    yaw = states[..., 2]
    return np.stack([states[..., 0], states[..., 1], np.cos(yaw), np.sin(yaw),
                     states[..., 3], states[..., 4]], axis=-1)


def state_tokens(
    index: MapIndex,
    world_xy: np.ndarray,
    world_yaw: np.ndarray,
    types: np.ndarray,
    valid: np.ndarray,
    steps: np.ndarray,
    seg_to_token: np.ndarray,
    ms_none: int,
    lookahead: float,
) -> tuple[np.ndarray, np.ndarray]:
    """MS and TS tokens for agents over frames (all at once, no per-agent loop).

    ``world_xy`` (A, F, 2) and ``world_yaw`` (A, F) in the world frame; ``types`` (A,);
    ``valid`` (A, F); ``steps`` (F,) scene steps of the frames (for light states);
    ``seg_to_token`` (Ns,) the sample's map-token position of every global segment (``ms_none``
    where the segment is not a token). Returns ``ms`` (A, F) and ``ts`` (A, F) int64.
    """
    A, F = valid.shape
    ms = np.full((A, F), IGNORE_INDEX, np.int64)
    ts = np.full((A, F), IGNORE_INDEX, np.int64)
    a_idx, f_idx = np.nonzero(valid)
    if len(a_idx) == 0:
        return ms, ts
    xy = world_xy[a_idx, f_idx]
    yaw = world_yaw[a_idx, f_idx]
    walker = types[a_idx] == int(AgentType.PEDESTRIAN)
    lane, s, seg = index.locate(xy, yaw, ~walker)
    on = lane >= 0
    ms_v = np.full(len(a_idx), ms_none, np.int64)
    ms_v[on] = seg_to_token[seg[on]]
    ts_v = np.full(len(a_idx), int(TrafficStatus.NONE), np.int64)
    if on.any():
        L = np.where(on, lane, 0)
        light = np.where(on, index.lane_light[L], -1)
        ahead = index.lane_light_s[L] - s
        lit = (light >= 0) & (ahead >= 0.0) & (ahead <= lookahead)
        if lit.any():
            state = index.light_states[light[lit], steps[f_idx[lit]]]
            ts_v[lit] = _LIGHT_TO_TS[state]
        sign_ahead = index.lane_sign_s[L] - s
        signed = on & (ts_v == int(TrafficStatus.NONE)) & (sign_ahead >= 0.0) & (
            sign_ahead <= lookahead)
        ts_v[signed] = int(TrafficStatus.STOP_SIGN)
    ts_v[walker] = int(TrafficStatus.NONE)
    ms[a_idx, f_idx] = ms_v
    ts[a_idx, f_idx] = ts_v
    return ms, ts
