"""Closed-loop trace of a MAPLE checkpoint on chosen b2d-lite routes: every 2 s, the ego's
simulated speed, the logged expert's speed at the same time, the speeds along the model's plan
(waypoint to waypoint) and the plan's lateral offset at its end; then the route's outcome.

    .venv/bin/python benchmarks/closed_loop_trace.py CHECKPOINT InvadingTurn,Accident [--every 2]

What README's closed-loop diagnosis was read from (with ``maple eval --log-rerun`` for the
pictures): a plan that always slows down shows as plan speeds falling along every plan.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("routes", help="scenario types (first seed of b2d-lite) or route ids")
    ap.add_argument("--every", type=float, default=2.0, help="seconds between printed rows")
    ap.add_argument("--ego-mode", default="command", choices=("command", "scorer"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    from maple.eval.policies import MaplePolicy
    from maple.eval.sim import run_route
    from maple.eval.suites import get_suite

    policy = MaplePolicy.from_checkpoint(args.checkpoint, ego_mode=args.ego_mode)
    routes = {r.route_id: r for r in get_suite("b2d-lite")}
    for name in args.routes.split(","):
        rid = name if name in routes else next((k for k in routes if k.startswith(name + ":")),
                                               None)
        if rid is None:
            raise SystemExit(f"error: no b2d-lite route {name!r}")
        scene = routes[rid].load()
        plans: list[tuple[int, np.ndarray]] = []
        plan = policy.plan

        def traced(obs, plan=plan, plans=plans):
            out = plan(obs)
            plans.append((obs.step, policy.last_plan.copy()))
            return out

        policy.plan = traced
        try:
            res = run_route(scene, policy, route_end_step=routes[rid].route_end_step)
        finally:
            policy.plan = plan
        log_v = scene.agents.states[scene.ego_index, :, 3]
        events = [(e.kind, round(e.time, 1), e.other) for e in res.events]
        print(f"== {rid}: {res.termination}, progress {res.progress:.0f} of "
              f"{res.route_length:.0f} m, events {events[:8]}")
        k_every = max(1, int(round(args.every / 0.1)))
        dt_plan = policy.model_waypoint_dt
        for k in range(res.start_step, len(res.t), k_every):
            p = [q for step, q in plans if step <= k][-1]  # the plan being followed at k
            steps = np.diff(np.vstack([[0.0, 0.0], p]), axis=0)
            pv = np.linalg.norm(steps, axis=1) / dt_plan
            print(f"  t={res.t[k]:4.1f} s  v={res.speed[k]:5.2f}  logged v="
                  f"{log_v[min(k, len(log_v) - 1)]:5.2f}  plan speeds {np.round(pv, 1)}  "
                  f"plan end y={p[-1, 1]:5.2f} m")


if __name__ == "__main__":
    main()
