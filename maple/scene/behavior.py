"""Behavior categories of the expert driver and their parameter distributions.

:data:`BEHAVIOR_TABLE` is the single place where each category's ranges are written down. Every
parameter is drawn uniformly from its ``(low, high)`` range, per agent, so that logged
behaviour is genuinely diverse within and across categories.

=================  ======  ==========  =========  =========  =========  ==========  =========
parameter          unit    AGGRESSIVE  CAUTIOUS   RULE_COMP  HIGH_COMF  DISTRACTED  meaning
=================  ======  ==========  =========  =========  =========  ==========  =========
speed_factor       x lim   1.05-1.25   0.75-0.90  0.93-1.00  0.88-0.97  0.85-1.08  desired v
time_headway       s       0.6-1.0     1.8-2.6    1.2-1.6    1.5-2.1    1.0-2.0     IDM T
min_gap            m       1.0-2.0     2.5-4.0    2.0-2.5    2.0-3.0    1.5-3.0     IDM s0
max_accel          m/s^2   2.2-3.5     0.8-1.4    1.2-2.0    0.7-1.1    1.0-2.5     IDM a
comfort_decel      m/s^2   3.0-4.5     1.5-2.2    2.0-3.0    1.2-1.8    2.0-3.5     IDM b
politeness         -       0.0-0.2     0.5-0.8    0.3-0.5    0.4-0.6    0.1-0.5     MOBIL p
lc_threshold       m/s^2   0.05-0.2    0.4-0.8    0.2-0.4    0.3-0.6    0.2-0.6     MOBIL thr
reaction_time      s       0.2-0.4     0.5-0.8    0.3-0.5    0.4-0.6    0.8-1.5     accel lag
max_jerk           m/s^3   4.0-8.0     1.0-2.0    2.0-4.0    0.5-1.2    2.0-5.0     onset
lc_duration        s       2.0-3.0     4.0-6.0    3.0-4.0    4.5-6.5    2.5-5.0     lateral
critical_gap       s       1.0-2.0     3.0-4.5    2.0-3.0    2.5-3.5    1.5-3.5     junctions
lateral_accel      m/s^2   3.0-4.0     1.5-2.2    2.0-2.8    1.2-1.8    2.0-3.0     curves
weave              m       0.0-0.0     0.0-0.0    0.0-0.0    0.0-0.0    0.1-0.3     lane keep
speed_wobble       x       0.0-0.0     0.0-0.0    0.0-0.0    0.0-0.0    0.04-0.10   v0 sway
=================  ======  ==========  =========  =========  =========  ==========  =========

Emergency braking is never limited by the comfort parameters: any agent may brake at its
``max_decel`` (8 m/s^2 cars, 6.5 trucks) at once; reaction lag and jerk limits apply to normal
accelerating and braking only. Pedestrians and cyclists use the fixed ranges of
:data:`VRU_TABLE`.
"""

from __future__ import annotations

import numpy as np

from maple.scene.types import AgentType, Behavior

PARAM_NAMES = (
    "speed_factor", "time_headway", "min_gap", "max_accel", "comfort_decel", "politeness",
    "lc_threshold", "reaction_time", "max_jerk", "lc_duration", "critical_gap", "lateral_accel",
    "weave", "speed_wobble",
)

BEHAVIOR_TABLE: dict[Behavior, dict[str, tuple[float, float]]] = {
    Behavior.AGGRESSIVE: dict(
        speed_factor=(1.05, 1.25), time_headway=(0.6, 1.0), min_gap=(1.0, 2.0),
        max_accel=(2.2, 3.5), comfort_decel=(3.0, 4.5), politeness=(0.0, 0.2),
        lc_threshold=(0.05, 0.2), reaction_time=(0.2, 0.4), max_jerk=(4.0, 8.0),
        lc_duration=(2.0, 3.0), critical_gap=(1.0, 2.0), lateral_accel=(3.0, 4.0),
        weave=(0.0, 0.0), speed_wobble=(0.0, 0.0)),
    Behavior.CAUTIOUS: dict(
        speed_factor=(0.75, 0.90), time_headway=(1.8, 2.6), min_gap=(2.5, 4.0),
        max_accel=(0.8, 1.4), comfort_decel=(1.5, 2.2), politeness=(0.5, 0.8),
        lc_threshold=(0.4, 0.8), reaction_time=(0.5, 0.8), max_jerk=(1.0, 2.0),
        lc_duration=(4.0, 6.0), critical_gap=(3.0, 4.5), lateral_accel=(1.5, 2.2),
        weave=(0.0, 0.0), speed_wobble=(0.0, 0.0)),
    Behavior.RULE_COMPLIANT: dict(
        speed_factor=(0.93, 1.00), time_headway=(1.2, 1.6), min_gap=(2.0, 2.5),
        max_accel=(1.2, 2.0), comfort_decel=(2.0, 3.0), politeness=(0.3, 0.5),
        lc_threshold=(0.2, 0.4), reaction_time=(0.3, 0.5), max_jerk=(2.0, 4.0),
        lc_duration=(3.0, 4.0), critical_gap=(2.0, 3.0), lateral_accel=(2.0, 2.8),
        weave=(0.0, 0.0), speed_wobble=(0.0, 0.0)),
    Behavior.HIGH_COMFORT: dict(
        speed_factor=(0.88, 0.97), time_headway=(1.5, 2.1), min_gap=(2.0, 3.0),
        max_accel=(0.7, 1.1), comfort_decel=(1.2, 1.8), politeness=(0.4, 0.6),
        lc_threshold=(0.3, 0.6), reaction_time=(0.4, 0.6), max_jerk=(0.5, 1.2),
        lc_duration=(4.5, 6.5), critical_gap=(2.5, 3.5), lateral_accel=(1.2, 1.8),
        weave=(0.0, 0.0), speed_wobble=(0.0, 0.0)),
    Behavior.DISTRACTED: dict(
        speed_factor=(0.85, 1.08), time_headway=(1.0, 2.0), min_gap=(1.5, 3.0),
        max_accel=(1.0, 2.5), comfort_decel=(2.0, 3.5), politeness=(0.1, 0.5),
        lc_threshold=(0.2, 0.6), reaction_time=(0.8, 1.5), max_jerk=(2.0, 5.0),
        lc_duration=(2.5, 5.0), critical_gap=(1.5, 3.5), lateral_accel=(2.0, 3.0),
        weave=(0.1, 0.3), speed_wobble=(0.04, 0.10)),
}

