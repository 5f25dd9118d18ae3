"""Simulating several generated scenes together: one expert call per 0.1 s step for all.

The expert (:func:`~maple.scene.expert.expert_step`) is bound by the number of numpy calls per
step, not by the number of agents, so stepping the agents of several scenes in one call is
much cheaper than stepping the scenes one by one. :func:`simulate_batch` concatenates the
scenes' agents (scene k's agents get ``ExpertParams.group`` k, so that no agent sees another
scene's) on a stack of their worlds (:func:`~maple.scene.stack.stack_worlds`) and keeps the
per-scene bookkeeping (spawns, culling, scripts) on views of each scene's agents. Every scene
gets exactly the tracks it gets when simulated alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple.scene.expert import expert_step, poses_of
from maple.scene.expert_state import (
    FLOAT_FIELDS,
    ExpertParams,
    ExpertState,
    concat_params,
    concat_states,
    state_view,
)
from maple.scene.stack import stack_worlds
from maple.scene.traffic import CULL_EVERY, SceneBuilder

LOG_FIELDS = ("s", "d", "d_rate", "odo", "v", "a")
_LOG_ROWS = [FLOAT_FIELDS.index(k) for k in LOG_FIELDS]

SimResult = tuple[np.ndarray, np.ndarray, ExpertParams, dict]


@dataclass(frozen=True)
class EgoPerturbation:
    """A change of the ego's state at one step of a generated scene, from which the expert
    drives on (the recovery data of :mod:`maple.data.recovery`): at ``step`` the ego is moved
    ``along`` metres along its route and ``lateral`` metres to its left (the expert then steers
    back to the offset it was heading for over ``return_s`` seconds), turned by ``heading``
    radians (the pose at that step; the expert's next steps follow its lateral manoeuvre) and
    given ``speed`` m/s (None: unchanged). Every other agent reacts to the changed ego as the
    expert does. A zero perturbation gives the unperturbed scene."""

    step: int
    lateral: float = 0.0
    heading: float = 0.0
    speed: float | None = None
    along: float = 0.0
    return_s: float = 3.0

    def apply(self, st: ExpertState, i: int) -> None:
        """Applies the perturbation to agent ``i`` of ``st`` (in place)."""
        if self.along:
            st.s[i] += self.along
            st.sign_cleared[i] = min(st.sign_cleared[i], st.s[i])  # signs ahead count again
        if self.lateral:
            st.d[i] += self.lateral
            st.lat_from[i] = st.d[i]
            st.lat_t[i] = 0.0
            st.lat_T[i] = max(self.return_s, 0.5)
        if self.speed is not None:
            st.v[i] = max(float(self.speed), 0.0)
            st.a[i] = 0.0
        if self.heading:
            st.d_rate[i] = np.tan(self.heading) * max(float(st.v[i]), 2.0)


def simulate_batch(builders: list[SceneBuilder],
                   perturb: list[EgoPerturbation | None] | None = None) -> list[SimResult]:
    """Runs the expert over the scenes of ``builders`` (all with the same ``num_steps``).

    Returns per scene: states ``(A, S, 5)``
    ``[x, y, yaw, speed, accel]``, valid ``(A, S)``, the scene's params and a log dict
    (``route`` (A, S) route index of the scene's own world, ``s`` (A, S), ``lc_side`` (A, S)).
    The params are drawn from each scene's rng, as when it is simulated alone.
    ``perturb``: per scene an :class:`EgoPerturbation` of its ego (agent 0) or None.
    """
    if not builders:
        return []
    S = builders[0].num_steps
    if any(b.num_steps != S for b in builders):
        raise ValueError("batched scenes must have the same number of steps")
    K = len(builders)
    parts = [b.params() for b in builders]
    states = [b.initial_state() for b in builders]
    if K == 1:
        world, route_base = builders[0].world, np.zeros(1, np.int64)
        P, st = parts[0], states[0]
    else:
        world = stack_worlds([b.world for b in builders])
        route_base = world.route_base
        P = concat_params(parts, [int(g) for g in world.goal_base])
        st = concat_states(states, [int(r) for r in route_base])
    sizes = [len(b.agents) for b in builders]
    bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    N = int(bounds[-1])
    valid = np.zeros((S, N), bool)
    routes = np.zeros((S, N), np.int64)
    lc = np.zeros((S, N), np.int8)
    logs = np.zeros((S, len(LOG_FIELDS), N))
    pending = [[i for i, a in enumerate(b.agents) if a.spawn_step > 0] for b in builders]
    keep = [np.zeros(n, bool) for n in sizes]
    for b, kp in zip(builders, keep, strict=True):
        kp[0] = True
        for sc in b.scripts:
            kp[sc.agent] = True
    last_d = [np.full(n, np.inf) for n in sizes]
    for step in range(S):
        cull = step % CULL_EVERY == 0
        for k, b in enumerate(builders):
            if not (pending[k] or cull or b.scripts):
                continue
            view = st if K == 1 else state_view(st, bounds[k], bounds[k + 1])
            if pending[k]:
                pending[k] = b.spawn(view, pending[k], step, world, int(route_base[k]))
            if cull:
                last_d[k] = b.cull(view, keep[k], last_d[k], world)
            b.run_scripts(view, step, world)
        if perturb is not None:
            for k, p in enumerate(perturb):
                if p is not None and p.step == step:
                    p.apply(st, int(bounds[k]))
        valid[step] = st.active
        routes[step] = st.route
        lc[step] = st.lc_side
        logs[step] = st._packed()[_LOG_ROWS]
        if step < S - 1:
            st = expert_step(world, st, P, step)
    flat = {k: logs[:, i].ravel() for i, k in enumerate(LOG_FIELDS)}
    poses = poses_of(world, routes.ravel(), flat["s"], flat["d"], flat["d_rate"], flat["odo"],
                     flat["v"], flat["a"], np.tile(P.weave, S), np.tile(P.wobble_phase, S))
    poses = poses.reshape(S, N, 5)
    out = []
    for k in range(K):
        lo, hi = bounds[k], bounds[k + 1]
        out.append((poses[:, lo:hi].transpose(1, 0, 2).copy(), valid[:, lo:hi].T.copy(),
                    parts[k], {"route": (routes[:, lo:hi] - route_base[k]).T.copy(),
                               "s": logs[:, 0, lo:hi].T.copy(),
                               "lc_side": lc[:, lo:hi].T.copy()}))
    return out
