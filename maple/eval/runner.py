"""Running a policy over a suite in closed loop, in parallel processes, and scoring it.

:func:`evaluate` drives every route of a suite with a policy (built once per worker process
from a picklable :class:`PolicySpec`), turns each :class:`~maple.eval.sim.SimResult` into a
:class:`~maple.eval.metrics.RouteRecord` and summarises them with Bench2Drive's metrics
(:func:`~maple.eval.metrics.summarize`). The open-loop L2 (2 s at 2 Hz) is measured on each
route's logged ego at a few steps, for policies that can plan from a logged scene.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maple.errors import MapleInputError
from maple.eval import metrics as M
from maple.eval.imagine import Imagined, RouteDivergence, divergence
from maple.eval.imagine import summarize as summarize_imagination
from maple.eval.sim import ConstantVelocityPolicy, ExpertPolicy, SimResult, run_route
from maple.eval.suites import Route
from maple.fileio import atomic_write_text
from maple.geometry.planar import to_frame
from maple.scene.types import DT, Scene

POLICIES = ("maple", "cv", "idm", "pdm", "expert", "log")
"""The policies of ``maple eval --policy``: the MAPLE checkpoint, then the baseline ladder
(constant velocity, the IDM lane follower, PDM-Closed: non-privileged; the privileged
expert and the logged drive itself, :mod:`maple.eval.rule_planners`)."""
_INFRACTION = {"collision_pedestrian": M.InfractionKind.COLLISION_PEDESTRIAN,
               "collision_vehicle": M.InfractionKind.COLLISION_VEHICLE,
               "collision_static": M.InfractionKind.COLLISION_STATIC,
               "red_light": M.InfractionKind.RED_LIGHT,
               "stop_sign": M.InfractionKind.STOP_SIGN,
               "timeout": M.InfractionKind.SCENARIO_TIMEOUT}
_TERMINATION = {"completed": "completed", "route_deviation": "route_deviation",
                "blocked": "blocked", "timeout": "timeout", "end_of_scene": "end_of_log",
                "max_steps": "timeout"}
IMAGINE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("ADE ego (m)", "imagine/ade_ego"), ("FDE ego (m)", "imagine/fde_ego"),
    ("ADE reactive (m)", "imagine/ade_reactive"), ("FDE reactive (m)", "imagine/fde_reactive"),
    ("TTC err (s)", "imagine/ttc_mae"),
    ("Coll. imagined only", "imagine/collisions_imagined_only"),
    ("Coll. missed", "imagine/collisions_actual_only"))
"""The table's imagination vs reality columns (``--imagine``)."""
OPEN_LOOP_STEPS = 4
"""Logged steps per route (evenly spread over its valid windows) where the open-loop L2 is
measured."""


@dataclass(frozen=True)
class PolicySpec:
    """What to drive with: ``kind`` in :data:`POLICIES`; ``checkpoint`` for ``maple``."""

    kind: str
    checkpoint: str | None = None
    agents: str = "reactive"
    replan_hz: float = 2.0
    ego_mode: str = "command"
    """The MAPLE ego planner's mode: from the navigation ``command`` or the (RL-trained)
    mode ``scorer``."""
    trust_config: bool = False
    """Build the checkpoint's model whatever its config asks for (``--trust-config``)."""
    imagine: bool = False
    """MAPLE also plays its latent rollout at each replan, compared with what the simulator
    then did (:mod:`maple.eval.imagine`; ``--imagine``)."""

    def check(self) -> PolicySpec:
        if self.kind not in POLICIES:
            raise MapleInputError(f"policy must be one of {POLICIES}, got {self.kind!r}",
                                  field="--policy")
        if self.kind == "maple" and not self.checkpoint:
            raise MapleInputError("--policy maple needs --checkpoint", field="--checkpoint")
        if self.agents not in ("reactive", "log"):
            raise MapleInputError(f"agents must be 'reactive' or 'log', got {self.agents!r}",
                                  field="--agents")
        if self.ego_mode not in ("command", "scorer"):
            raise MapleInputError(f"ego mode must be 'command' or 'scorer', got "
                                  f"{self.ego_mode!r}", field="--ego-mode")
        if self.imagine and self.kind != "maple":
            raise MapleInputError("--imagine needs --policy maple (the other policies imagine "
                                  "nothing)", field="--imagine")
        if not (self.replan_hz > 0 and self.replan_hz <= 10):
            raise MapleInputError(f"replan rate must be in (0, 10] Hz, got {self.replan_hz}",
                                  field="--replan-hz")
        return self

    def build(self) -> Any:
        if self.kind == "expert":
            return ExpertPolicy()
        if self.kind == "cv":
            return ConstantVelocityPolicy()
        if self.kind in ("idm", "pdm", "log"):
            from maple.eval import rule_planners as rp

            return {"idm": rp.IdmPolicy, "pdm": rp.PdmPolicy, "log": rp.LogPolicy}[self.kind]()
        from maple.eval.policies import MaplePolicy

        return MaplePolicy.from_checkpoint(self.checkpoint, ego_mode=self.ego_mode,
                                           trust_config=self.trust_config,
                                           imagine=self.imagine)