# Pedestrians and cyclists: desired speed in m/s (speed_factor is absolute here).
VRU_TABLE: dict[AgentType, dict[str, tuple[float, float]]] = {
    AgentType.PEDESTRIAN: dict(speed_factor=(1.0, 1.7), time_headway=(0.5, 0.8),
                               min_gap=(0.6, 1.0), max_accel=(1.0, 1.6),
                               comfort_decel=(1.5, 2.5), critical_gap=(2.0, 4.0)),
    AgentType.CYCLIST: dict(speed_factor=(3.5, 6.0), time_headway=(1.0, 1.5),
                            min_gap=(1.0, 2.0), max_accel=(0.8, 1.5),
                            comfort_decel=(1.5, 2.5), critical_gap=(2.0, 3.5)),
}

# Background mix of categories (ego excluded), and the ego's mix: the ego is an expert, never
# distracted.
BACKGROUND_MIX = {Behavior.AGGRESSIVE: 0.2, Behavior.CAUTIOUS: 0.2, Behavior.RULE_COMPLIANT: 0.3,
                  Behavior.HIGH_COMFORT: 0.15, Behavior.DISTRACTED: 0.15}
EGO_MIX = {Behavior.RULE_COMPLIANT: 0.55, Behavior.CAUTIOUS: 0.15, Behavior.HIGH_COMFORT: 0.2,
           Behavior.AGGRESSIVE: 0.1}

MAX_DECEL = {AgentType.CAR: 8.0, AgentType.TRUCK: 6.5, AgentType.PEDESTRIAN: 3.0,
             AgentType.CYCLIST: 5.0, AgentType.STATIC: 8.0}


def draw_behaviors(rng: np.random.Generator, n: int, mix: dict[Behavior, float] | None = None
                   ) -> np.ndarray:
    """``n`` behavior categories ``(n,)`` int8 drawn from ``mix`` (default: background mix)."""
    mix = BACKGROUND_MIX if mix is None else mix
    cats = np.array([int(b) for b in mix], np.int8)
    p = np.array(list(mix.values()), float)
    return cats[rng.choice(len(cats), size=n, p=p / p.sum())]


def draw_params(rng: np.random.Generator, behavior: np.ndarray, types: np.ndarray
                ) -> dict[str, np.ndarray]:
    """Per-agent parameters ``{name: (A,)}`` for categories ``behavior`` and ``types`` (A,).

    Vehicles use :data:`BEHAVIOR_TABLE`; pedestrians and cyclists :data:`VRU_TABLE` (their
    other parameters take the RULE_COMPLIANT ranges, weave and wobble 0).
    """
    A = len(behavior)
    u = rng.random((A, len(PARAM_NAMES)))
    out = {name: np.zeros(A) for name in PARAM_NAMES}
    for a in range(A):
        t = AgentType(int(types[a]))
        b = Behavior(int(behavior[a]))
        table = BEHAVIOR_TABLE.get(b, BEHAVIOR_TABLE[Behavior.RULE_COMPLIANT])
        vru = VRU_TABLE.get(t, {})
        for k, name in enumerate(PARAM_NAMES):
            lo, hi = vru.get(name, table[name]) if t in VRU_TABLE else table[name]
            if t in VRU_TABLE and name in ("weave", "speed_wobble"):
                lo = hi = 0.0
            out[name][a] = lo + (hi - lo) * u[a, k]
    out["max_decel"] = np.array([MAX_DECEL[AgentType(int(t))] for t in types], float)
    return out
