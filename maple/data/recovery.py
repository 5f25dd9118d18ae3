"""Recovery windows: training windows whose ego starts off the logged expert's state, with the
expert's own drive from there as the target.

A logged dataset only shows the expert's states: in almost every window the ego is on its
route at the expert's speed, so a model never sees what to do after drifting off it, after
braking too much, or when standing still. The built-in generator's expert can drive from any
state, so the training set can hold such windows (the "perturbation" data of ChauffeurNet,
Bansal et al. 2019; DAgger, Ross et al. 2011, is the same idea with the states a policy
visits): for a training scene, pick a window start t, shift the ego's state there (lateral
offset, heading, speed from rest to above the limit) and let the generator re-simulate the
scene from t with the changed ego (:func:`maple.scene.generator.perturbed_scenes`): every
other agent reacts to it, and the ego's logged future is the expert's recovery. The windows
at t (and a few after it, still recovering) join the training set. Variants in which the
expert's ego collides or runs a red light inside its windows are dropped.

Everything is seeded by the run's data seed and the scene's position in the set.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maple.data.config import SampleConfig
from maple.data.samples import valid_windows
from maple.geometry.planar import points_dist
from maple.scene.batch import EgoPerturbation
from maple.scene.checks import collision_pairs, red_light_runs
from maple.scene.types import Scene


@dataclass(frozen=True)
class RecoveryConfig:
    """How many recovery variants per scene and how far their egos start off the log."""

    per_scene: int = 0
    """Perturbed variants of each training scene (0: none)."""
    lateral: float = 1.0
    """Lateral shift (m), drawn uniformly in [-lateral, lateral]."""
    heading: float = 0.15
    """Heading change (rad), drawn uniformly in [-heading, heading]."""
    speed: float = 1.2
    """Largest speed as a fraction of the lane's limit; the speed is drawn uniformly in
    [0, speed] x limit (or 0, with probability ``rest``)."""
    rest: float = 0.25
    """Share of the variants whose ego starts at rest."""
    windows: int = 3
    """Windows per variant: at the perturbed step and the next ones, ``window_step`` apart."""
    return_s: float = 3.0
    """Seconds over which the expert steers back to its lane offset."""

    def __post_init__(self) -> None:
        if self.per_scene < 0 or self.windows < 1:
            raise ValueError("recovery: per_scene must be >= 0 and windows >= 1")
        if min(self.lateral, self.heading, self.speed) < 0 or not 0.0 <= self.rest <= 1.0:
            raise ValueError("recovery: lateral, heading, speed must be >= 0, rest in [0, 1]")


@dataclass(frozen=True)
class DaggerConfig:
    """Where a policy's closed-loop drives on the training scenes are branched and relabelled
    by the expert (the ``dagger`` stage of ``maple train``, ``maple scenes dagger``:
    :mod:`maple.eval.dagger`)."""

    scenes: int = 0
    """Training scenes driven (0: all of them; else the first n)."""
    branches: int = 3
    """Branch points per drive: the replans where the ego is farthest from the log."""
    min_offset: float = 0.5
    """A replan is branched only when its offset score (m: along / 4 + across + speed
    difference (m/s) / 2 + heading (rad) x 5) reaches this."""
    max_lateral: float = 3.0
    """m: offsets across the logged ego's heading are clipped to this (the expert steers back
    from within its lane's neighbourhood)."""
    workers: int = 2
    """Processes that drive the scenes."""

    def __post_init__(self) -> None:
        if self.scenes < 0 or self.branches < 1 or self.workers < 1:
            raise ValueError("dagger: scenes must be >= 0, branches and workers >= 1")


def lane_limit(scene: Scene, xy: np.ndarray) -> float:
    """The speed limit (m/s) of the scene's route lane nearest to ``xy`` (any lane without
    route lanes)."""
    lanes = [scene.map.lane(i) for i in scene.route_lanes] or list(scene.map.lanes)
    if not lanes:
        return 13.9
    d = [float(points_dist(xy[None], ln.centerline)[0]) for ln in lanes]
    return float(lanes[int(np.argmin(d))].speed_limit)


def draw_perturbation(scene: Scene, t: int, cfg: RecoveryConfig,
                      rng: np.random.Generator) -> EgoPerturbation:
    """A random perturbation of ``scene``'s ego at step ``t`` (:class:`RecoveryConfig`)."""
    e = scene.agents.states[scene.ego_index, t]
    limit = lane_limit(scene, e[:2])
    rest = rng.random() < cfg.rest
    speed = 0.0 if rest else float(rng.uniform(0.0, cfg.speed)) * limit
    return EgoPerturbation(step=int(t), lateral=float(rng.uniform(-cfg.lateral, cfg.lateral)),
                           heading=float(rng.uniform(-cfg.heading, cfg.heading)),
                           speed=speed, return_s=cfg.return_s)


