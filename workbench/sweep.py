"""Counterfactual sweeps: one agent's parameter varied over a range, every variant of the scene
played forward in **one** batched latent rollout, the outcome per variant.

A :class:`SweepSpec` names an agent, a parameter of :data:`SWEEP_PARAMS` and its values (a
range and a count, up to :data:`MAX_VARIANTS`; the categorical ``planner`` / ``behavior`` take
their values by name or id). :func:`variant_scene` makes one variant (a new scene; the input is
not changed):

- ``speed`` (m/s): the agent drives its logged path at this constant speed, timed so that it is
  where the log has it at the window start (before and after, it is earlier / later along the
  same path, straight on past its ends);
- ``lon`` (m): the whole track moved along the agent's own path by this much (+ ahead);
- ``lat`` (m): the whole track moved sideways, to the left of the agent's heading at each step;
- ``heading`` (deg): the track rotated about the agent's pose at the window start;
- ``delay`` (s): the agent starts this much later (held at its first pose, then its logged
  track, shifted in time);
- ``planner`` (pool id 1..N_P, or -1: by behaviour) and ``behavior`` (a :class:`Behavior`).

:func:`run_sweep` builds one sample per variant at the same window start and calls
:func:`maple.rollout.rollout` once on their batch; per variant it reports the ego's collision,
its minimum TTC, its route progress (m) and the total reward (:class:`SweepResult`), and the
*critical value*: the first value, in sweep order, at which the ego collides or its minimum
TTC drops under a threshold.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from maple.data.dataset import collate
from maple.data.samples import SceneCache, make_sample, valid_windows
from maple.errors import MapleInputError
from maple.rewards import RewardConfig
from maple.rollout import rollout
from maple.scene.types import YAW, Behavior, Scene
from workbench.edits import SetBehavior, SetPlanner, apply_edit
from workbench.edits.tracks import along
from workbench.sample_view import sample_view

SWEEP_PARAMS: dict[str, str] = {
    "speed": "m/s", "lon": "m", "lat": "m", "heading": "deg", "delay": "s",
    "planner": "pool id", "behavior": "category"}
"""Parameter -> unit."""
CATEGORICAL = ("planner", "behavior")
MAX_VARIANTS = 64
TTC_THRESHOLD_S = 1.0
"""Default minimum TTC (s) under which a variant counts as critical."""


@dataclass(frozen=True)
class SweepSpec:
    """``agent_id``, ``param`` (:data:`SWEEP_PARAMS`) and its ``values`` (floats; for
    ``planner`` pool ids, for ``behavior`` :class:`Behavior` values)."""

    agent_id: str
    param: str
    values: tuple[float, ...]

    @staticmethod
    def make(agent_id: str, param: str, lo: Any = None, hi: Any = None, n: int = 16,
             values: Sequence[Any] | None = None) -> SweepSpec:
        """From a range (``lo`` .. ``hi`` inclusive, ``n`` points) or explicit ``values``
        (categorical parameters: names or ids); bad input raises :class:`MapleInputError`."""
        if param not in SWEEP_PARAMS:
            raise MapleInputError(f"unknown parameter {param!r}; one of "
                                  + ", ".join(SWEEP_PARAMS), field="--param")
        if param in CATEGORICAL:
            vals = _categorical(param, values if values is not None else
                                ([] if lo is None else list(range(int(lo), int(hi) + 1))))
        elif values is not None:
            vals = [_finite(v, "--values") for v in values]
        else:
            a, b = _finite(lo, "--range"), _finite(hi, "--range")
            if not isinstance(n, int) or isinstance(n, bool) or n < 1:
                raise MapleInputError(f"--n must be a positive integer, got {n!r}", field="--n")
            if n > MAX_VARIANTS:
                raise MapleInputError(f"--n is at most {MAX_VARIANTS} (one batched rollout), "
                                      f"got {n}", field="--n")
            if a == b and n > 1:
                raise MapleInputError(f"the range {a:g}:{b:g} is empty: give two different "
                                      "ends", field="--range")
            vals = np.linspace(a, b, n).tolist()
        if not vals:
            raise MapleInputError("no values to sweep", field="--range")
        if len(vals) > MAX_VARIANTS:
            raise MapleInputError(f"at most {MAX_VARIANTS} variants, got {len(vals)}",
                                  field="--n")
        if param == "speed" and min(vals) < 0:
            raise MapleInputError("speeds must be >= 0", field="--range")
        if param == "delay" and min(vals) < 0:
            raise MapleInputError("delays must be >= 0 s", field="--range")
        return SweepSpec(str(agent_id), param, tuple(float(v) for v in vals))

    @property
    def unit(self) -> str:
        return SWEEP_PARAMS[self.param]

    def label(self, value: float) -> str:
        if self.param == "behavior":
            return Behavior(int(value)).name
        if self.param == "planner":
            return "by behavior" if int(value) < 0 else f"planner_{int(value)}"
        return f"{value:g}"


def _finite(v: Any, what: str) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise MapleInputError(f"not a number: {v!r}", field=what) from None
    if not math.isfinite(f):
        raise MapleInputError(f"not a finite number: {v!r}", field=what)
    return f


def _categorical(param: str, values: Sequence[Any]) -> list[float]:
    out = []
    for v in values:
        if param == "behavior":
            if isinstance(v, str) and not v.lstrip("-").isdigit():
                try:
                    out.append(float(Behavior[v.upper()]))
                except KeyError:
                    raise MapleInputError(f"unknown behavior {v!r}; one of "
                                          + ", ".join(b.name for b in Behavior),
                                          field="--values") from None
                continue
            k = int(_finite(v, "--values"))
            if k not in {int(b) for b in Behavior}:
                raise MapleInputError(f"unknown behavior id {k}", field="--values")
            out.append(float(k))
        else:
            s = str(v)
            k = -1 if s in ("default", "by behavior") else int(_finite(
                s.removeprefix("planner_"), "--values"))
            out.append(float(k))
    return out


# ------------------------------------------------------------------------------------------
# one variant


def _agent(scene: Scene, agent_id: str) -> int:
    if agent_id not in scene.agents.ids:
        raise MapleInputError(f"no agent {agent_id!r} in scene {scene.meta.scene_id!r}",
                              field="--agent")
    i = scene.agents.ids.index(agent_id)
    if i == scene.ego_index:
        raise MapleInputError("the sweep varies another agent than the ego", field="--agent")
    return i


def _with_states(scene: Scene, i: int, states: np.ndarray, valid: np.ndarray) -> Scene:
    ag = scene.agents.select(slice(None))  # a copy
    ag.states[i], ag.valid[i] = states, valid
    return dataclasses.replace(scene, agents=ag)


def variant_scene(scene: Scene, t: int, agent_id: str, param: str, value: float) -> Scene:
    """``scene`` with agent ``agent_id``'s ``param`` set to ``value`` (module docstring; the
    window starts at step ``t``)."""
    i = _agent(scene, agent_id)
    ag = scene.agents
    if param == "planner":
        return apply_edit(scene, SetPlanner(agent_id, int(value)))
    if param == "behavior":
        return apply_edit(scene, SetBehavior(agent_id, Behavior(int(value))))
    st, ok = ag.states[i].copy(), ag.valid[i].copy()
    steps = np.flatnonzero(ok)
    if not len(steps):
        raise MapleInputError(f"agent {agent_id!r} is never valid", field="--agent")
    dt = float(scene.meta.dt)
    pts, yaws = st[steps, :2], st[steps, YAW]
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    if param in ("speed", "lon"):
        k_t = int(np.clip(np.searchsorted(steps, t), 0, len(steps) - 1))
        if param == "speed":
            s = cum[k_t] + float(value) * (steps - steps[k_t]) * dt
        else:
            s = cum + float(value)
        xy, yaw = along(pts, yaws, s, float(yaws[0]))
        st[steps, :2], st[steps, YAW] = xy, yaw
        if param == "speed":
            st[steps, 3], st[steps, 4] = float(value), 0.0
    elif param == "lat":
        st[steps, 0] -= float(value) * np.sin(yaws)
        st[steps, 1] += float(value) * np.cos(yaws)
    elif param == "heading":
        k = steps[int(np.clip(np.searchsorted(steps, t), 0, len(steps) - 1))]
        d = math.radians(float(value))
        c, s_ = math.cos(d), math.sin(d)
        rx, ry = st[steps, 0] - st[k, 0], st[steps, 1] - st[k, 1]
        st[steps, 0], st[steps, 1] = st[k, 0] + c * rx - s_ * ry, st[k, 1] + s_ * rx + c * ry
        st[steps, YAW] = np.angle(np.exp(1j * (st[steps, YAW] + d)))
    elif param == "delay":
        n = int(round(float(value) / dt))
        if n:
            src = np.maximum(np.arange(len(ok)) - n, steps[0])
            st = ag.states[i][src].copy()
            ok = ag.valid[i][src] | (np.arange(len(ok)) >= steps[0])
            ok &= np.arange(len(ok)) <= steps[-1] + n
            st[np.arange(len(ok)) < steps[0] + n, 3:] = 0.0  # waiting
    else:
        raise MapleInputError(f"unknown parameter {param!r}", field="--param")
    return _with_states(scene, i, st, ok)


# ------------------------------------------------------------------------------------------
# the sweep


@dataclass
class SweepResult:
    """Per variant (in sweep order): ``values``, ``ego_collision``, ``min_ttc`` (s, the ego's
    over frames 1..T, clipped at the TTC horizon), ``progress`` (m), ``total_reward``;
    ``critical`` the index of the first critical variant (None: none) for ``threshold``;
    ``traces``: the rollout (one sample per variant) and ``scenes`` the variants."""

    spec: SweepSpec
    t: int
    values: np.ndarray
    ego_collision: np.ndarray
    min_ttc: np.ndarray
    progress: np.ndarray
    total_reward: np.ndarray
    threshold: float
    critical: int | None
    rollout_s: float
    trace: Any = field(repr=False, default=None)
    scenes: list[Scene] = field(repr=False, default_factory=list)

    @property
    def critical_value(self) -> float | None:
        return None if self.critical is None else float(self.values[self.critical])

    def rows(self) -> list[dict[str, Any]]:
        return [{"index": k, self.spec.param: self.spec.label(float(v)),
                 "ego_collision": bool(self.ego_collision[k]),
                 "min_ttc_s": float(self.min_ttc[k]), "ego_progress_m": float(self.progress[k]),
                 "total_reward": float(self.total_reward[k]),
                 "critical": k == self.critical}
                for k, v in enumerate(self.values)]

    def csv_text(self) -> str:
        buf = io.StringIO()
        rows = self.rows()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        return buf.getvalue()


def window_start(scene: Scene, config: Any, t: int | None) -> int:
    wins = valid_windows(scene, config)
    if not wins:
        raise MapleInputError("no window of this scene fits the model's sample config",
                              field="--scene")
    start = wins[0] if t is None else int(t)
    if start not in wins:
        raise MapleInputError(f"t={start} is not a valid window start (valid: {wins[0]}.."
                              f"{wins[-1]})", field="--t")
    return start


def run_sweep(model: Any, sample_config: Any, scene: Scene, spec: SweepSpec,
              t: int | None = None, *, reward_config: RewardConfig | None = None,
              threshold: float = TTC_THRESHOLD_S, ego_mode: str = "command") -> SweepResult:
    """Every variant of ``spec`` in one batched greedy rollout of ``model``."""
    import time

    start = window_start(scene, sample_config, t)
    i = _agent(scene, spec.agent_id)
    if not scene.agents.valid[i, start]:
        raise MapleInputError(f"agent {spec.agent_id!r} is not valid at the window start "
                              f"t={start}", field="--agent")
    rc = reward_config or RewardConfig()
    scenes = [variant_scene(scene, start, spec.agent_id, spec.param, v) for v in spec.values]
    cache = SceneCache.build(scene, sample_config)  # the variants share map and raster
    samples = [make_sample(sc, start, sample_config, cache=cache.for_scene(sc))
               for sc in scenes]
    if spec.param not in CATEGORICAL and not any(
            spec.agent_id in [str(a) for a in s.agent_ids] for s in samples):
        raise MapleInputError(f"agent {spec.agent_id!r} is not among the rollout's agent "
                              "slots at this window (too far from the ego)", field="--agent")
    batch = collate(samples)
    t0 = time.perf_counter()
    with torch.inference_mode():
        trace = rollout(model, batch, policy="greedy", ego_mode=ego_mode, reward_config=rc,
                        aux=False)
    seconds = time.perf_counter() - t0
    n = len(scenes)
    coll, ttc, prog, total = (np.zeros(n, bool), np.zeros(n), np.zeros(n), np.zeros(n))
    for k in range(n):
        v = sample_view(trace, k)
        ok = v.valid[0, 1:, 0]
        coll[k] = bool((v.collision[0, 1:, 0] & ok).any())
        vals = np.minimum(v.ttc[0, 1:, 0][ok], rc.ttc_horizon)
        ttc[k] = float(vals.min()) if vals.size else math.nan
        rc_steps = np.where(v.step_valid[0, 0], v.step_rewards["rc"][0, 0], 0.0)
        prog[k] = float(np.nansum(rc_steps) * rc.rc_norm)
        total[k] = float(v.rewards["total"][0])
    bad = coll | (ttc < threshold)
    crit = int(np.argmax(bad)) if bad.any() else None
    return SweepResult(spec=spec, t=start, values=np.asarray(spec.values), ego_collision=coll,
                       min_ttc=ttc, progress=prog, total_reward=total, threshold=threshold,
                       critical=crit, rollout_s=seconds, trace=trace, scenes=scenes)


def sweep_recording(result: SweepResult, scene: Scene, path: Any, field: str = "--rrd") -> None:
    """One trace per variant of ``result`` (``train_step`` = its index, the prefix
    ``PARAM_VALUE``) and the map of ``scene`` in a Rerun recording at ``path`` (written through
    a temporary file beside it; an ``OSError`` becomes the one-line error naming ``field``)."""
    from workbench.rerun.rollout_logger import recording_file

    with recording_file(path, field) as log:
        log.log_map(scene)
        for k, v in enumerate(result.values):
            label = "".join(c if c.isalnum() or c in "-." else "_"
                            for c in result.spec.label(float(v)))
            log.log_trace(result.trace, train_step=k, sample=k,
                          prefix=f"{result.spec.param}_{label}")


__all__ = ["CATEGORICAL", "MAX_VARIANTS", "SWEEP_PARAMS", "SweepResult", "SweepSpec",
           "TTC_THRESHOLD_S", "run_sweep", "sweep_recording", "variant_scene", "window_start"]
