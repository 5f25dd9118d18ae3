"""The failure browser's data (issue 15): an eval output folder as a table of routes sorted by
driving score with their infractions, the scene and window start of an infraction, the
closed-loop drive up to it with the policy's imagined rollout at its last replan, and the note
a regression scene saved from there carries. Pure: no viser (the web app's panel reads these).

:meth:`EvalFolder.read` reads ``results.json`` as ``maple eval`` writes it (its folder or the
file); :meth:`EvalFolder.scene` rebuilds a route's scene from the run's suite (generated suites
are seeded, ``dir:`` suites read the file again); :func:`window_before` is the latest window
start at least ``lead_s`` before the infraction; :func:`drive_until` replays the closed loop up
to the infraction's step with a policy (imagining, if it can); :func:`regression_scene` marks
an (edited) scene with where it came from.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from maple.scene.types import DT, Scene

MAX_RESULTS_BYTES = 64 << 20


@dataclass(frozen=True)
class Infraction:
    """``kind`` (Bench2Drive's infraction kinds), ``t`` seconds into the route, ``detail`` the
    other party (an agent id, ``light:<id>``, ``sign:<id>``) or ""; ``step`` the 0.1 s step."""

    kind: str
    t: float
    detail: str

    @property
    def step(self) -> int:
        return int(round(self.t / DT))

    def label(self) -> str:
        return f"{self.kind} at {self.t:.1f} s" + (f" ({self.detail})" if self.detail else "")


@dataclass(frozen=True)
class RouteRow:
    """One route of the run: its scores and infractions (in time order)."""

    route_id: str
    scenario: str
    driving_score: float
    route_completion: float
    success: bool
    termination: str
    infractions: tuple[Infraction, ...]


@dataclass(frozen=True)
class EvalFolder:
    """A ``maple eval`` output: ``path`` its ``results.json``, ``suite``, ``policy`` (the
    spec as written), ``rows`` sorted by driving score (worst first, then by route id)."""

    path: Path
    suite: str
    policy: dict
    rows: tuple[RouteRow, ...]
    route_end_s: float | None = None
    """The run's ``--route-end-s`` (None: the suite's own route ends)."""

    @staticmethod
    def read(path: str | Path) -> EvalFolder:
        path = Path(path)
        if path.is_dir():
            path = path / "results.json"
        try:
            if path.stat().st_size > MAX_RESULTS_BYTES:
                raise MapleInputError(f"larger than {MAX_RESULTS_BYTES >> 20} MiB",
                                      source=path, field="--eval")
            doc = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise MapleInputError("no results.json here (run maple eval first)", source=path,
                                  field="--eval") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise MapleInputError(f"not a results.json of maple eval ({err})", source=path,
                                  field="--eval") from None
        if not (isinstance(doc, dict) and isinstance(doc.get("suite"), str)
                and isinstance(doc.get("per_route"), list)):
            raise MapleInputError("not a results.json of maple eval (no suite / per_route)",
                                  source=path, field="--eval")
        rows = [_row(r, k, path) for k, r in enumerate(doc["per_route"])]
        rows.sort(key=lambda r: (r.driving_score, r.route_id))
        policy = doc.get("policy") if isinstance(doc.get("policy"), dict) else {}
        end = doc.get("route_end_s")
        end = float(end) if isinstance(end, int | float) and end > 0 else None
        return EvalFolder(path, doc["suite"], policy, tuple(rows), end)

    def row(self, route_id: str) -> RouteRow:
        for r in self.rows:
            if r.route_id == route_id:
                return r
        raise MapleInputError(f"no route {route_id!r} in this run", source=self.path,
                              field="route")

    def route(self, route_id: str) -> Any:
        """The run's suite entry of a route (:class:`maple.eval.suites.Route`: its scene
        builder and where its scored route ends)."""
        from maple.eval.suites import get_suite

        self.row(route_id)
        for route in get_suite(self.suite):
            if route.route_id == route_id:
                return route
        raise MapleInputError(f"route {route_id!r} is not in suite {self.suite!r} any more",
                              source=self.path, field="route")

    def scene(self, route_id: str) -> Scene:
        """The route's scene, rebuilt from the run's suite."""
        return self.route(route_id).load()

    def route_end_step(self, route_id: str) -> int | None:
        """Where the route's scored route ends as the run scored it (its ``--route-end-s``,
        else the suite's)."""
        if self.route_end_s is not None:
            return int(round(self.route_end_s / DT))
        return self.route(route_id).route_end_step

    def table_markdown(self, limit: int = 40) -> str:
        """The worst ``limit`` routes as a markdown table narrow enough for a side panel:
        route, DS, and its infractions (kind and time)."""
        lines = ["| route | DS | infractions |", "|---|---:|---|"]
        for r in self.rows[:limit]:
            inf = ", ".join(f"{i.kind} {i.t:.1f} s" for i in r.infractions) or "none"
            lines.append(f"| {r.route_id} | {r.driving_score:.0f} | {inf} |")
        return "\n".join(lines)


def find_eval_folders(roots: Any, limit: int = 50) -> list[Path]:
    """The ``maple eval`` output folders (a folder holding ``results.json``) among ``roots``
    and their direct subfolders (``out/eval`` holds one folder per run), newest first, at
    most ``limit``; a root that does not exist or cannot be read is skipped."""
    found: dict[Path, float] = {}
    for root in roots:
        root = Path(root)
        try:
            subs = [root, *sorted(p for p in root.iterdir() if p.is_dir())]
        except OSError:
            continue
        for d in subs:
            f = d / "results.json"
            try:
                if f.is_file():
                    found[d.resolve()] = f.stat().st_mtime
            except OSError:
                continue
    return sorted(found, key=lambda d: (-found[d], str(d)))[:limit]


