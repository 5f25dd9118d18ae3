"""The Intelligent Driver Model (Treiber, Hennecke, Helbing 2000), numpy, broadcasting: the one
car-following law of the generator's expert (:mod:`maple.scene.expert`, its lane-change
decisions :mod:`maple.scene.decisions`), the simulator's reactive agents
(:mod:`maple.eval.agents`) and the privileged expert policy (:mod:`maple.eval.expert_policy`).

``v`` speed, ``v0`` desired speed, ``gap`` bumper-to-bumper distance to the leader (``inf``:
none), ``dv = v - v_leader`` (approach rate), ``T`` time headway, ``s0`` minimum gap, ``a``
maximum acceleration, ``b`` comfortable deceleration (SI units).
"""

from __future__ import annotations

import numpy as np

MIN_GAP = 0.1
"""m: gaps are clamped to at least this before dividing (the generator's value; the simulator's
agents and the expert policy pass 0.05)."""


def desired_gap(v, dv, T, s0, a, b):
    """IDM's desired gap ``s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))``."""
    return s0 + np.maximum(0.0, v * T + v * dv / (2 * np.sqrt(a * b)))


def interaction(v, gap, dv, T, s0, a, b, min_gap: float = MIN_GAP):
    """The interaction term ``-a (s* / gap)^2``; 0 for an infinite gap (no leader)."""
    s_star = desired_gap(v, dv, T, s0, a, b)
    with np.errstate(invalid="ignore"):
        term = -a * (s_star / np.maximum(gap, min_gap)) ** 2
    return np.where(np.isfinite(gap), term, 0.0)


def free_road(v, v0, a, b):
    """The free-road term: ``a (1 - (v / v0)^4)`` below the desired speed; above it a braking
    of at most ``b``."""
    ratio = v / np.maximum(v0, 0.01)
    return np.where(ratio <= 1, a * (1 - ratio ** 4), -np.minimum(b, a * (ratio ** 4 - 1)))


def acceleration(v, v0, gap, dv, T, s0, a, b, min_gap: float = MIN_GAP):
    """IDM acceleration: :func:`free_road` + :func:`interaction`."""
    return free_road(v, v0, a, b) + interaction(v, gap, dv, T, s0, a, b, min_gap)
