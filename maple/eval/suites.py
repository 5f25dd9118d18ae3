"""Evaluation suites: fixed lists of routes (scenes) for closed-loop evaluation.

- ``b2d-lite``: every generated scenario type x :data:`B2D_LITE_SEEDS` seeds (28 x 5 = 140
  routes), on seeds held out from training: training scenes take their seeds from
  :func:`maple.scene.generator.scene_plan` (a 63-bit hash of the run seed and the scene index),
  evaluation routes use small explicit seeds offset by :data:`EVAL_SEED_BASE`, and
  :func:`check_held_out` verifies that none of them is a training seed of a given plan.
- ``smoke``: three short routes of different kinds, for tests and CI.
- ``dir:PATH``: every scene file in a folder (generated, edited or imported real scenes: the
  route is the ego's logged path, the other agents replay or react).
- ``real``: the real-data samples (``$MAPLE_REAL_DATA``, default ``../shared/data/real`` beside
  the repository), every format, imported when a worker loads the route: Waymo Open Motion
  (``womd/``), Argoverse 2 scenarios (``av2/``), Argoverse 2 sensor logs (``av2_sensor/``) and
  CommonRoad planning problems (``commonroad/``, with the ``commonroad`` extra). Route ids are
  ``<format>:<file or folder name>``.

A route is ``(route_id, loader)`` where ``loader()`` returns the :class:`Scene`; generated
scenes are built when a worker needs them (so a suite is cheap to list and to send to worker
processes).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from maple.errors import MapleInputError
from maple.scene.generator import generate_scene, list_scenario_types, scene_plan
from maple.scene.io import load_scene, no_scene_files_error, scene_files
from maple.scene.types import DT, Scene

EVAL_SEED_BASE = 7_000_000
"""Seeds of evaluation routes are ``EVAL_SEED_BASE + k``."""
B2D_LITE_SEEDS = 5
ROUTE_END_S = 24.0
"""The scored route of a generated evaluation scene ends where the logged expert is at this
time (longer than training scenes' 15 s, so that the route goes through the whole scenario:
past the junction, the obstacle, the merge)."""
EVAL_DURATION_S = 36.0
"""Generated evaluation scenes last longer than their route (:data:`ROUTE_END_S`): an ego
slower on average than the logged expert still has time to finish, as Bench2Drive gives a
fixed route and a time budget rather than the expert's own pace."""
SMOKE = (("HighwayCutIn", 0), ("SignalizedJunctionLeftTurn", 1), ("ParkedObstacle", 2))
SUITES = ("b2d-lite", "smoke", "real")
REAL_FOLDERS = (("womd", "womd"), ("av2", "av2"), ("av2-sensor", "av2_sensor"),
                ("commonroad", "commonroad"))
"""``(format, subfolder)`` of the ``real`` suite, in route order."""


def real_data_dir() -> Path:
    """Where the ``real`` suite's samples are: ``$MAPLE_REAL_DATA`` or ``../shared/data/real``
    beside the repository."""
    import os

    env = os.environ.get("MAPLE_REAL_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"


def _imported(fmt: str, path: Path) -> Scene:
    from maple.data.importers import load_source

    return load_source(fmt, path)


def _real_routes() -> list[Route]:
    root = real_data_dir()
    if not root.is_dir():
        raise MapleInputError(f"no real-data folder at {root} (set MAPLE_REAL_DATA)",
                              field="--suite")
    from maple.data.importers import find_sources

    routes = []
    for fmt, sub in REAL_FOLDERS:
        if not (root / sub).is_dir():
            continue
        if fmt == "commonroad":
            try:
                import commonroad  # noqa: F401
            except ImportError:
                raise MapleInputError("the real suite's CommonRoad scenarios need the optional "
                                      "extra: pip install 'maple-workbench[commonroad]'",
                                      field="--suite") from None
        for src in find_sources(fmt, root / sub):
            routes.append(Route(f"{fmt}:{src.name}", partial(_imported, fmt, src)))
    if not routes:
        raise MapleInputError(f"no real-data samples under {root}", field="--suite")
    return routes


@dataclass(frozen=True)
class Route:
    """One evaluation route: ``route_id``, how to build its scene and, for generated suites,
    ``route_end_step``: the scored route ends at the logged ego's position at this step (None:
    at its last valid step, see :func:`maple.eval.sim.run_route`)."""

    route_id: str
    load: Callable[[], Scene]
    route_end_step: int | None = None
    max_steps: int | None = None
    """Drive at most this many steps after the start (None: to the scene's end)."""


def _generated(scenario_type: str, seed: int) -> Route:
    return Route(f"{scenario_type}:{seed}", partial(generate_scene, scenario_type, seed,
                                                    duration_s=EVAL_DURATION_S),
                 int(round(ROUTE_END_S / DT)))


def _file(path: Path) -> Scene:
    return load_scene(path)


def get_suite(name: str, *, limit: int | None = None) -> list[Route]:
    """The routes of suite ``name`` (:data:`SUITES` or ``dir:PATH``), the first ``limit``."""
    if name == "b2d-lite":
        routes = [_generated(t, EVAL_SEED_BASE + k) for k in range(B2D_LITE_SEEDS)
                  for t in list_scenario_types()]
    elif name == "smoke":
        routes = [_generated(t, EVAL_SEED_BASE + k) for t, k in SMOKE]
    elif name == "real":
        routes = _real_routes()
    elif name.startswith("dir:"):
        root = Path(name[4:])
        if not root.is_dir():
            raise MapleInputError(f"no such folder {str(root)!r}", field="--suite")
        files = scene_files(root, recursive=True)
        if not files:
            hint = no_scene_files_error(root)
            raise MapleInputError(f"{root}: {hint.reason}", field="--suite")
        routes = [Route(str(p.relative_to(root)), partial(_file, p)) for p in files]
    else:
        raise MapleInputError(f"unknown suite {name!r}: one of {', '.join(SUITES)} or "
                              "dir:PATH (a folder of scene files)", field="--suite")
    if limit is not None:
        if limit < 1:
            raise MapleInputError(f"limit must be >= 1, got {limit}", field="--limit")
        routes = routes[:limit]
    return routes


def eval_seeds(name: str) -> list[tuple[str, int]]:
    """``(scenario_type, seed)`` of a generated suite's routes."""
    out = []
    for r in get_suite(name):
        t, _, s = r.route_id.partition(":")
        out.append((t, int(s)))
    return out


def check_held_out(name: str, plans: Iterable[tuple[list[str] | None, int, int]]) -> None:
    """Raises ``ValueError`` if a route of suite ``name`` is a training scene of one of the
    ``(types, n, seed)`` training plans (:func:`~maple.scene.generator.scene_plan`)."""
    routes = set(eval_seeds(name))
    for types, n, seed in plans:
        shared = routes & set(scene_plan(types, n, seed))
        if shared:
            raise ValueError(f"suite {name}: {len(shared)} routes are training scenes of "
                             f"plan (n={n}, seed={seed}), e.g. {sorted(shared)[0]}")


__all__ = ["B2D_LITE_SEEDS", "EVAL_DURATION_S", "EVAL_SEED_BASE", "ROUTE_END_S", "Route",
           "SUITES", "check_held_out",
           "eval_seeds", "get_suite"]