@dataclass
class RouteOutcome:
    """One evaluated route: its record, the per-route scores and, when asked, the steps to
    log (``steps``: the simulator's ``on_step`` dicts) and the scene. With ``--imagine``:
    ``imagined`` the policy's latent rollout at each replan and ``divergence`` its comparison
    with the simulation (:mod:`maple.eval.imagine`; also ``scores["imagination"]``)."""

    record: M.RouteRecord
    scores: dict[str, Any]
    open_loop_l2: float
    seconds: float
    steps: list[dict] | None = field(default=None, repr=False)
    scene: Scene | None = field(default=None, repr=False)
    result: SimResult | None = field(default=None, repr=False)
    imagined: list[Imagined] | None = field(default=None, repr=False)
    divergence: RouteDivergence | None = field(default=None, repr=False)


def to_record(route_id: str, result: SimResult, progress: np.ndarray) -> M.RouteRecord:
    """A :class:`RouteRecord` from a simulator result and the ego's route progress per step
    (from the route's start, one value per step of the result): what the policy drove, from
    the result's ``start_step`` on (the replayed history before it is not scored)."""
    k0 = result.start_step
    ego = np.stack([result.x, result.y, result.yaw, result.speed, result.accel], 1)[k0:]
    prog = np.asarray(progress, float)[k0:]
    prog = prog - prog[0] if len(prog) else prog
    ego_cp, traffic_cp = M.checkpoint_speeds(prog, result.speed[k0:],
                                             result.surround_speed[k0:], result.route_length)
    abilities = () if result.ability in ("", "none") else (result.ability,)
    return M.RouteRecord(
        route_id=route_id, scenario=result.scenario_type, abilities=abilities,
        route_length=float(result.route_length),
        distance_completed=float(np.clip(result.progress, 0.0, result.route_length)),
        termination=_TERMINATION[result.termination],
        infractions=tuple(M.InfractionEvent(_INFRACTION[e.kind], float(e.time), str(e.other))
                          for e in result.events if e.kind in _INFRACTION),
        off_route_share=float(result.off_route_share), ego_states=ego,
        checkpoint_ego_speed=ego_cp, checkpoint_traffic_speed=traffic_cp, dt=DT).validate()


def route_scores(record: M.RouteRecord) -> dict[str, Any]:
    return {"route_id": record.route_id, "scenario": record.scenario,
            "abilities": [a.value for a in record.abilities],
            "termination": record.termination,
            "route_completion": M.route_completion(record),
            "infraction_penalty": M.infraction_penalty(record),
            "driving_score": M.driving_score(record), "success": M.success(record),
            "efficiency": M.efficiency(record), "comfort": M.comfort(record),
            "infractions": [{"kind": e.kind.value, "t": e.t, "detail": e.detail}
                            for e in record.infractions],
            "off_route_share": record.off_route_share}


def _open_loop_l2(policy: Any, scene: Scene) -> float:
    """Mean L2 (m) of the policy's logged-scene plan against the logged ego over 2 s at 2 Hz
    at :data:`OPEN_LOOP_STEPS` steps; NaN for a policy without ``open_loop_plan``."""
    plan_fn = getattr(policy, "open_loop_plan", None)
    if plan_fn is None:
        return float("nan")
    ag, e = scene.agents, scene.ego_index
    horizon = int(round(2.0 / DT))
    ts = [t for t in range(scene.num_steps - horizon) if ag.valid[e, t]
          and ag.valid[e, t: t + horizon + 1].all()]
    if not ts:
        return float("nan")
    pick = [ts[i] for i in np.linspace(0, len(ts) - 1, min(OPEN_LOOP_STEPS, len(ts)))
            .round().astype(int)]
    preds, gts = [], []
    for t in pick:
        plan = np.asarray(plan_fn(scene, t))[: M.OPEN_LOOP_WAYPOINTS]
        fut = ag.states[e, [t + 5 * (k + 1) for k in range(M.OPEN_LOOP_WAYPOINTS)], :2]
        gts.append(to_frame(fut, ag.states[e, t, :3]))
        preds.append(plan)
    return M.open_loop_l2(np.stack(preds), np.stack(gts))


_WORKER: dict[str, Any] = {}


def _init_worker(spec: PolicySpec, threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, threads))
    _WORKER["spec"], _WORKER["policy"] = spec, spec.build()


