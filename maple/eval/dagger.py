"""DAgger windows: the states a trained policy drives into, labelled by the expert.

Recovery windows (:mod:`maple.data.recovery`) perturb the ego at random; DAgger (Ross, Gordon
and Bagnell 2011) takes the perturbations a policy makes itself: drive a checkpoint in closed
loop (``maple eval``'s simulator, reactive agents) on the training scenes, and at the replans
where its ego has drifted farthest from the logged expert (position along and across the
logged ego's heading, heading, speed) branch: the generator re-simulates the scene with the
ego put where the policy had it, and the expert drives on from there
(:func:`maple.scene.generator.perturbed_scenes`). The windows at those steps join the
training set, labelled with the expert's recovery: ``maple scenes dagger --checkpoint RUN
--out DIR`` writes them (scene files and their window index), ``maple train --set
data.extra_windows=DIR`` trains on them.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

import numpy as np

from maple.data.config import SampleConfig
from maple.data.recovery import DaggerConfig, safe_windows
from maple.geometry.planar import wrap_angle
from maple.scene.batch import EgoPerturbation
from maple.scene.types import Scene


def offsets(log: np.ndarray, drive: np.ndarray) -> np.ndarray:
    """Per step the closed-loop ego's offset from the logged one: ``(S, 4)`` = along and
    across the logged heading (m), heading difference (rad), speed (m/s) of the drive; from
    ``log`` and ``drive`` ``(S, 5)`` states ``[x, y, yaw, speed, accel]``."""
    d = drive[:, :2] - log[:, :2]
    c, s = np.cos(log[:, 2]), np.sin(log[:, 2])
    along = d[:, 0] * c + d[:, 1] * s
    across = -d[:, 0] * s + d[:, 1] * c
    return np.stack([along, across, wrap_angle(drive[:, 2] - log[:, 2]), drive[:, 3]], 1)


def branch_points(scene: Scene, drive: np.ndarray, start: int, replan_every: int,
                  config: SampleConfig, cfg: DaggerConfig) -> list[EgoPerturbation]:
    """The perturbations that put ``scene``'s ego where the closed-loop ``drive`` (S', 5) had
    it, at up to ``cfg.branches`` replans (from ``start``, every ``replan_every`` steps) with
    the largest offset score (:class:`DaggerConfig`) that are valid window starts."""
    log = scene.agents.states[scene.ego_index]
    S = min(len(drive), len(log))
    off = offsets(log[:S], drive[:S])
    score = (np.abs(off[:, 0]) / 4 + np.abs(off[:, 1]) + np.abs(off[:, 3] - log[:S, 3]) / 2
             + 5 * np.abs(off[:, 2]))
    from maple.data.samples import valid_windows

    fit = set(valid_windows(scene, config))
    cand = [k for k in range(start, S, replan_every) if k in fit and score[k] >= cfg.min_offset]
    cand.sort(key=lambda k: -score[k])
    out = []
    for k in sorted(cand[:cfg.branches]):
        out.append(EgoPerturbation(step=int(k), along=float(off[k, 0]),
                                   lateral=float(np.clip(off[k, 1], -cfg.max_lateral,
                                                         cfg.max_lateral)),
                                   heading=float(off[k, 2]), speed=float(max(off[k, 3], 0.0))))
    return out


def dagger_windows(checkpoint: str, scenes: Sequence[Scene], attempts: Sequence[int],
                   cfg: DaggerConfig, config: SampleConfig, *, duration_s: float,
                   trust_config: bool = False, progress=None) -> list[tuple[Scene, list[int]]]:
    """``(re-simulated scene, [its branch step])`` for the branches of ``checkpoint``'s
    closed-loop drives on the generated ``scenes`` (module docstring); ``progress`` is called
    with each route's outcome as it finishes."""
    from maple.data.samples import valid_windows
    from maple.eval.runner import PolicySpec, evaluate
    from maple.eval.sim import start_step
    from maple.eval.suites import Route
    from maple.scene.generator import generate_scene, perturbed_scenes

    chosen = [(i, sc) for i, sc in enumerate(scenes) if sc.meta.source == "generator"
              and valid_windows(sc, config)]
    if cfg.scenes:
        chosen = chosen[:cfg.scenes]
    # each drive goes as far as its last window start: branches beyond it start no window
    routes = [Route(f"{sc.meta.scenario_type}:{sc.meta.seed}",
                    partial(generate_scene, sc.meta.scenario_type, int(sc.meta.seed),
                            duration_s=duration_s),
                    max_steps=max(valid_windows(sc, config)[-1] - start_step(sc), 1))
              for _, sc in chosen]
    spec = PolicySpec("maple", str(checkpoint), trust_config=trust_config)
    outcomes = evaluate(routes, spec, workers=cfg.workers, keep_steps=True, progress=progress)
    items = []
    replan_every = int(round(1.0 / (spec.replan_hz * 0.1)))
    for (i, sc), o in zip(chosen, outcomes, strict=True):
        r = o.result
        drive = r.agent_states[sc.ego_index]
        for p in branch_points(sc, drive, start_step(sc), replan_every, config, cfg):
            items.append((sc.meta.scenario_type, int(sc.meta.seed), int(attempts[i]), p))
    out = []
    for sc, (*_, p) in zip(perturbed_scenes(items, duration_s=duration_s), items, strict=True):
        keep = safe_windows(sc, [p.step], config)
        if keep:
            out.append((sc, keep))
    return out


__all__ = ["DaggerConfig", "branch_points", "dagger_windows", "offsets"]