def safe_windows(scene: Scene, windows: Sequence[int], config: SampleConfig) -> list[int]:
    """The ``windows`` of ``scene`` that fit and in whose span (the window start to the end of
    its supervision) the ego neither collides nor runs a red light."""
    fit = set(valid_windows(scene, config))
    ok = [t for t in windows if t in fit]
    if not ok:
        return []
    _, after = config.span()
    e = scene.ego_index
    bad = [s for i, j, s in collision_pairs(scene, agents=[e]) if e in (i, j)]
    bad += [s for a, s in red_light_runs(scene) if a == e]
    return [t for t in ok if not any(t <= s <= t + after for s in bad)]


def recovery_windows(scenes: Sequence[Scene], attempts: Sequence[int], cfg: RecoveryConfig,
                     config: SampleConfig, *, seed: int, window_step: int, duration_s: float
                     ) -> list[tuple[Scene, list[int]]]:
    """``(perturbed scene, its window starts)`` for ``cfg.per_scene`` variants of every
    generated scene of ``scenes`` (``attempts``: each scene's draw, its report's ``attempts -
    1``), re-simulated by the generator (module docstring)."""
    from maple.scene.generator import perturbed_scenes

    if cfg.per_scene <= 0:
        return []
    _, after = config.span()
    items, wins = [], []
    for i, (sc, att) in enumerate(zip(scenes, attempts, strict=True)):
        if sc.meta.source != "generator":
            continue
        starts = valid_windows(sc, config)
        span = (cfg.windows - 1) * window_step
        starts = [t for t in starts if t + span <= starts[-1]] if starts else []
        if not starts:
            continue
        rng = np.random.default_rng([int(seed), 7919, i])
        for _ in range(cfg.per_scene):
            t = int(starts[int(rng.integers(len(starts)))])
            items.append((sc.meta.scenario_type, int(sc.meta.seed), int(att),
                          draw_perturbation(sc, t, cfg, rng)))
            wins.append([t + k * window_step for k in range(cfg.windows)])
    out = []
    dur = duration_s
    for sc, w in zip(perturbed_scenes(items, duration_s=dur), wins, strict=True):
        keep = safe_windows(sc, w, config)
        if keep:
            out.append((sc, keep))
    return out


WINDOWS_FILE = "windows.json"
"""The index of a folder of extra windows: ``{"windows": {file name: [window starts]}, ...}``."""


def write_windows(folder: str | Path, windows: Sequence[tuple[Scene, Sequence[int]]],
                  meta: dict | None = None) -> Path:
    """Writes ``(scene, window starts)`` pairs as scene files (``json.gz``) and their index
    :data:`WINDOWS_FILE` in ``folder`` (each file written to a temporary name and renamed, the
    index last); returns the index's path."""
    from maple.fileio import atomic_write_text
    from maple.scene.io import save_scene

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    index = {}
    for k, (sc, starts) in enumerate(windows):
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in sc.meta.scene_id)
        name = f"{k:05d}-{safe}.json.gz"
        save_scene(sc, folder / name)
        index[name] = [int(t) for t in starts]
    path = folder / WINDOWS_FILE
    atomic_write_text(path, json.dumps({**(meta or {}), "windows": index}, indent=1))
    return path


def read_windows(folder: str | Path, field: str = "extra_windows"
                 ) -> list[tuple[Scene, list[int]]]:
    """The ``(scene, window starts)`` pairs of a folder :func:`write_windows` wrote; a missing
    or malformed index or scene file is refused naming it and ``field``."""
    from maple.errors import MapleInputError
    from maple.scene.io import load_scene

    path = Path(folder) / WINDOWS_FILE
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise MapleInputError(f"no {WINDOWS_FILE} here (write one with `maple scenes dagger`)",
                              source=path, field=field) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MapleInputError(f"not a readable {WINDOWS_FILE} ({err})", source=path,
                              field=field) from None
    wins = doc.get("windows") if isinstance(doc, dict) else None
    if not isinstance(wins, dict):
        raise MapleInputError("no 'windows' mapping", source=path, field=field)
    out = []
    for name, starts in sorted(wins.items()):
        if not (isinstance(starts, list) and all(isinstance(t, int) for t in starts)):
            raise MapleInputError(f"windows[{name!r}] must be a list of steps", source=path,
                                  field=field)
        out.append((load_scene(Path(folder) / name), list(starts)))
    return out


__all__ = ["DaggerConfig", "RecoveryConfig", "WINDOWS_FILE", "draw_perturbation", "lane_limit",
           "read_windows", "recovery_windows", "safe_windows", "write_windows"]
