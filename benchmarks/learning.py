"""Learning check (issue 11): train a preset through pretrain -> SFT -> RL on generated scenes,
then measure each stage's checkpoint on held-out windows and, with ``--closed-loop``, on the
full b2d-lite suite in closed loop.

    .venv/bin/python benchmarks/learning.py [--config configs/cpu.toml] [--out runs]
        [--set key=value ...] [--closed-loop] [--workers 2]

Held-out figures per stage (greedy rollouts: prior-mean latents, the navigation command's ego
mode, background on the motion head; windows of scenes with seeds from 1,000,000):

- ``ego_ade`` / ``cv_ade``: the ego's open-loop ADE over 3 s at frame 0, and constant
  velocity's;
- ``react_drivable``: share of the reactive vehicles' (cars and trucks) rollout steps inside
  the lane area of the sample's map segments (the rewards' drivable-compliance test); goal
  >= 0.95; ``log_react_drivable`` the same test on the logged states (parked cars stand off
  the lanes in the log too; pedestrians and cyclists are left out of both);
- ``react_on_scene_lanes``: the same agents and steps against the whole scene's lane area
  (within half a lane's width + 0.5 m of a vehicle lane's centerline, or inside a drivable area
  polygon; the rewards' test above sees only the sample's nearest map segments);
  ``log_react_on_scene_lanes`` on the logged states;
- ``ego_progress_ratio``: the ego's path length over the rollout divided by the logged
  expert's over the same frames, summed over windows; goal within 0.75..1.25;
- ``collision_rate`` and ``log_collision_rate``: the share of windows where a controlled agent
  collides in the rollout, and in the log (the same contact test on the logged states).

Closed loop (``--closed-loop``): ``maple eval --suite b2d-lite`` on the SFT and RL checkpoints;
DS, SR and the collision count per route next to constant velocity's. Everything is printed
and written to ``<run>/learning.json``; training resumes when its checkpoints exist.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

BIN = Path(sys.executable).parent


class _LaneArea:
    """A scene's lane area: within :data:`LANE_MARGIN` of half a lane's width from any
    vehicle lane's centerline (width from its boundaries, else 3.5 m), or inside a drivable
    area polygon."""

    def __init__(self, scene):
        import numpy as np

        from maple.geometry.planar import Segments
        from maple.scene.types import LaneType

        lanes = [ln for ln in scene.map.lanes if ln.lane_type != LaneType.BIKE]
        self.segs = [Segments.of([ln.centerline]) for ln in lanes]
        self.half = []
        for ln in lanes:
            if len(ln.left_boundary) >= 2 and len(ln.right_boundary) >= 2:
                w = Segments.of([ln.left_boundary]).dist(ln.right_boundary).mean()
                self.half.append(float(w) / 2)
            else:
                self.half.append(1.75)
        self.areas = [np.asarray(a) for a in scene.map.drivable_areas]

    def contains(self, xy):
        import numpy as np

        from maple.scene.types import _in_polygon

        ok = np.zeros(len(xy), bool)
        for seg, h in zip(self.segs, self.half, strict=True):
            ok |= seg.dist(xy) <= h + LANE_MARGIN
        for a in self.areas:
            rest = np.flatnonzero(~ok)
            ok[rest] = [_in_polygon(p, a) for p in xy[rest]]
        return ok


LANE_MARGIN = 0.5  # m beyond a lane's half width (a vehicle's centre on its lane line)


def _on_scene_lanes(b, states, valid, by_id) -> tuple[float, float]:
    """(steps on the scene's lane area, valid steps) of ego-frame ``states`` (B, N, R, >=2)
    mapped back to the world through each sample's origin and yaw."""
    import numpy as np

    on = n = 0.0
    for i in range(b.batch_size):
        m = valid[i].numpy()
        if not m.any():
            continue
        p = states[i, ..., :2].double().numpy()[m]
        c, s_ = np.cos(float(b.yaw[i])), np.sin(float(b.yaw[i]))
        world = b.origin[i].numpy() + p @ np.array([[c, s_], [-s_, c]])
        on += float(by_id[b.scene_id[i]].contains(world).sum())
        n += float(m.sum())
    return on, n


def held_out_figures(checkpoint: str, windows: int = 192, seed: int = 1_000_000,
                     scenes: int | None = None) -> dict[str, float]:
    """The held-out rollout figures of one checkpoint (module docstring)."""
    from maple.data.dataset import SceneWindowDataset, collate
    from maple.rewards import DESCRIPTOR_NAMES
    from maple.rollout import rollout, trace_rewards
    from maple.scene.generator import generate_scenes
    from maple.scene.types import AgentType
    from maple.train.trainer import load_model

    model, cfg = load_model(checkpoint)
    scenes = scenes or max(4, min(56, windows // 3))
    held = list(generate_scenes(None, scenes, seed, workers=1))
    ds = SceneWindowDataset(held, cfg.sample, window_step=10)
    idx = list(range(0, len(ds), max(1, len(ds) // windows)))[:windows]
    drv = DESCRIPTOR_NAMES.index("drivable_compliance")
    by_id = {sc.meta.scene_id: _LaneArea(sc) for sc in held}
    acc = {"ade": 0.0, "cv": 0.0, "wp": 0.0, "drv": 0.0, "drv_n": 0.0, "log_drv": 0.0,
           "log_drv_n": 0.0, "lane": 0.0, "lane_n": 0.0, "log_lane": 0.0, "log_lane_n": 0.0,
           "prog": 0.0, "log_prog": 0.0, "col": 0.0, "log_col": 0.0,
           "n": 0.0}
    with torch.inference_mode():
        for i in range(0, len(idx), 32):
            b = collate([ds[j] for j in idx[i:i + 32]])
            tr = rollout(model, b, policy="greedy", rewards=True, aux=False)
            fut, fv = b.future[:, 0, 0, :, :2], b.future_valid[:, 0, 0].float()
            W = fut.shape[1]
            t = torch.arange(1, W + 1) * (b.waypoint_stride[:, None].float() * 0.1)
            v = b.perceived[:, 0, 4:5]
            cv = torch.stack([v * t, torch.zeros_like(t)], -1)
            acc["ade"] += float(((tr.plans[:, 0, 0] - fut).norm(dim=-1) * fv).sum())
            acc["cv"] += float(((cv - fut).norm(dim=-1) * fv).sum())
            acc["wp"] += float(fv.sum())
            R = tr.horizon + 1
            # the same terms on the logged states of the same frames: the log's reference
            log_tr = dataclasses.replace(tr, states=b.rollout[:, :, :R],
                                         valid=b.rollout_valid[:, :, :R] & tr.agent_mask[..., None])
            log_terms = trace_rewards(log_tr, b)
            Nc = tr.num_controlled
            veh = (b.types[:, 1:Nc] == int(AgentType.CAR)) | (b.types[:, 1:Nc]
                                                               == int(AgentType.TRUCK))
            for key, terms in (("drv", tr.rewards), ("log_drv", log_terms)):
                dv = terms.descriptor_valid[:, 1:, drv] & veh
                acc[key] += float((terms.descriptor[:, 1:, drv] * dv).sum())
                acc[key + "_n"] += float(dv.sum())
            # the same agents against the whole scene's lane area (not the sample's segments)
            for key, st, val in (("lane", tr.states, tr.valid),
                                 ("log_lane", b.rollout[:, :, :R], b.rollout_valid[:, :, :R])):
                on, n_ok = _on_scene_lanes(b, st[:, 1:Nc, 1:], val[:, 1:Nc, 1:] & veh[..., None]
                                           & tr.agent_mask[:, 1:Nc, None], by_id)
                acc[key] += on
                acc[key + "_n"] += n_ok
            ego = tr.states[:, 0, :, :2]
            lv = b.rollout_valid[:, 0, :R]
            log = b.rollout[:, 0, :R, :2]
            step_ok = (lv[:, 1:] & lv[:, :-1]).float()
            acc["prog"] += float(((ego[:, 1:] - ego[:, :-1]).norm(dim=-1) * step_ok).sum())
            acc["log_prog"] += float(((log[:, 1:] - log[:, :-1]).norm(dim=-1) * step_ok).sum())
            acc["col"] += float(tr.rewards.as_metrics()["rollout/collision_rate"]) * b.batch_size
            acc["log_col"] += float(log_terms.as_metrics()["rollout/collision_rate"]) * b.batch_size
            acc["n"] += b.batch_size
    n = max(acc["n"], 1.0)
    return {"windows": int(acc["n"]), "ego_ade": acc["ade"] / max(acc["wp"], 1.0),
            "cv_ade": acc["cv"] / max(acc["wp"], 1.0),
            "react_drivable": acc["drv"] / max(acc["drv_n"], 1.0),
            "log_react_drivable": acc["log_drv"] / max(acc["log_drv_n"], 1.0),
            "react_on_scene_lanes": acc["lane"] / max(acc["lane_n"], 1.0),
            "log_react_on_scene_lanes": acc["log_lane"] / max(acc["log_lane_n"], 1.0),
            "ego_progress_ratio": acc["prog"] / max(acc["log_prog"], 1e-6),
            "collision_rate": acc["col"] / n, "log_collision_rate": acc["log_col"] / n}


def closed_loop(checkpoint: str | None, out: Path, workers: int, policy: str = "maple",
                suite: str = "b2d-lite", limit: int | None = None) -> dict[str, float]:
    """``maple eval --suite SUITE`` (resumed: an existing results.json is read back)."""
    res = out / "results.json"
    if not res.exists():
        cmd = [str(BIN / "maple"), "eval", "--suite", suite, "--workers", str(workers),
               "--out", str(out), "--policy", policy]
        if limit:
            cmd += ["--limit", str(limit)]
        if checkpoint:
            cmd += ["--checkpoint", checkpoint]
        print("$", " ".join(cmd), flush=True)
        if subprocess.run(cmd).returncode != 0:
            sys.exit(f"error: maple eval failed for {checkpoint or policy}")
    doc = json.loads(res.read_text())
    s = doc["summary"]
    n = max(s["closed_loop/num_routes"], 1.0)
    cols = sum(s.get(f"infractions/collision_{k}", 0.0) for k in ("vehicle", "pedestrian",
                                                                 "static"))
    return {"ds": s["closed_loop/driving_score"], "sr": s["closed_loop/success_rate"],
            "rc": s["closed_loop/route_completion"], "collisions_per_route": cols / n,
            "timeouts": s.get("termination/timeout", 0.0),
            "end_of_log": s.get("termination/end_of_log", 0.0), "seconds": doc.get("seconds")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/cpu.toml")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--out", default="runs", help="folder of the run folder 'learning'")
    ap.add_argument("--name", default="learning")
    ap.add_argument("--closed-loop", action="store_true", help="also run b2d-lite per stage")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--suite", default="b2d-lite", help="closed-loop suite (tests: smoke)")
    ap.add_argument("--limit", type=int, default=None, help="only the first N routes")
    ap.add_argument("--windows", type=int, default=192, help="held-out windows per stage")
    args = ap.parse_args()
    from maple.train.trainer import load_train_config, train

    cfg = load_train_config(args.config, [f"out_dir={args.out}", f"name={args.name}",
                                          *args.overrides])
    t0 = time.perf_counter()
    summary = train(cfg, "all", resume=True)
    wall = time.perf_counter() - t0
    run_dir = Path(cfg.run_dir)
    stages = {st: e["checkpoint"] for st, e in summary["stages"].items()}
    rows: dict[str, dict] = {}
    for st, ck in stages.items():
        rows[st] = held_out_figures(ck, windows=args.windows)
        if args.closed_loop and st != "pretrain":  # an unplanned ego: nothing to learn from
            rows[st].update(closed_loop(ck, run_dir / "eval" / st, args.workers,
                                        suite=args.suite, limit=args.limit))
    if args.closed_loop:
        rows["cv"] = closed_loop(None, run_dir / "eval" / "cv", args.workers, policy="cv",
                                 suite=args.suite, limit=args.limit)
    for st, r in rows.items():
        print(st, " ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in r.items()))
    goals: dict[str, bool] = {}
    last = rows.get("rl") or rows.get("sft")
    if last:
        goals["react_drivable_ge_0.95"] = last["react_drivable"] >= 0.95
        goals["react_on_scene_lanes_ge_0.95"] = last["react_on_scene_lanes"] >= 0.95
        goals["ego_progress_within_25pct"] = abs(last["ego_progress_ratio"] - 1.0) <= 0.25
    if args.closed_loop and "rl" in rows and "sft" in rows:
        rl, sft, cv = rows["rl"], rows["sft"], rows["cv"]
        goals["ds_ge_80"] = rl["ds"] >= 80
        goals["beats_cv_by_15"] = rl["ds"] >= cv["ds"] + 15
        goals["rl_ge_sft_plus_2"] = rl["ds"] >= sft["ds"] + 2
        goals["rl_sr_not_lower"] = rl["sr"] >= sft["sr"]
        goals["rl_collisions_not_higher"] = (rl["collisions_per_route"]
                                             <= sft["collisions_per_route"])
    for k, ok in goals.items():
        print(f"{k:28s} {'PASS' if ok else 'MISS'}")
    print(f"training wall time {wall:.0f} s (0 when resumed from finished checkpoints)")
    out = {"bench": "learning", "config": args.config, "overrides": args.overrides,
           "train_wall_s": round(wall, 1), "load_avg": os.getloadavg(), "goals": goals,
           "rows": rows}
    path = run_dir / "learning.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=2))
    os.replace(tmp, path)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