def same_checkpoint(a: str | Path, b: str | Path) -> bool:
    """Whether two checkpoint paths name the same file (a folder stands for the checkpoint
    ``maple eval --checkpoint`` takes from it: a run folder's ``model.json``, a stage
    folder's newest good ``step_*`` file; relative paths from the current folder)."""
    from maple.train.runconfig import find_checkpoint

    def resolve(p: str | Path) -> Path:
        p = Path(p).expanduser()
        if p.is_dir():
            try:
                p = find_checkpoint(p)
            except MapleInputError:
                p = p / "model.json"
        return p.resolve()

    try:
        return resolve(a) == resolve(b)
    except (OSError, RuntimeError):
        return False


def _row(r: Any, k: int, path: Path) -> RouteRow:
    def bad(what: str) -> MapleInputError:
        return MapleInputError(f"per_route[{k}]: {what}", source=path, field="--eval")

    if not isinstance(r, dict) or not isinstance(r.get("route_id"), str):
        raise bad("no route_id")
    try:
        ds = float(r["driving_score"])
        rc = float(r.get("route_completion", math.nan))
    except (KeyError, TypeError, ValueError):
        raise bad("no driving_score") from None
    infs = []
    for j, e in enumerate(r.get("infractions") or []):
        try:
            infs.append(Infraction(str(e["kind"]), float(e["t"]), str(e.get("detail") or "")))
        except (KeyError, TypeError, ValueError):
            raise bad(f"infractions[{j}] has no kind / t") from None
    infs.sort(key=lambda i: i.t)
    return RouteRow(r["route_id"], str(r.get("scenario", "")), ds, rc,
                    bool(r.get("success", False)), str(r.get("termination", "")), tuple(infs))


def window_before(scene: Scene, step: int, config: Any, lead_s: float = 1.0) -> int:
    """The latest valid window start of ``scene`` under ``config`` at least ``lead_s`` seconds
    before ``step`` (the first window when none is that early)."""
    from maple.data.samples import valid_windows

    wins = valid_windows(scene, config)
    if not wins:
        raise MapleInputError("no window of this scene fits the model's sample config",
                              field="scene")
    limit = step - int(round(lead_s / DT))
    early = [w for w in wins if w <= limit]
    return early[-1] if early else wins[0]


@dataclass
class DriveUntil:
    """The closed loop replayed up to an infraction: ``result`` the simulator's result (its
    ``agent_states`` up to ``step``), ``imagined`` the policy's latent rollout at its last
    replan at or before ``step`` (None for a policy that does not imagine)."""

    step: int
    result: Any
    imagined: Any = None


def drive_until(scene: Scene, policy: Any, step: int, *, agents: str = "reactive",
                replan_hz: float = 2.0, route_end_step: int | None = None) -> DriveUntil:
    """Run ``policy`` on ``scene`` in closed loop up to scene step ``step`` (the run's
    settings: ``agents``, ``replan_hz``, ``route_end_step``); with a MAPLE policy the
    imagination is switched on for it."""
    from maple.eval.sim import run_route, start_step

    if hasattr(policy, "imagine"):
        policy.imagine = True
    result = run_route(scene, policy, agents=agents, replan_hz=replan_hz,
                       max_steps=max(int(step) - start_step(scene), 1),
                       route_end_step=route_end_step)
    imagined = [im for im in getattr(policy, "imagined", []) if im.step <= step]
    return DriveUntil(int(step), result, imagined[-1] if imagined else None)


def closed_loop_scene(scene: Scene, drive: DriveUntil) -> Scene:
    """``scene`` with every agent's states and validity up to ``drive.step`` replaced by the
    simulated ones (the closed loop as it happened; after that step the log, unchanged), so
    that the workbench's window at a replan step before the infraction starts from what the
    simulator had, not from the log. The navigation commands are the simulator's up to that
    step and held after it, as the policy's input holds them (the log's later commands follow
    the logged ego's progress, not the driven one's). Noted in ``meta.notes``."""
    r = drive.result
    n = min(int(drive.step) + 1, r.agent_states.shape[1], scene.num_steps)
    ag = scene.agents.select(slice(None))  # a copy
    ag.states[:, :n] = r.agent_states[:, :n]
    ag.valid[:, :n] = r.agent_valid[:, :n]
    commands = np.array(scene.commands, copy=True)
    if r.commands is not None and n > 0:
        commands[:n] = r.commands[:n]
        commands[n:] = r.commands[n - 1]
    meta = dataclasses.replace(scene.meta, notes=[
        *scene.meta.notes, f"steps 0..{n - 1}: the closed loop of maple eval (simulated), "
        "the log after (navigation commands held at the simulator's last)"])
    return dataclasses.replace(scene, agents=ag, commands=commands, meta=meta)


def regression_scene(scene: Scene, folder: EvalFolder, row: RouteRow,
                     infraction: Infraction | None, edits: int = 0) -> Scene:
    """``scene`` (edited or not) as a regression scene: source ``edited`` when edited, and a
    note in ``meta.notes`` of the run, route and infraction it came from."""
    what = infraction.label() if infraction is not None else "no infraction"
    note = (f"regression scene from {folder.path} (suite {folder.suite}), route "
            f"{row.route_id} (DS {row.driving_score:.1f}): {what}"
            + (f"; {edits} edit(s) in the workbench" if edits else ""))
    meta = dataclasses.replace(scene.meta, notes=[*scene.meta.notes, note],
                               source="edited" if edits else scene.meta.source)
    return dataclasses.replace(scene, meta=meta)


__all__ = ["DriveUntil", "EvalFolder", "Infraction", "RouteRow", "closed_loop_scene",
           "drive_until", "find_eval_folders", "regression_scene", "same_checkpoint",
           "window_before"]
