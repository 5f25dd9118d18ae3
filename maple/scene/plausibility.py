"""Physically implausible motion in a scene's logged tracks: flagged, not refused.

Real logs hold glitches (a velocity spike that reads as -20 m/s reversing, a detection that
jumps across the map for one frame, bytes flipped in a file). They are valid data in the
format's sense, so importers keep them, and this module names them: ``maple scenes import``
and ``maple scenes info`` print their count (the "warnings" of a scene's summary), so that a
user sees that a scene holds a glitch before training on it or scoring a policy against it.

Checks, per agent, between consecutive valid steps (thresholds below, all generous: a
legitimate track never comes near them):

- ``jump``: the position moves faster than :data:`MAX_IMPLIED_SPEED` (the distance between
  two consecutive valid steps over their time gap);
- ``speed``: the logged speed exceeds :data:`MAX_SPEED` forwards or :data:`MAX_REVERSE_SPEED`
  backwards (vehicles; a pedestrian's heading is too noisy for the sign to mean reversing);
- ``accel``: the logged acceleration exceeds :data:`MAX_ACCEL` in magnitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple.scene.types import AgentType, Scene

MAX_IMPLIED_SPEED = 70.0  # m/s (252 km/h) between consecutive valid positions
MAX_SPEED = 70.0  # m/s
MAX_REVERSE_SPEED = 10.0  # m/s backwards (vehicles and cyclists)
MAX_ACCEL = 25.0  # m/s^2 (2.5 g: beyond any road vehicle's braking)
MAX_EXAMPLES = 5  # flags named in a summary line


@dataclass(frozen=True)
class MotionFlag:
    """One implausible value: agent ``agent_id`` at step ``step``, check ``kind``, ``value``
    in the check's unit (m/s or m/s^2)."""

    agent_id: str
    step: int
    kind: str  # "jump" | "speed" | "accel"
    value: float

    def describe(self) -> str:
        unit = "m/s^2" if self.kind == "accel" else "m/s"
        what = {"jump": "position jump at", "speed": "speed", "accel": "acceleration"}[self.kind]
        return f"agent {self.agent_id} step {self.step}: {what} {self.value:.1f} {unit}"


def implausible_motion(scene: Scene) -> list[MotionFlag]:
    """Every implausible value of ``scene``'s logged tracks (see the module doc), by agent,
    then step. At most one flag per agent, step and kind."""
    ag, dt = scene.agents, scene.meta.dt
    flags: list[MotionFlag] = []
    vehicle_like = np.isin(ag.types, (int(AgentType.CAR), int(AgentType.TRUCK),
                                      int(AgentType.CYCLIST)))
    for a in range(ag.num_agents):
        steps = np.flatnonzero(ag.valid[a])
        if len(steps) == 0:
            continue
        st = ag.states[a, steps]
        aid = ag.ids[a]
        if len(steps) > 1:
            gap = np.diff(steps) * dt
            implied = np.hypot(*np.diff(st[:, :2], axis=0).T) / gap
            for k in np.flatnonzero(implied > MAX_IMPLIED_SPEED):
                flags.append(MotionFlag(aid, int(steps[k + 1]), "jump", float(implied[k])))
        speed = st[:, 3]
        bad_speed = speed > MAX_SPEED
        if vehicle_like[a]:
            bad_speed |= speed < -MAX_REVERSE_SPEED
        else:
            bad_speed |= speed < -MAX_SPEED
        for k in np.flatnonzero(bad_speed):
            flags.append(MotionFlag(aid, int(steps[k]), "speed", float(speed[k])))
        for k in np.flatnonzero(np.abs(st[:, 4]) > MAX_ACCEL):
            flags.append(MotionFlag(aid, int(steps[k]), "accel", float(st[k, 4])))
    order = {aid: i for i, aid in enumerate(ag.ids)}
    return sorted(flags, key=lambda f: (order[f.agent_id], f.step, f.kind))


def motion_warnings(scene: Scene) -> dict:
    """The summary entry: ``count`` of flags, ``agents`` flagged, ``by_kind`` counts and the
    first :data:`MAX_EXAMPLES` flags described."""
    flags = implausible_motion(scene)
    by_kind: dict[str, int] = {}
    for f in flags:
        by_kind[f.kind] = by_kind.get(f.kind, 0) + 1
    return {"count": len(flags), "agents": len({f.agent_id for f in flags}),
            "by_kind": dict(sorted(by_kind.items())),
            "examples": [f.describe() for f in flags[:MAX_EXAMPLES]]}