def _run(job: tuple[Route, bool]) -> RouteOutcome:
    route, keep_steps = job
    spec, policy = _WORKER["spec"], _WORKER["policy"]
    t0 = time.perf_counter()
    scene = route.load()
    progress: list[float] = []
    steps: list[dict] | None = [] if keep_steps else None

    def on_step(step: int, state: dict) -> None:
        progress.append(float(state["progress"]))
        if steps is not None:
            steps.append({k: (v.copy() if isinstance(v, np.ndarray) else v)
                          for k, v in state.items() if k != "events"})

    result = run_route(scene, policy, agents=spec.agents, replan_hz=spec.replan_hz,
                       on_step=on_step, route_end_step=route.route_end_step,
                       max_steps=route.max_steps)
    record = to_record(route.route_id, result, np.asarray(progress))
    scores = route_scores(record)
    imagined = div = None
    if spec.imagine:  # before the open-loop plans (they are not replans of this route)
        imagined = list(policy.imagined)
        div = divergence(imagined, result.agent_states, result.agent_valid, scene.agents.ids)
        scores["imagination"] = div.scores()
    l2 = _open_loop_l2(policy, scene)
    keep = keep_steps or scene.goal is not None  # planning problems: for solution files
    return RouteOutcome(record, scores, l2, time.perf_counter() - t0,
                        steps=steps, scene=scene if keep else None,
                        result=result if keep else None, imagined=imagined, divergence=div)


def evaluate(routes: Sequence[Route], spec: PolicySpec, *, workers: int = 1,
             keep_steps: bool = False, threads: int = 1,
             progress: Callable[[RouteOutcome], None] | None = None) -> list[RouteOutcome]:
    """Runs every route (in ``workers`` processes; 1: in this process) and returns the
    outcomes in suite order. ``keep_steps``: keep every step for logging."""
    spec.check()
    if workers < 1:
        raise MapleInputError(f"workers must be >= 1, got {workers}", field="--workers")
    jobs = [(r, keep_steps) for r in routes]
    out: list[RouteOutcome | None] = [None] * len(jobs)
    if workers == 1:
        _init_worker(spec, threads)
        for i, job in enumerate(jobs):
            out[i] = _run(job)
            if progress:
                progress(out[i])
        return out  # type: ignore[return-value]
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers, initializer=_init_worker, initargs=(spec, threads)) as pool:
        for i, res in pool.imap_unordered(_indexed, list(enumerate(jobs))):
            out[i] = res
            if progress:
                progress(res)
    return out  # type: ignore[return-value]


def _indexed(item: tuple[int, tuple[Route, bool]]) -> tuple[int, RouteOutcome]:
    return item[0], _run(item[1])


def summary(outcomes: Sequence[RouteOutcome]) -> dict[str, float]:
    """Bench2Drive's summary; with ``--imagine`` also the divergence means
    (:func:`maple.eval.imagine.summarize`, keys ``imagine/...``)."""
    l2 = [o.open_loop_l2 for o in outcomes if np.isfinite(o.open_loop_l2)]
    out = M.summarize([o.record for o in outcomes],
                      l2=float(np.mean(l2)) if l2 else float("nan"))
    divs = [o.divergence for o in outcomes if o.divergence is not None]
    if divs:
        out.update(summarize_imagination(divs))
    return out


def write_report(out_dir: Path, name: str, spec: PolicySpec, suite: str,
                 outcomes: Sequence[RouteOutcome], seconds: float,
                 loadavg: tuple[Sequence[float], Sequence[float]] | None = None,
                 route_end_s: float | None = None) -> tuple[Path, Path, str]:
    """``results.json`` (spec, summary, every route) and ``table.md`` in ``out_dir``, each
    written to a temporary file and renamed. Returns both paths and the table.
    ``loadavg``: the machine's load averages (1, 5, 15 min) when the run started and ended,
    kept beside ``seconds``. ``route_end_s``: the run's ``--route-end-s`` (kept so that a
    replay of the run scores the same route)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    s = summary(outcomes)
    table = M.markdown_table({name: s}, extra=IMAGINE_COLUMNS if spec.imagine else ())
    doc = {"suite": suite, "policy": asdict(spec), "routes": len(outcomes),
           "seconds": seconds, "summary": s, "per_route": [o.scores for o in outcomes]}
    if loadavg is not None:
        doc["loadavg_start"], doc["loadavg_end"] = (list(v) for v in loadavg)
    if route_end_s is not None:
        doc["route_end_s"] = float(route_end_s)
    paths = (out_dir / "results.json", out_dir / "table.md")
    for path, text in zip(paths, (json.dumps(doc, indent=1, default=_json_default),
                                  table + "\n"), strict=True):
        atomic_write_text(path, text)
    return paths[0], paths[1], table


def _json_default(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


__all__ = ["POLICIES", "PolicySpec", "RouteOutcome", "evaluate", "route_scores", "summary",
           "to_record", "write_report"]
