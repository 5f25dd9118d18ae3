"""Traffic-light state per lane and step: a table lookup (numpy).

Build the table once per scene with :func:`light_state_table`, then look states up for any
array of (lane row, step) with :func:`light_state_at`. Values are :class:`LightState` codes
(UNKNOWN 0, RED 1, YELLOW 2, GREEN 3); UNKNOWN where no light controls the lane.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the scene types are only needed for annotations here
    from maple.scene.types import SceneMap

# Codes of maple.scene.types.LightState, duplicated as plain ints so that this module does
# not import the scene package at runtime (geometry is the ground floor).
UNKNOWN, RED, YELLOW, GREEN = 0, 1, 2, 3
# Restrictiveness rank per code: where several lights control one lane, the most restrictive
# known state wins (RED > YELLOW > GREEN > UNKNOWN).
_RANK = np.array([0, 3, 2, 1], dtype=np.int8)
_BY_RANK = np.array([UNKNOWN, GREEN, YELLOW, RED], dtype=np.int8)


def light_state_table(
    scene_map: SceneMap, lane_ids: Sequence[int] | None = None, num_steps: int | None = None,
) -> np.ndarray:
    """Light state of each lane at each step: int8 (L, S) of ``LightState`` codes.

    ``lane_ids`` (L,): the lanes, one row each (default: ``scene_map.lanes`` in map order, so
    rows match ``scene_map.lane_index()``). Lights listing lanes not in ``lane_ids`` are ignored
    for those lanes. ``num_steps``: S (default: the lights' own length; a map without lights
    gives one UNKNOWN column, which :func:`light_state_at` uses for every step).
    """
    if lane_ids is None:
        lane_ids = [lane.id for lane in scene_map.lanes]
    rows_of: dict[int, list[int]] = {}
    for r, lid in enumerate(lane_ids):
        rows_of.setdefault(int(lid), []).append(r)
    lights = scene_map.traffic_lights
    if num_steps is None:
        num_steps = len(lights[0].states) if lights else 1
    rank = np.zeros((len(lane_ids), num_steps), dtype=np.int8)
    for light in lights:  # one vectorized update per light
        states = np.asarray(light.states, dtype=np.int64)
        if states.shape != (num_steps,):
            raise ValueError(f"traffic light {light.id}: {states.shape[0]} states for "
                             f"{num_steps} steps")
        rows = [r for lid in light.lane_ids for r in rows_of.get(int(lid), [])]
        if rows:
            rank[rows] = np.maximum(rank[rows], _RANK[states])
    return _BY_RANK[rank]


def light_state_at(table: np.ndarray, lane_idx: np.ndarray | int, step: np.ndarray | int
                   ) -> np.ndarray:
    """States ``table[lane_idx, step]``, broadcasting ``lane_idx`` and ``step``; int8.

    ``lane_idx`` are rows of ``table`` (not lane ids); -1 (no lane) gives UNKNOWN. A one-column
    table holds for every step. Raises IndexError for a step or row out of range.
    """
    lane_idx = np.asarray(lane_idx, dtype=np.int64)
    step = np.asarray(step, dtype=np.int64)
    if table.shape[1] == 1:
        step = np.zeros_like(step)
    lane_idx, step = np.broadcast_arrays(lane_idx, step)
    if np.any(lane_idx < -1) or np.any(lane_idx >= table.shape[0]):
        raise IndexError(f"lane row out of range for a table of {table.shape[0]} lanes")
    if np.any(step < 0) or np.any(step >= table.shape[1]):
        raise IndexError(f"step out of range for a table of {table.shape[1]} steps")
    out = table[np.maximum(lane_idx, 0), step]
    return np.where(lane_idx >= 0, out, UNKNOWN).astype(np.int8)
