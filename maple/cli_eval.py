"""`maple eval`: closed-loop evaluation of a policy on a suite with Bench2Drive's metrics."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from maple.errors import MapleInputError


def eval_command(
    ctx: typer.Context,
    suite: Annotated[str | None, typer.Option(
        help="b2d-lite (28 scenario types x 5 held-out seeds; the default), smoke (3 routes), "
             "real (the real-data samples of every format, $MAPLE_REAL_DATA) or dir:PATH "
             "(every scene file in a folder, e.g. imported real scenes)")] = None,
    rerun_failures: Annotated[Path | None, typer.Option(
        "--rerun-failures", help="A previous run's results.json (or its folder): run only "
        "the routes it failed (not a success), of its suite, for a quick check after a fix.")
    ] = None,
    checkpoint: Annotated[Path | None, typer.Option(
        help="A trained model (a run folder, its model.json or a stage checkpoint's .json): "
             "needed for --policy maple.")] = None,
    trust_config: Annotated[bool, typer.Option(
        "--trust-config", help="Build the checkpoint's model even when its config asks for "
        "more than the limits (over 200M parameters, pretrained weights from a folder): only "
        "for a checkpoint you trust.")] = False,
    policy: Annotated[str, typer.Option(
        help="maple (the checkpoint, one forward pass per replan, rollout off); the baseline "
             "ladder: cv (constant velocity), idm (lane follower: the route lanes at the speed "
             "limit, IDM behind the agent ahead, stops at red lights and stop signs), pdm "
             "(PDM-Closed: IDM proposals at several speeds x lateral offsets, scored against "
             "constant-velocity forecasts), expert (the privileged rule-based planner) or log "
             "(replays the logged ego).")] = "maple",
    workers: Annotated[int, typer.Option(help="Routes run in this many processes.")] = 1,
    agents: Annotated[str, typer.Option(
        help="Other agents: reactive (follow their logged paths, braking for what is ahead, "
             "the ego included) or log (replay).")] = "reactive",
    replan_hz: Annotated[float, typer.Option(help="How often the policy plans (Hz).")] = 2.0,
    limit: Annotated[int | None, typer.Option(help="Only the first N routes.")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Output folder for results.json and table.md (default out/eval/<suite>-<policy>)")
    ] = None,
    name: Annotated[str | None, typer.Option(help="Row name in the table.")] = None,
    log_rerun: Annotated[bool, typer.Option(
        "--log-rerun", help="Record every closed-loop step (sim_time timeline) to "
                            "<out>/eval.rrd.")] = False,
    threads: Annotated[int, typer.Option(help="torch threads per worker.")] = 1,
    ego_mode: Annotated[str, typer.Option(
        "--ego-mode", help="MAPLE's ego planner mode: from the navigation command, or chosen "
                           "by the mode scorer that RL trains.")] = "command",
    imagine: Annotated[bool, typer.Option(
        "--imagine", help="At each replan MAPLE also plays its latent rollout (T steps: the "
        "reactive agents on their planners, the background on the motion head) and compares "
        "it with what the simulator then did: ADE / FDE per agent, imagined vs actual minimum "
        "TTC, collisions imagined that did not happen and the other way round (results.json "
        "and the table's last columns; with --log-rerun the imagined paths too).")] = False,
    commonroad_solutions: Annotated[Path | None, typer.Option(
        "--commonroad-solutions", help="Write each driven ego trajectory of a CommonRoad "
        "planning problem as a CommonRoad solution file in this folder (needs the "
        "commonroad extra).")] = None,
    route_end_s: Annotated[float | None, typer.Option(
        "--route-end-s", help="The scored route ends where the logged ego is at this time "
        "(s); the scene may go on after it, leaving a slower ego time to finish. Default: the "
        "suite's (b2d-lite and smoke: 24 s of 36 s scenes; other suites: the log's end).")
    ] = None,
) -> None:
    """Drive every route of a suite in closed loop and print DS, SR, efficiency, comfort,
    multi-ability and open-loop L2 in the paper's layout. `maple eval compare A B` compares
    two runs of one suite route by route."""
    if ctx.invoked_subcommand is not None:
        return
    from tqdm import tqdm

    from maple.eval.runner import PolicySpec, evaluate, write_report
    from maple.eval.suites import get_suite
    from maple.outpaths import check_output_dir

    if checkpoint is not None:
        if not checkpoint.exists():
            raise MapleInputError("no such checkpoint", source=checkpoint)
        from maple.train.trainer import find_checkpoint, load_model

        checkpoint = find_checkpoint(checkpoint)  # a run folder: its model.json
        load_model(checkpoint, trust_config=trust_config)  # a clear error here, not per worker
    spec = PolicySpec(policy, str(checkpoint) if checkpoint else None, agents,
                      replan_hz, ego_mode, trust_config, imagine).check()
    failed = None
    if rerun_failures is not None:
        from maple.eval.failures import read_failures

        failed = read_failures(rerun_failures)
        if suite is not None and suite != failed.suite:
            raise MapleInputError(f"the previous run was on suite {failed.suite!r}, not "
                                  f"{suite!r} (leave --suite out)", field="--suite")
        suite = failed.suite
    suite = suite or "b2d-lite"
    tag = f"{suite.replace(':', '_').replace('/', '_')}-{policy}"
    out_dir = out or Path("out/eval") / (tag + ("-failures" if failed else ""))
    check_output_dir(out_dir, "--out")  # before the routes run, not after
    routes = get_suite(suite, limit=None if failed else limit)
    if route_end_s is not None:
        if not (route_end_s > 0 and np.isfinite(route_end_s)):
            raise MapleInputError(f"must be a positive number of seconds, got {route_end_s}",
                                  field="--route-end-s")
        import dataclasses

        from maple.scene.types import DT

        routes = [dataclasses.replace(r, route_end_step=int(round(route_end_s / DT)))
                  for r in routes]
    if failed is not None:
        keep = set(failed.route_ids)
        missing = keep - {r.route_id for r in routes}
        if missing:
            raise MapleInputError(f"{len(missing)} failed route(s) are not in suite {suite!r} "
                                  f"any more (e.g. {sorted(missing)[0]!r})",
                                  source=rerun_failures, field="--rerun-failures")
        routes = [r for r in routes if r.route_id in keep][:limit]
        typer.echo(f"{len(failed.route_ids)} of {failed.routes} routes failed in "
                   f"{rerun_failures}: running {len(routes)}", err=True)
        if not routes:
            typer.echo("no failed route: nothing to run")
            return
    if commonroad_solutions is not None:
        from maple.data.commonroad import _require

        _require()
        if commonroad_solutions.exists() and not commonroad_solutions.is_dir():
            raise MapleInputError("exists and is not a folder", source=commonroad_solutions,
                                  field="--commonroad-solutions")
    label = name or (policy if policy != "maple" else f"maple ({checkpoint})")
    bar = tqdm(total=len(routes), desc=f"{suite} / {policy}", unit="route", file=sys.stderr,
               disable=None)
    load0 = os.getloadavg()
    t0 = time.perf_counter()

    def progress(o) -> None:
        bar.update(1)
        bar.set_postfix(DS=f"{o.scores['driving_score']:.0f}", refresh=False)

    outcomes = evaluate(routes, spec, workers=workers, keep_steps=log_rerun, threads=threads,
                        progress=progress)
    bar.close()
    seconds = time.perf_counter() - t0
    load1 = os.getloadavg()
    if log_rerun:
        _log(out_dir / "eval.rrd", outcomes)
    solutions = []
    if commonroad_solutions is not None:
        from maple.data.commonroad import write_solution

        for o in outcomes:
            if o.scene is not None and o.scene.goal is not None and o.result is not None:
                r = o.result
                states = np.stack([r.x, r.y, r.yaw, r.speed, r.accel], 1)
                solutions.append(write_solution(o.scene, states, r.steer, commonroad_solutions))
        typer.echo(f"wrote {len(solutions)} CommonRoad solution file(s) to "
                   f"{commonroad_solutions}")
    res, table_path, table = write_report(out_dir, label, spec, suite, outcomes, seconds,
                                          loadavg=(load0, load1), route_end_s=route_end_s)
    typer.echo(table)
    typer.echo(f"{len(routes)} routes in {seconds:.1f} s ({60 * len(routes) / seconds:.1f} "
               f"routes/min, {workers} worker(s); load average {load0[0]:.2f} -> "
               f"{load1[0]:.2f}); wrote {res} and {table_path}"
               + (f" and {out_dir / 'eval.rrd'}" if log_rerun else ""))


def _log(path: Path, outcomes) -> None:
    """The routes' steps to the Rerun recording ``path``, through the eval observer
    :data:`maple.eval.observers.SIM_RECORDING` (in ``workbench/``, loaded by its spec)."""
    from maple.eval.observers import SIM_RECORDING, load_eval_observer

    obs = load_eval_observer(SIM_RECORDING, path=str(path))
    try:
        for o in outcomes:
            obs.on_route(o)
    except BaseException:
        abort = getattr(obs, "on_abort", None)
        if abort is not None:
            abort()
        raise
    obs.on_end()


def compare_command(
    a: Annotated[Path, typer.Argument(help="The first run: a results.json of `maple eval` "
                                           "or its folder (the baseline, A).")],
    b: Annotated[Path, typer.Argument(help="The second run, of the same suite (B).")],
    level: Annotated[float, typer.Option(help="Confidence level of the intervals.")] = 0.95,
    resamples: Annotated[int, typer.Option(help="Bootstrap resamples.")] = 10_000,
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap (the interval is "
                                           "reproducible).")] = 0,
    top: Annotated[int, typer.Option(help="Routes that changed most to list.")] = 10,
    out: Annotated[Path | None, typer.Option(
        help="Also write the comparison as JSON to this file.")] = None,
) -> None:
    """Compare two closed-loop runs of one suite route by route: the mean difference B - A of
    DS, RC, success and infraction counts with a bootstrap confidence interval (a difference
    whose interval holds 0 is not a result), and the routes that changed most."""
    import json

    from maple.eval.compare import compare, read_run
    from maple.fileio import atomic_write_text
    from maple.outpaths import check_output_file

    run_a, run_b = read_run(a, "A"), read_run(b, "B")
    if out is not None:
        check_output_file(out, "--out")
    cmp = compare(run_a, run_b, level=level, resamples=resamples, seed=seed, top=top)
    typer.echo(cmp.markdown())
    if out is not None:
        atomic_write_text(out, json.dumps(cmp.as_dict(), indent=1))
        typer.echo(f"wrote {out}")
